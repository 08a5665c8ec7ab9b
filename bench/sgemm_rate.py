"""One core's single-precision matrix-product rate through libtorch (the
same MKL sgemm the direct path calls), on a large square product and on
the shapes of the `cleanrl-dqn` update (128 rows, a 120-84 MLP), for the
arithmetic in docs/speed.md.

    taskset -c 1 "$TRAINER_VENV/bin/python" bench/sgemm_rate.py

Prints GFLOP/s per shape, the best of five timed loops.
"""

import time

import torch


def rate(m, k, n, reps):
    a, b, c = torch.randn(m, k), torch.randn(k, n), torch.empty(m, n)
    for _ in range(10):
        torch.mm(a, b, out=c)
    best = float("inf")
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(reps):
            torch.mm(a, b, out=c)
        best = min(best, (time.perf_counter() - start) / reps)
    return 2 * m * k * n / best / 1e9


def main():
    torch.set_num_threads(1)
    for name, shape, reps in [
        ("[2048, 2048] x [2048, 2048]", (2048, 2048, 2048), 3),
        ("[128, 120] x [120, 84] (layer 2 forward)", (128, 120, 84), 2000),
        ("[128, 84] x [84, 120] (layer 2 input gradient)", (128, 84, 120), 2000),
        ("[84, 128] x [128, 120] (layer 2 weight gradient)", (84, 128, 120), 2000),
    ]:
        print(f"{name}: {rate(*shape, reps):.1f} GFLOP/s")


if __name__ == "__main__":
    main()
