"""Hyperparameter search with Optuna, each trial a small group of seeds.

    scripts/tune --base configs/cartpole_ddqn_fast.toml --space bench/cartpole_fast_space.toml \\
        --study cartpole-fast --storage journal:runs/tune/journal.log --trials 30 --seeds 100-104 \\
        --objective steps --out configs/cartpole_ddqn_tuned.toml

A trial samples one value per key of the search space, trains
`trainer train --config BASE --seeds SEEDS --set KEY=VALUE ...` into
RUNS/<study>/trial-<n>, and scores the group: `final` (the default,
maximised) is the IQM over seeds of the final weights' greedy score on
fresh start states (summary.json); `steps` (minimised) is the median
over seeds of the steps each took until its final weights scored the
config's solved_threshold (a seed that did not counts as its whole
budget), for configs that stop at a target (eval_stop_at). While a
`final` trial trains, the mean of the latest rolling mean (metrics.csv)
of its seeds under way or done, at the steps its group has taken, goes to
Optuna's pruner (--pruner: the median pruner by default), which stops a
hopeless trial early (its group is sent SIGTERM and saves its state; the
trial is recorded as pruned).

--storage takes any Optuna storage: journal:PATH (a journal file, also on
shared storage across machines), sqlite:///PATH, postgresql://...; every
worker started with the same --study and --storage works on one study, so
several workers, on one machine or many, share the trials. --out writes
the best trial's config (its first seed's config.toml, kept in the study)
as a file `trainer train --config` runs.

The search space is a TOML file, one table per config key:

    [learning_rate]            # a float: low, high, optionally log = true
    low = 1e-3
    high = 1e-2
    log = true
    [learning_starts]          # an int: low and high integers, optionally step
    low = 100
    high = 1000
    step = 100
    [hidden]                   # a choice among TOML values
    choices = [[128, 128], [256, 256]]

scripts/tune runs this with the venv's Python (Optuna from
scripts/python-extras optuna) and the release binary.
"""

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path


def fail(message):
    sys.exit(f"error: scripts/tune: {message}")


def toml_text(value):
    """A TOML value as `--set` takes it."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    fail(f"a choice {value!r} is not a TOML number, string, boolean or array")


def read_space(path):
    """{key: how to sample it}, checked: each table a float or int range, or choices."""
    try:
        space = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        fail(f"--space {path}: {e}")
    if not space:
        fail(f"--space {path}: no keys; give one table per config key, e.g. [learning_rate] low = 1e-4 high = 1e-2")
    for key, spec in space.items():
        if not isinstance(spec, dict):
            fail(f"--space {path}: {key} is not a table; allowed: low/high (log, step) or choices")
        if "choices" in spec:
            if not isinstance(spec["choices"], list) or not spec["choices"]:
                fail(f"--space {path}: {key}.choices is not a non-empty array")
            continue
        low, high = spec.get("low"), spec.get("high")
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (low, high))
        if not numbers or low >= high:
            fail(f"--space {path}: {key} needs low < high (numbers), or choices = [...]")
        if spec.get("log") and low <= 0:
            fail(f"--space {path}: {key} has log = true and low {low}; a log range starts above 0")
    return space


def sample(trial, space):
    """One `KEY=VALUE` per key of the space, as `--set` takes it."""
    sets = []
    for key, spec in space.items():
        if "choices" in spec:
            texts = [toml_text(c) for c in spec["choices"]]
            sets.append(f"{key}={trial.suggest_categorical(key, texts)}")
        elif isinstance(spec["low"], int) and isinstance(spec["high"], int):
            value = trial.suggest_int(key, spec["low"], spec["high"], step=spec.get("step", 1), log=spec.get("log", False))
            sets.append(f"{key}={value}")
        else:
            value = trial.suggest_float(key, spec["low"], spec["high"], log=spec.get("log", False))
            sets.append(f"{key}={value!r}")
    return sets


def members(group):
    """The seed folders of a group, once group.json exists."""
    try:
        listed = json.loads((group / "group.json").read_text())["seeds"]
    except (OSError, ValueError, KeyError):
        return []
    return [group / m["dir"] for m in listed]


def latest(run):
    """(step, rolling mean) of a seed's last whole metrics.csv row, if any."""
    try:
        lines = (run / "metrics.csv").read_text().split("\n")[1:-1]
    except OSError:
        return None
    if not lines:
        return None
    fields = lines[-1].split(",")
    try:
        return int(fields[1]), float(fields[5])
    except (IndexError, ValueError):
        return None


def objective_value(summary, how):
    """The trial's score from the group's summary.json."""
    if how == "final":
        value = next(m for m in summary["metrics"] if m["name"] == "final greedy score")["iqm"]["value"]
        return float("nan") if value is None else value
    return statistics.median(seed_steps(summary, s) for s in summary["seeds"])


def seed_steps(summary, seed):
    """Steps until a seed's final weights scored solved_threshold; its budget if they did not."""
    solved = seed["final_greedy"] is not None and seed["final_greedy"] >= summary["solved_threshold"]
    return seed["steps"] if solved else seed["budget"]


def follow(trial, proc, group, args):
    """Waits for a trial's group, reporting to the pruner (`final` only);
    whether the pruner stopped it (with SIGTERM: its seeds save their state)."""
    while proc.poll() is None:
        time.sleep(args.report_every)
        if args.objective != "final":
            continue
        # The seeds under way or done (--jobs at a time), at the steps
        # the group has taken so far, so trials compare at equal work.
        points = [p for p in map(latest, members(group)) if p is not None]
        if not points:
            continue
        trial.report(statistics.mean(p[1] for p in points), sum(p[0] for p in points))
        if trial.should_prune():
            proc.send_signal(signal.SIGTERM)
            proc.wait()
            return True
    return False


def make_objective(args, space, optuna):
    def objective(trial):
        sets = sample(trial, space)
        group = Path(args.runs) / args.study / f"trial-{trial.number}"
        cmd = [args.trainer, "train", "--quiet", "--config", args.base, "--seeds", args.seeds,
               "--jobs", str(args.jobs), "--run-dir", str(group), "--force"]
        for s in sets + args.set:
            cmd += ["--set", s]
        trial.set_user_attr("group", str(group))
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            pruned = follow(trial, proc, group, args)
        finally:
            if proc.poll() is None:  # Ctrl-C here: the group saves its state too
                proc.send_signal(signal.SIGTERM)
                proc.wait()
        err = proc.stderr.read()
        if pruned:
            raise optuna.TrialPruned()
        if proc.returncode != 0:
            last = [l for l in err.splitlines() if l.strip()]
            fail(f"trial {trial.number} ({' '.join(sets)}): trainer exited {proc.returncode}: {last[-1] if last else ''}")
        summary = json.loads((group / "summary.json").read_text())
        budget = int(tomllib.loads((members(group)[0] / "config.toml").read_text())["total_timesteps"])
        for s in summary["seeds"]:
            s["budget"] = budget
        trial.set_user_attr("config", (members(group)[0] / "config.toml").read_text())
        trial.set_user_attr("per_seed", {str(s["seed"]): dict(final_greedy=s["final_greedy"], steps=s["steps"])
                                          for s in summary["seeds"]})
        value = objective_value(summary, args.objective)
        print(f"trial {trial.number}: {' '.join(sets)} -> {args.objective} {value}", file=sys.stderr, flush=True)
        if isinstance(value, float) and math.isnan(value):
            raise optuna.TrialPruned()  # no seed finished
        return value

    return objective


def storage(optuna, text):
    """An Optuna storage from --storage: journal:PATH, or a database URL."""
    if text.startswith("journal:"):
        path = Path(text[len("journal:"):])
        path.parent.mkdir(parents=True, exist_ok=True)
        from optuna.storages.journal import JournalFileBackend, JournalStorage
        return JournalStorage(JournalFileBackend(str(path)))
    if "://" not in text:
        fail(f"--storage {text}: allowed: journal:PATH, sqlite:///PATH, postgresql://USER@HOST/DB (any SQLAlchemy URL)")
    return text


def args_objective(study):
    return "final IQM" if study.direction.name == "MAXIMIZE" else "median steps"


def pruner(optuna, text):
    """--pruner: median (Optuna's MedianPruner after 3 trials), none, or threshold:LOW."""
    if text == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=0)
    if text == "none":
        return optuna.pruners.NopPruner()
    if text.startswith("threshold:"):
        try:
            return optuna.pruners.ThresholdPruner(lower=float(text[len("threshold:"):]))
        except ValueError:
            pass
    fail(f"--pruner {text}: allowed: median, none, threshold:LOW (stop a trial whose rolling mean is below LOW)")


def write_best(study, out):
    """The best trial's config as a file `trainer train --config` runs."""
    best = study.best_trial
    text = best.user_attrs["config"]
    params = " ".join(f"{k}={v}" for k, v in best.params.items())
    header = (f"# Found by scripts/tune, study {study.study_name}: trial {best.number} of "
              f"{len(study.trials)}, {args_objective(study)} {best.value:.6g} ({params}).\n")
    Path(out).write_text(header + text)
    print(f"wrote {out}: trial {best.number}, value {best.value}", file=sys.stderr)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", required=True, help="the config every trial starts from")
    parser.add_argument("--space", required=True, help="TOML search space, one table per key")
    parser.add_argument("--study", required=True, help="study name (workers with the same name and storage share it)")
    parser.add_argument("--storage", required=True, help="journal:PATH, sqlite:///PATH, postgresql://...")
    parser.add_argument("--trials", type=int, default=20, help="trials this worker runs")
    parser.add_argument("--seeds", default="0-4", help="each trial's seeds, as --seeds takes them")
    parser.add_argument("--jobs", type=int, default=1, help="seeds a trial trains at once")
    parser.add_argument("--objective", choices=["final", "steps"], default="final")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="fixed for every trial")
    parser.add_argument("--runs", default="runs/tune", help="where the trials' group folders go")
    parser.add_argument("--out", help="write the best trial's config here")
    parser.add_argument("--sampler-seed", type=int, help="TPE's seed (give each worker its own)")
    parser.add_argument("--pruner", default="median", help="median, none, or threshold:LOW")
    parser.add_argument("--report-every", type=float, default=2.0, help="seconds between pruning checks")
    parser.add_argument("--trainer", required=True, help="the trainer binary")
    args = parser.parse_args()
    try:
        import optuna
    except ImportError as e:
        fail(f"cannot import optuna ({e}); install it with scripts/python-extras optuna")
    if not Path(args.trainer).is_file():
        fail(f"--trainer {args.trainer}: no such binary; build it with cargo build --release")
    for flag, path in [("--base", args.base)]:
        if not Path(path).is_file():
            fail(f"{flag} {path}: no such file")
    if args.trials < 0:
        fail(f"--trials {args.trials}: a count of 0 or more")
    space = read_space(args.space)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=args.study,
        storage=storage(optuna, args.storage),
        load_if_exists=True,
        direction="maximize" if args.objective == "final" else "minimize",
        sampler=optuna.samplers.TPESampler(seed=args.sampler_seed),
        pruner=pruner(optuna, args.pruner),
    )
    study.optimize(make_objective(args, space, optuna), n_trials=args.trials)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    print(f"study {args.study}: {len(study.trials)} trials, {len(done)} complete", file=sys.stderr)
    if args.out and done:
        write_best(study, args.out)


if __name__ == "__main__":
    main()
