"""Time one curriculum update at the paper's sizes: a pool of 1000 forward attempts (51 states
each) x 50 targets, values from paper-size networks (512x3), matching included.

    python benchmarks/bench_curriculum.py [--env-id FetchPush] [--samples 10 1] [--repeats 3] [--bf16]

The pool is built from real random-action attempts of the env (``--distinct`` of them,
re-used with small perturbations to fill 1000 slots, so every slot is a distinct trajectory
and gets its own value pass).  Prints the median time of ``BidirectionalCurriculum.update`` for
each ``--curriculum-value-samples`` value, split into the value pass and the rest.
"""

import argparse
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs_reset_free as E  # noqa: E402
import ibc_sac_continuous as S  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", default="FetchPush", choices=E.ALL_ENV_IDS)
    p.add_argument("--samples", type=int, nargs="+", default=[10, 1])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--pool", type=int, default=1000)
    p.add_argument("--distinct", type=int, default=100, help="real attempts rolled out to build the pool")
    p.add_argument("--bf16", action="store_true")
    a = p.parse_args()
    task = E.get_task(a.env_id)
    args = S.Args(env_id=a.env_id, bf16=a.bf16)
    rng = np.random.default_rng(0)
    env = E.make_env(a.env_id, seed=0)
    env.reset()
    attempts = []
    for _ in range(a.distinct):
        states = [env.core.observation()]
        for _ in range(task.attempt_length):
            states.append(env.step(rng.uniform(-1, 1, task.action_dim))[0]["observation"])
        attempts.append(np.array(states))
    pool = S.TrajectoryPool(a.pool, task)
    for i in range(a.pool):  # filled directly: every slot a distinct (perturbed) trajectory
        pool.trajectories.append(attempts[i % a.distinct] + rng.normal(0, 1e-3, attempts[0].shape))
    init_obs, goals = E.sample_initial_observations(a.env_id, args.num_curriculum_goals)
    tg = goals if task.target_goals is None else task.target_goal_set(args.seed)[
        np.arange(args.num_curriculum_goals) % len(task.target_goals)]
    agent = S.SACAgent(task.observation_dim + 2 * task.goal_dim, task.action_dim, args, torch.device("cpu"))
    print(f"{a.env_id}: pool {a.pool} x {len(attempts[0])} states, K={args.num_curriculum_goals}, "
          f"networks {args.actor_hidden_dim}x{args.actor_hidden_depth}, bf16={a.bf16}, "
          f"torch threads {torch.get_num_threads()}")
    for m in a.samples:
        value_fn = S.make_value_fn(agent, task, m, args.gamma)
        timed = {"value": []}

        def timed_value_fn(*xs):
            t0 = time.perf_counter()
            out = value_fn(*xs)
            timed["value"].append(time.perf_counter() - t0)
            return out

        totals = []
        for _ in range(a.repeats):
            cur = S.BidirectionalCurriculum(task, args, init_obs, tg, 1.0, np.random.default_rng(1))
            totals.append(cur.update(pool, timed_value_fn)["update_seconds"])
        tot, val = np.median(totals), np.median(timed["value"])
        print(f"  --curriculum-value-samples {m:3d}: update {tot:6.2f} s  (value pass {val:6.2f} s, "
              f"cost + matching {tot - val:5.2f} s)", flush=True)


if __name__ == "__main__":
    main()
