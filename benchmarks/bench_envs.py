"""Random-action steps/s of every reset-free training env, or each evaluation env's success floor.

    python -m benchmarks.bench_envs [--steps 3000] [--repeats 2]
    python -m benchmarks.bench_envs --floor [--resets 1000]

Without ``--floor``: one line per env id, the best of ``--repeats`` runs of ``--steps`` uniformly
random actions on ``make_env(env_id)`` (no resets inside the timed loop).

With ``--floor``: one line per env id, the share of ``--resets`` resets of the evaluation env
(``make_eval_env(env_id, seed=10_001)``, the scripts' evaluation env of seed 1) whose goal is already
met where the episode starts.  That is the evaluation success rate of a policy that never moves
what the goal is about, the floor under a run's eval success.
"""

import argparse
import time

import numpy as np

import envs_reset_free


def speed(env_id: str, steps: int, repeats: int) -> str:
    env = envs_reset_free.make_env(env_id, seed=0)
    env.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, env.action_space.shape[0]))
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for act in actions:
            env.step(act)
        best = max(best, steps / (time.perf_counter() - t0))
    env.close()
    return f"{best:10.0f}"


def met_at_reset(env_id: str, resets: int, seed: int = 1) -> np.ndarray:
    """For each of ``resets`` resets of the evaluation env of a run of ``seed`` (the scripts seed it
    seed + 10,000), whether the episode's goal is met where it starts."""
    task = envs_reset_free.get_task(env_id)
    env = envs_reset_free.make_eval_env(env_id, seed=seed + 10_000)
    met = []
    for _ in range(resets):
        obs, _ = env.reset()
        met.append(bool(task.is_success(obs["achieved_goal"], obs["desired_goal"], "forward")))
    env.close()
    return np.array(met)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--floor", action="store_true", help="print each evaluation env's success floor instead")
    p.add_argument("--resets", type=int, default=1000, help="evaluation-env resets per env id (--floor)")
    p.add_argument("--env-ids", nargs="*", default=list(envs_reset_free.ALL_ENV_IDS))
    a = p.parse_args()
    print(f"{'env id':24s} {'met at reset' if a.floor else 'steps/s':>12s}")
    for env_id in a.env_ids:
        figure = f"{met_at_reset(env_id, a.resets).mean():10.3f}" if a.floor else speed(env_id, a.steps, a.repeats)
        print(f"{env_id:24s} {figure}")


if __name__ == "__main__":
    main()
