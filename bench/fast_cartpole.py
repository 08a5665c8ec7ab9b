#!/usr/bin/env python3
"""The fewest environment steps until CartPole's greedy policy scores 500.

Runs `trainer train` on a few candidate configs (the base is
configs/cartpole_ddqn_fast.toml; each candidate changes a handful of keys
with --set), 5 seeds each, two runs at a time. Every run evaluates greedily
(10 episodes) every `eval_frequency` steps and stops at the first
evaluation that scores 500 (`eval_stop_at`). The table gives, per
candidate, the median over seeds of the steps and wall seconds to that
point (a run that never gets there counts as its whole budget), how many
seeds got there, and the final greedy mean of the kept weights on fresh
start states.

    bench/fast_cartpole.py [--seeds 0 1 2 3 4] [--jobs 2]

Needs a release build (cargo build --release); plain Python 3, no packages.
"""

import argparse
import re
import statistics
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASE = ROOT / "configs" / "cartpole_ddqn_fast.toml"

CANDIDATES = {
    # Each line was a step of the search; the shipped config is the winner.
    "shipped (256-256 He init, lr 4e-3, hard target every 250)": [],
    "lr 2e-3, soft tau 0.05 every 15 (shipped until this run)": ["learning_rate=2e-3", "tau=0.05", "target_network_frequency=15"],
    "weight_init pytorch (nn.Linear's default)": ["weight_init=pytorch"],
    "net 128-128": ["hidden=[128, 128]"],
    "lr 2e-3": ["learning_rate=2e-3"],
    "lr 8e-3": ["learning_rate=8e-3"],
    "soft tau 0.1 every 15": ["tau=0.1", "target_network_frequency=15"],
    "eps over 25 %": ["exploration_fraction=0.25"],
}


def run(binary, overrides, seed):
    with tempfile.TemporaryDirectory() as tmp:
        args = [str(binary), "train", "--quiet", "--config", str(BASE), "--seed", str(seed),
                "--run-dir", str(Path(tmp) / "run")]
        for o in overrides:
            args += ["--set", o]
        out = subprocess.run(args, capture_output=True, text=True)
    text = out.stdout + out.stderr
    if out.returncode != 0:
        sys.exit(f"error: trainer {' '.join(overrides)} seed {seed}: {text.strip()}")
    trained = re.search(r"trained (\d+) steps, \d+ episodes in ([0-9.]+) s", text)
    greedy = re.search(r"greedy evaluation .*: mean (-?[0-9.]+)", text)
    if not trained or not greedy:
        sys.exit(f"error: could not read trainer's output:\n{text}")
    steps = int(trained.group(1))
    # early_stop is off, so a run that ends before its budget was stopped by eval_stop_at.
    return dict(steps=steps, wall=float(trained.group(2)), reached=steps < budget(overrides),
                greedy=float(greedy.group(1)))


def budget(overrides):
    """total_timesteps of the base config, or of a candidate that sets it."""
    text = BASE.read_text() + "\n" + "\n".join(overrides)
    return int(re.findall(r"^total_timesteps\s*=\s*(\d+)", text, re.M)[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--trainer", default=str(ROOT / "target" / "release" / "trainer"))
    args = parser.parse_args()
    binary = Path(args.trainer)
    if not binary.is_file():
        sys.exit(f"error: --trainer {binary}: no such binary; build it with cargo build --release")

    jobs = [(name, seed) for name in CANDIDATES for seed in args.seeds]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(lambda j: (j, run(binary, CANDIDATES[j[0]], j[1])), jobs))

    print(f"base: {BASE.relative_to(ROOT)}; seeds {' '.join(map(str, args.seeds))}; {args.jobs} runs at a time")
    print()
    print("| candidate | seeds reaching 500 | median steps to 500 | median wall s | final greedy (mean of seeds) |")
    print("|---|---|---|---|---|")
    for name in CANDIDATES:
        rs = [r for (n, _), r in results if n == name]
        print(f"| {name} | {sum(r['reached'] for r in rs)}/{len(rs)} | {statistics.median(r['steps'] for r in rs):.0f} "
              f"| {statistics.median(r['wall'] for r in rs):.1f} | {statistics.mean(r['greedy'] for r in rs):.1f} |")


if __name__ == "__main__":
    main()
