"""rliable's statistics on score vectors, for tests/rliable.rs.

Reads {"x": [...], "y": [...], "thresholds": [...]} (one task: each list
holds one final score a run) on stdin and prints, as JSON, rliable's point
estimates and 95 % percentile stratified-bootstrap intervals of the IQM and
mean of x, of the probability of improvement of x over y, and x's
performance profile (run-score distribution) at the thresholds.
"""

import json
import sys

import numpy as np
from rliable import library as rly
from rliable import metrics


def main():
    data = json.load(sys.stdin)
    x = np.asarray(data["x"], dtype=float).reshape(-1, 1)
    y = np.asarray(data["y"], dtype=float).reshape(-1, 1)
    thresholds = np.asarray(data["thresholds"], dtype=float)
    np.random.seed(0)
    out = {}
    for name, fn in [("iqm", metrics.aggregate_iqm), ("mean", metrics.aggregate_mean)]:
        point, ci = rly.get_interval_estimates({"x": x}, lambda s, fn=fn: np.array([fn(s)]), reps=5000)
        out[name] = [float(point["x"][0]), float(ci["x"][0][0]), float(ci["x"][1][0])]
    point, ci = rly.get_interval_estimates(
        {"xy": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=5000
    )
    out["poi"] = [float(point["xy"][0]), float(ci["xy"][0][0]), float(ci["xy"][1][0])]
    profiles, cis = rly.create_performance_profile({"x": x}, thresholds, reps=1000)
    out["profile"] = [[float(p), float(lo), float(hi)] for p, lo, hi in zip(profiles["x"], cis["x"][0], cis["x"][1])]
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
