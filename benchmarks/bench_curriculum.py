"""Time one curriculum update at the paper's sizes: a pool of 1000 forward attempts x 50 targets,
values from paper-size networks (512x3), matching included, on every env id.

    python -m benchmarks.bench_curriculum [--env-ids FetchPush SawyerDoor] [--samples 10 1] [--bf16 both]

The pool is built from real random-action attempts of each env (``--distinct`` of them), in which
the task's goal coordinates phi_f are then made to move the way a pushed block, a closed door or a
walking point moves: still until a random step, then along a straight line at 0.2-1 x the success
threshold per step for a random stretch, then still again.  Random actions alone rarely move the
block or the door, which would flatter the per-trajectory deduplication; every other coordinate
gets a small perturbation, so every slot of the pool is a distinct trajectory.  T* and the
normalising distance are built as the training script builds them.  Prints, per env, the median
time of ``BidirectionalCurriculum.update`` for each ``--curriculum-value-samples`` value and
precision, the value pass's share, and the fraction of pool states the value pass still runs on.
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


def moving_pool(env_id, size, distinct, rng):
    task = E.get_task(env_id)
    env = E.make_env(env_id, seed=0)
    env.reset()
    n_f = len(task.phi_f)
    attempts = []
    for _ in range(distinct):
        states = [env.core.observation()]
        for _ in range(task.attempt_length):
            states.append(env.step(rng.uniform(-1, 1, task.action_dim))[0]["observation"])
        attempts.append(np.array(states))
    pool = []
    length = task.attempt_length + 1
    for i in range(size):
        s = attempts[i % distinct] + rng.normal(0, 1e-3, attempts[0].shape)
        start, stop = sorted(rng.integers(0, length, 2))
        speed = rng.uniform(0.2, 1.0) * task.threshold_f
        direction = rng.normal(size=n_f)
        direction /= np.linalg.norm(direction)
        moved = np.clip(np.arange(length) - start, 0, stop - start)[:, None] * speed * direction
        idx = list(task.phi_f)
        s[:, idx] = attempts[i % distinct][0, idx] + moved  # still, a straight stretch, still
        pool.append(s)
    env.close()
    return pool


def full_pass(task, states, mask, value_fn, dist, value_scale, v_min):
    """The value pass before the pruning: every pool state, duplicates included."""
    values = np.zeros(mask.shape)
    values[mask] = value_fn(states[:, 0], states, mask)
    return values, int(mask.sum())


def bench(env_id, samples, bf16, repeats, size, distinct, full=False):
    task = E.get_task(env_id)
    args = S.Args(env_id=env_id, bf16=bf16)
    rng = np.random.default_rng(0)
    pool = S.TrajectoryPool(size, task)
    pool.trajectories.extend(moving_pool(env_id, size, distinct, rng))
    k = args.num_curriculum_goals
    init_obs, goals = E.sample_initial_observations(env_id, k, seed=args.seed + 30_000)
    tg = goals if task.target_goals is None else task.target_goal_set(args.seed)[np.arange(k) % len(task.target_goals)]
    max_goal_distance = float(task.goal_distance(task.phi_f_of(init_obs)[:, None], tg[None]).max())
    agent = S.SACAgent(task.observation_dim + 2 * task.goal_dim, task.action_dim, args, torch.device("cpu"))
    value_fn = S.make_value_fn(agent, task, samples, args.gamma)
    timed = [0.0]  # value-pass seconds of the current update (it may call value_fn twice)

    def timed_value_fn(*xs):
        t0 = time.perf_counter()
        out = value_fn(*xs)
        timed[-1] += time.perf_counter() - t0
        return out

    timed_value_fn.goal_of = value_fn.goal_of

    totals, fractions = [], []
    pruned_pass = S.pool_values
    if full:
        S.pool_values = full_pass
    for _ in range(repeats):
        cur = S.BidirectionalCurriculum(task, args, init_obs, tg, max_goal_distance, np.random.default_rng(1))
        out = cur.update(pool, timed_value_fn)
        totals.append(out["update_seconds"])
        fractions.append(out["valued_fraction"])
        timed.append(0.0)
    timed.pop()
    S.pool_values = pruned_pass
    return float(np.median(totals)), float(np.median(timed)) if timed else 0.0, float(np.median(fractions))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-ids", nargs="+", default=list(E.ALL_ENV_IDS), choices=E.ALL_ENV_IDS)
    p.add_argument("--samples", type=int, nargs="+", default=[10, 1])
    p.add_argument("--bf16", choices=["off", "on", "both"], default="both")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--pool", type=int, default=1000)
    p.add_argument("--distinct", type=int, default=50, help="real attempts rolled out to build the pool")
    p.add_argument("--compare-full", action="store_true", help="also time the full value pass (fp32), interleaved")
    a = p.parse_args()
    precisions = {"off": [False], "on": [True], "both": [False, True]}[a.bf16]
    print(f"pool {a.pool} attempts, K = 50, networks 512x3, torch threads {torch.get_num_threads()}")
    cols = [f"{'bf16' if b else 'fp32'} update (value pass)" for b in precisions] + ["valued fraction"]
    cols += ["full pass, fp32", "full / pruned"] if a.compare_full else []
    print("| env id | states | samples | " + " | ".join(cols) + " |")
    print("|---|---|---|" + "---|" * len(cols))
    for env_id in a.env_ids:
        for m in a.samples:
            cells, fraction, fp32 = [], 0.0, None
            for bf16 in precisions:
                total, value, f = bench(env_id, m, bf16, a.repeats, a.pool, a.distinct)
                fraction = f
                fp32 = total if not bf16 else fp32
                cells.append(f"{total:.2f} s ({value:.2f} s)")
            cells.append(f"{fraction:.3f}")
            if a.compare_full:
                total, _, _ = bench(env_id, m, False, 1, a.pool, a.distinct, full=True)  # one repeat: slow
                cells += [f"{total:.2f} s", f"x{total / fp32:.1f}" if fp32 else "-"]
            states = a.pool * (E.get_task(env_id).attempt_length + 1)
            print(f"| {env_id} | {states:,} | {m} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
