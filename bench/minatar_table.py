"""The MinAtar learning table and curves of docs/minatar.md, from the run
folders of `trainer train --env minatar-<game>-full --seeds ...` groups:
per game the final weights' greedy mean (100 fresh episodes) of each seed,
their mean with a 95 % percentile-bootstrap interval over seeds (10 000
resamples), the mean of each seed's last 100 training episodes and its
wall time, and how many seeds' final weights reach the paper's DQN score
at 5 M frames; and one panel a game of the training return (each seed's
mean over the last 100 episodes, then the mean over seeds) against
frames, beside that score.

    python bench/minatar_table.py --out curves.png GROUP_DIR...

`--out` needs matplotlib (`$TRAINER_VENV/bin/pip install matplotlib`).
"""

import csv
import glob
import json
import os
import random
import sys

# The paper's DQN at 5 M frames (Young & Tian 2019, read off the package's
# published curves, 30 runs each).
PAPER = {"asterix": 17, "breakout": 10, "freeway": 50, "seaquest": 20, "space-invaders": 43}


def runs(groups):
    """(game, seed, run folder) of every finished run in the groups."""
    for group in groups:
        for run in sorted(glob.glob(os.path.join(group, "minatar-*"))):
            if os.path.exists(os.path.join(run, "eval.json")):
                name = os.path.basename(run).split("__")
                game = name[0].removeprefix("minatar-").removesuffix("-full")
                yield game, int(name[2]), run


def bootstrap(values, n=10_000, seed=0):
    rng = random.Random(seed)
    means = sorted(sum(rng.choices(values, k=len(values))) / len(values) for _ in range(n))
    return means[int(0.025 * n)], means[int(0.975 * n) - 1]


def curve(run):
    """(frames, mean of the last 100 training returns) after each episode, and the wall time."""
    with open(os.path.join(run, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    returns = [float(r["return"]) for r in rows]
    points = [(int(r["step"]), sum(returns[max(0, i - 99) : i + 1]) / (i + 1 - max(0, i - 99))) for i, r in enumerate(rows)]
    return points, float(rows[-1]["wall_seconds"])


def main():
    args = sys.argv[1:]
    out = None
    if args[:1] == ["--out"]:
        out, args = args[1], args[2:]
    games = {}
    for game, seed, run in runs(args):
        with open(os.path.join(run, "eval.json")) as f:
            e = json.load(f)
        points, seconds = curve(run)
        games.setdefault(game, []).append((seed, e["mean"], e["training"]["last_episodes_mean"], seconds, points, e["update"]))
    print("| game | seeds | final weights, seed by seed (100 episodes each) | mean [95 % bootstrap over seeds] | last 100 training episodes | s a run | the paper's DQN at 5 M frames | seeds at or above it |")
    print("|---|---|---|---|---|---|---|---|")
    for game in sorted(games):
        rows = sorted(games[game])
        finals = [r[1] for r in rows]
        lo, hi = bootstrap(finals)
        mean = sum(finals) / len(finals)
        last = sum(r[2] for r in rows) / len(rows)
        secs = [r[3] for r in rows]
        print(
            f"| {game} | {', '.join(str(r[0]) for r in rows)} | {' / '.join(f'{v:.2f}' for v in finals)} | {mean:.2f} [{lo:.2f}, {hi:.2f}] | {last:.2f} | {min(secs):.0f}–{max(secs):.0f} | about {PAPER[game]} | {sum(v >= PAPER[game] for v in finals)} of {len(finals)} |"
        )
    print("update paths:", sorted({r[5] for rows in games.values() for r in rows}))
    if out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(games), figsize=(4 * len(games), 3.2), squeeze=False)
        axes = axes[0]
        for ax, game in zip(axes, sorted(games)):
            rows = games[game]
            end = max(p[0] for r in rows for p in r[4])
            grid = list(range(0, end + 1, max(1, end // 50)))
            mean = []
            for x in grid:
                at = [next((v for s, v in reversed(r[4]) if s <= x), 0.0) for r in rows]
                mean.append(sum(at) / len(at))
            for r in rows:
                ax.plot([p[0] for p in r[4]], [p[1] for p in r[4]], color="0.75", lw=0.8)
            ax.plot(grid, mean, color="C0", lw=2, label=f"mean of {len(rows)} seeds")
            ax.axhline(PAPER[game], color="C3", ls="--", lw=1, label="paper's DQN at 5 M")
            ax.set_title(game)
            ax.set_xlabel("frames")
        axes[0].set_ylabel("training return (last 100 episodes)")
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out, dpi=80)


main()
