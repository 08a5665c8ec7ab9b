#!/usr/bin/env python3
"""Stable-Baselines3 DQN and `trainer` side by side, on the same work.

Each workload is one TOML config (bench/*.toml) that both sides read: the
trainer binary takes it as --config; the SB3 side maps its keys onto
`stable_baselines3.DQN`'s arguments and refuses a config SB3 cannot express
(Double DQN, MSE loss, per-episode ε decay). Runs alternate A B A B per seed
on one libtorch/torch thread each, and the table reports, per side and seed:
training wall seconds, environment steps/s, gradient updates/s, the greedy
mean over `eval_episodes` (100) fresh episodes of the final weights, each side
on start states of its own, and the ratio SB3 / trainer;
then, per side, the greedy scores' IQM and mean over the seeds with 95 %
bootstrap intervals (as `trainer train --seeds` reports them).

Run it through bench/run (which installs SB3 into the libtorch venv first):

    bench/run                                # both workloads, seeds 0 1 2
    bench/run --workloads zoo --seeds 0      # a quick look

Times are the training loop only: SB3's `model.learn()`, and the
"trained ... in X s" figure trainer prints (its loop, logging and
checkpoints included; start-up and the final evaluation excluded on both
sides).
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORKLOADS = {
    "zoo": ROOT / "bench" / "zoo_cartpole_dqn.toml",
    "course": ROOT / "bench" / "course_cartpole_dqn.toml",
}
GYM_IDS = {"cartpole": "CartPole-v1", "mountaincar": "MountainCar-v0", "acrobot": "Acrobot-v1"}


def gradient_updates(cfg):
    """Gradient steps trainer takes: every train_frequency-th step once more
    than learning_starts steps are collected (SB3's rule too)."""
    rounds = sum(
        1
        for step in range(cfg["learning_starts"] + 1, cfg["total_timesteps"] + 1)
        if step % cfg["train_frequency"] == 0
    )
    return rounds * cfg["gradient_steps"]


def sb3_kwargs(cfg, name):
    """stable_baselines3.DQN arguments for a trainer config, or an error."""
    allowed = {
        "algo": "dqn",
        "loss": "huber",
        "optimizer": "adam",
        "epsilon_schedule": "linear",
        "weight_init": "pytorch",
    }
    for key, want in allowed.items():
        if cfg.get(key, want) != want:
            sys.exit(f"error: {name}: {key} = '{cfg[key]}'; SB3's DQN can only run {key} = '{want}'")
    import torch

    return dict(
        learning_rate=cfg["learning_rate"],
        buffer_size=cfg["buffer_size"],
        learning_starts=cfg["learning_starts"],
        batch_size=cfg["batch_size"],
        tau=cfg["tau"],
        gamma=cfg["gamma"],
        train_freq=cfg["train_frequency"],
        gradient_steps=cfg["gradient_steps"],
        target_update_interval=cfg["target_network_frequency"],
        exploration_fraction=cfg["exploration_fraction"],
        exploration_initial_eps=cfg["start_e"],
        exploration_final_eps=cfg["end_e"],
        max_grad_norm=cfg["max_grad_norm"] if cfg["max_grad_norm"] > 0 else float("inf"),
        policy_kwargs=dict(net_arch=list(cfg["hidden"]), activation_fn=torch.nn.ReLU),
        device="cpu",
    )


def run_sb3(cfg, name, seed):
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(cfg.get("torch_threads", 1))
    env = gym.make(GYM_IDS[cfg["env"]])
    model = DQN("MlpPolicy", env, seed=seed, verbose=0, **sb3_kwargs(cfg, name))
    start = time.perf_counter()
    model.learn(total_timesteps=cfg["total_timesteps"])
    wall = time.perf_counter() - start
    eval_env = gym.make(GYM_IDS[cfg["env"]])
    eval_env.reset(seed=seed + 10_000)
    mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=cfg["eval_episodes"], deterministic=True)
    return wall, model._n_updates, float(mean)


def run_trainer(binary, config_path, seed):
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(
            [str(binary), "train", "--quiet", "--config", str(config_path), "--seed", str(seed),
             "--run-dir", str(Path(tmp) / "run")],
            capture_output=True, text=True,
        )
    if out.returncode != 0:
        sys.exit(f"error: trainer failed on {config_path.name} seed {seed}: {out.stderr.strip()}")
    trained = re.search(r"trained (\d+) steps, \d+ episodes in ([0-9.]+) s", out.stdout + out.stderr)
    greedy = re.search(r"greedy evaluation .*: mean (-?[0-9.]+)", out.stdout + out.stderr)
    if not trained or not greedy:
        sys.exit(f"error: could not read trainer's output:\n{out.stdout}{out.stderr}")
    return float(trained.group(2)), None, float(greedy.group(1))


def iqm(values):
    """The interquartile mean, as scipy.stats.trim_mean(x, 0.25) (and src/stats.rs)."""
    v = sorted(values)
    cut = len(v) // 4
    v = v[cut:len(v) - cut]
    return sum(v) / len(v)


def mean(values):
    return sum(values) / len(values)


def bootstrap(values, statistic, resamples=10_000):
    """The statistic with its 95 % percentile bootstrap interval, seeded."""
    import random

    rng = random.Random(0x5EEDB007)
    stats = sorted(statistic([rng.choice(values) for _ in values]) for _ in range(resamples))
    at = lambda q: stats[round((len(stats) - 1) * q)]
    return statistic(values), at(0.025), at(0.975)


def interval(e):
    return f"{e[0]:.1f} [{e[1]:.1f}, {e[2]:.1f}]"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--workloads", nargs="+", default=list(WORKLOADS), choices=list(WORKLOADS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--trainer", default=str(ROOT / "target" / "release" / "trainer"))
    args = parser.parse_args()
    binary = Path(args.trainer)
    if not binary.is_file():
        sys.exit(f"error: --trainer {binary}: no such binary; build it with cargo build --release")

    rows = []
    for workload in args.workloads:
        path = WORKLOADS[workload]
        cfg = tomllib.loads(path.read_text())
        sb3_kwargs(cfg, path.name)  # refuse before running anything
        updates = gradient_updates(cfg)
        steps = cfg["total_timesteps"]
        for seed in args.seeds:
            # A B A B: SB3 then trainer for each seed, one after the other.
            for side in ("sb3", "trainer"):
                print(f"{workload} seed {seed}: {side} ...", file=sys.stderr, flush=True)
                if side == "sb3":
                    wall, n_updates, greedy = run_sb3(cfg, path.name, seed)
                else:
                    wall, n_updates, greedy = run_trainer(binary, path, seed)
                n_updates = n_updates if n_updates is not None else updates
                rows.append(dict(workload=workload, seed=seed, side=side, wall=wall,
                                 sps=steps / wall, ups=n_updates / wall, greedy=greedy))
                print(f"  {wall:.1f} s, greedy {greedy:.1f}", file=sys.stderr, flush=True)

    cpu = "unknown CPU"
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    print(f"machine: {cpu}, {os.cpu_count()} cores; one torch thread per side")
    print()
    print("| workload | seed | SB3 s | trainer s | ratio | SB3 steps/s | trainer steps/s | SB3 updates/s | trainer updates/s | SB3 greedy | trainer greedy |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for workload in args.workloads:
        ratios = []
        for seed in args.seeds:
            a = next(r for r in rows if r["workload"] == workload and r["seed"] == seed and r["side"] == "sb3")
            b = next(r for r in rows if r["workload"] == workload and r["seed"] == seed and r["side"] == "trainer")
            ratio = a["wall"] / b["wall"]
            ratios.append(ratio)
            print(f"| {workload} | {seed} | {a['wall']:.1f} | {b['wall']:.1f} | {ratio:.2f}× | {a['sps']:.0f} | {b['sps']:.0f} "
                  f"| {a['ups']:.0f} | {b['ups']:.0f} | {a['greedy']:.1f} | {b['greedy']:.1f} |")
        print(f"| {workload} | median | | | {statistics.median(ratios):.2f}× "
              f"(spread {min(ratios):.2f}–{max(ratios):.2f}) | | | | | | |")
    print()
    print("| workload | side | seeds | wall s, all seeds | greedy IQM [95 % CI] | greedy mean [95 % CI] | seeds with greedy ≥ 475 |")
    print("|---|---|---|---|---|---|---|")
    for workload in args.workloads:
        for side in ("sb3", "trainer"):
            mine = [r for r in rows if r["workload"] == workload and r["side"] == side]
            greedy = [r["greedy"] for r in mine]
            print(f"| {workload} | {side} | {len(mine)} | {sum(r['wall'] for r in mine):.1f} "
                  f"| {interval(bootstrap(greedy, iqm))} | {interval(bootstrap(greedy, mean))} "
                  f"| {sum(g >= 475 for g in greedy)}/{len(greedy)} |")


if __name__ == "__main__":
    main()
