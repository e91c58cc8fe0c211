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
import time

import numpy as np
import torch

import envs_reset_free
import ibc_sac_continuous
from benchmarks.bench_speed import main_until_ctrl_c


def moving_pool(env_id, size, distinct, rng):
    task = envs_reset_free.get_task(env_id)
    env = envs_reset_free.make_env(env_id, seed=0)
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


def bench(env_id, samples, bf16, repeats, size, distinct, full=False):
    task = envs_reset_free.get_task(env_id)
    args = ibc_sac_continuous.Args(env_id=env_id, bf16=bf16)
    rng = np.random.default_rng(0)
    pool = ibc_sac_continuous.TrajectoryPool(size, task)
    pool.trajectories.extend(moving_pool(env_id, size, distinct, rng))
    k = args.num_curriculum_goals
    init_obs, goals = envs_reset_free.sample_initial_observations(env_id, k, seed=args.seed + 30_000)
    tg = goals if task.target_goals is None else task.target_goal_set(args.seed)[np.arange(k) % len(task.target_goals)]
    max_goal_distance = float(task.goal_distance(task.phi_f_of(init_obs)[:, None], tg[None]).max())
    agent = ibc_sac_continuous.SACAgent(
        task.observation_dim + 2 * task.goal_dim, task.action_dim, args, torch.device("cpu")
    )
    value_fn = ibc_sac_continuous.make_value_fn(agent, task, samples, args.gamma)
    timed = [0.0]  # value-pass seconds of the current update (it may call value_fn twice)

    def timed_value_fn(*xs):
        t0 = time.perf_counter()
        out = value_fn(*xs)
        timed[-1] += time.perf_counter() - t0
        return out

    timed_value_fn.goal_of = value_fn.goal_of

    totals, fractions = [], []
    for _ in range(repeats):
        cur = ibc_sac_continuous.BidirectionalCurriculum(
            task, args, init_obs, tg, max_goal_distance, np.random.default_rng(1)
        )
        if full:  # the value pass on every pool state: the reference the pruned pass is compared with
            t0 = time.perf_counter()
            states, mask = pool.padded()
            ibc_sac_continuous.match_curriculum(
                task,
                states,
                mask,
                timed_value_fn,
                cur.target_inits,
                tg,
                args.curriculum_c,
                cur.value_scale,
                -1.0 / (1.0 - args.gamma),
                exhaustive=True,
            )
            out = {"update_seconds": time.perf_counter() - t0, "valued_fraction": 1.0}
        else:
            out = cur.update(pool, timed_value_fn)
        totals.append(out["update_seconds"])
        fractions.append(out["valued_fraction"])
        timed.append(0.0)
    timed.pop()
    return float(np.median(totals)), float(np.median(timed)) if timed else 0.0, float(np.median(fractions))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--env-ids", nargs="+", default=list(envs_reset_free.ALL_ENV_IDS), choices=envs_reset_free.ALL_ENV_IDS
    )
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
            states = a.pool * (envs_reset_free.get_task(env_id).attempt_length + 1)
            print(f"| {env_id} | {states:,} | {m} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main_until_ctrl_c(main)
