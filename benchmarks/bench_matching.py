"""Time matching.py's two solvers on the training shape (N=1000 trajectories x K=50 targets).

    python -m benchmarks.bench_matching [--n 1000 --k 50 --trials 30]

Prints the median wall time of each method over random U[0,1) instances, and checks that both
reach the same optimal total on every instance.
"""

import argparse
import time

import numpy as np

from matching import METHODS, matching_cost, min_cost_matching


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--k", type=int, default=50)
    p.add_argument("--trials", type=int, default=30)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    times = {m: [] for m in METHODS}
    max_gap = 0.0
    for m in METHODS:  # warm-up: first calls pay for imports and allocations
        min_cost_matching(rng.uniform(0, 1, (a.n, a.k)), method=m)
    for _ in range(a.trials):
        cost = rng.uniform(0, 1, (a.n, a.k))
        totals = {}
        for m in METHODS:
            t0 = time.perf_counter()
            rows = min_cost_matching(cost, method=m)
            times[m].append(time.perf_counter() - t0)
            totals[m] = matching_cost(cost, rows)
        max_gap = max(max_gap, abs(totals["mcmf"] - totals["scipy"]))
    print(f"N={a.n} K={a.k} trials={a.trials}")
    for m in METHODS:
        t = np.array(times[m]) * 1e3
        print(f"  {m:6s} median {np.median(t):7.3f} ms   (min {t.min():.3f}, max {t.max():.3f})")
    print(f"  max |total_mcmf - total_scipy| = {max_gap:.3e}")


if __name__ == "__main__":
    main()
