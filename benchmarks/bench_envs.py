"""Random-action steps/s of every reset-free training env (no resets inside the timed loop).

    python -m benchmarks.bench_envs [--steps 3000] [--repeats 2]

Prints one line per env id: the best of ``--repeats`` runs of ``--steps`` uniformly random
actions on ``make_env(env_id)``.
"""

import argparse
import time

import numpy as np

import envs_reset_free


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--env-ids", nargs="*", default=list(envs_reset_free.ALL_ENV_IDS))
    a = p.parse_args()
    print(f"{'env id':24s} {'steps/s':>10s}")
    for env_id in a.env_ids:
        env = envs_reset_free.make_env(env_id, seed=0)
        env.reset()
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, (a.steps, env.action_space.shape[0]))
        best = 0.0
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            for act in actions:
                env.step(act)
            best = max(best, a.steps / (time.perf_counter() - t0))
        env.close()
        print(f"{env_id:24s} {best:10.0f}")


if __name__ == "__main__":
    main()
