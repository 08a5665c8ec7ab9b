"""The table bench/extensions prints for one env: per variant the median
and range over the seeds of the steps until the greedy mean first reached
475 (cartpole, read from each seed's eval/episodic_return in TensorBoard)
or of the final weights' greedy mean on fresh episodes (the other envs, from the
group's summary.json), with the group's wall time.

    python bench/extensions_table.py ENV GROUP_DIR...
"""

import json
import os
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PYTHON = os.environ.get(
    "TRAINER_PYTHON", os.path.expanduser("~/.cache/trainer/torch-2.13.0/bin/python")
)


def first_eval_at(run, threshold):
    """The step of the first greedy evaluation at or above `threshold`, else None."""
    out = subprocess.run(
        [PYTHON, os.path.join(ROOT, "tests/read_tensorboard.py"), run],
        capture_output=True, text=True, check=True,
    )
    points = json.loads(out.stdout)["scalars"].get("eval/episodic_return", [])
    return next((step for step, value in sorted(points) if value >= threshold), None)


def spread(values):
    return f"{statistics.median(values):.1f} [{min(values):.1f}, {max(values):.1f}]"


def main(env, groups):
    cartpole = env == "cartpole"
    head = "steps to greedy 475: median [min, max]" if cartpole else "final greedy: median [min, max]"
    print(f"\n{env}\n\n| variant | {head} | per seed | seeds reaching it | wall s (5 seeds, 2 at a time) |")
    print("|---|---|---|---|---|")
    for group in groups:
        summary = json.load(open(os.path.join(group, "summary.json")))
        seeds = sorted(summary["seeds"], key=lambda s: s["seed"])
        wall = float(open(os.path.join(group, "wall_seconds")).read())
        name = os.path.basename(group)
        if cartpole:
            steps = [first_eval_at(s["run"], 475.0) for s in seeds]
            reached = [s for s in steps if s is not None]
            # A seed that never reached it counts at the whole budget (a lower bound).
            counted = [s if s is not None else 100000 for s in steps]
            per_seed = ", ".join(str(s) if s is not None else ">100000" for s in steps)
            print(f"| {name} | {spread(counted)} | {per_seed} | {len(reached)}/{len(steps)} | {wall:.0f} |")
        else:
            scores = [s["final_greedy"] for s in seeds]
            per_seed = ", ".join(f"{v:.1f}" for v in scores)
            print(f"| {name} | {spread(scores)} | {per_seed} | | {wall:.0f} |")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
