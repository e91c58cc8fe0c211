"""The fused twin Q against the plain one, everything else equal.

    python -m benchmarks.bench_fused_critic [--env-id FetchPush] [--updates 100] [--repeats 3]

Builds ibc_sac_continuous.py's ``SACAgent`` at the paper's sizes (512x3, batch 512) twice: with
its default ``FusedCritic`` (both Q heads as one ensemble, one batched matmul per layer) and
with ``--no-fused-critic``'s plain ``Critic`` (the same trunk, then two ``nn.Sequential`` heads,
as CleanRL writes them), with the same optimizer and update.  Prints SAC updates per second and
the time of one curriculum value pass (the script's ``make_value_fn`` on 2000 states x 10
sampled actions), fp32 and --bf16, median of interleaved repeats.
"""

import argparse
import time

import numpy as np
import torch

import envs_reset_free
import ibc_sac_continuous
from benchmarks.bench_speed import main_until_ctrl_c, random_batch, updates_per_second


def make_agent(task, fused, bf16):
    args = ibc_sac_continuous.Args(env_id=task.env_id, bf16=bf16, fused_critic=fused)
    in_dim = task.observation_dim + 2 * task.goal_dim
    return ibc_sac_continuous.SACAgent(in_dim, task.action_dim, args, torch.device("cpu")), args


def value_pass_seconds(agent, args, task, rng):
    value_fn = ibc_sac_continuous.make_value_fn(agent, task, 10, args.gamma)
    states = rng.normal(size=(20, 100, task.observation_dim))
    t0 = time.perf_counter()
    value_fn(states[:, 0], states, np.ones((20, 100), dtype=bool))
    return time.perf_counter() - t0


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", default="FetchPush", choices=envs_reset_free.ALL_ENV_IDS)
    p.add_argument("--updates", type=int, default=100)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    task = envs_reset_free.get_task(a.env_id)
    rng = np.random.default_rng(0)
    batch = random_batch(task, ibc_sac_continuous.Args().batch_size, rng)
    results = {}
    for repeat in range(a.repeats):  # interleaved, so slow drifts of the machine hit every config alike
        for fused in (True, False):
            for bf16 in (False, True):
                torch.manual_seed(repeat)
                agent, args = make_agent(task, fused, bf16)
                speed = updates_per_second(agent, batch, a.updates)
                results.setdefault((fused, bf16), []).append((speed, value_pass_seconds(agent, args, task, rng)))
    print(
        f"{a.env_id}, 512x3, batch 512, {a.updates} updates, median of {a.repeats} interleaved repeats, "
        f"torch threads {torch.get_num_threads()}"
    )
    print("| critic | precision | SAC updates/s | value pass, 2000 states x 10 actions |")
    print("|---|---|---|---|")
    med = {}
    for (fused, bf16), values in results.items():
        med[fused, bf16] = float(np.median([v for v, _ in values]))
        print(
            f"| {'FusedCritic (default)' if fused else 'Critic (--no-fused-critic)'} | {'bf16' if bf16 else 'fp32'} | "
            f"{med[fused, bf16]:.1f} | {np.median([s for _, s in values]):.3f} s |"
        )
    print(
        f"fused / plain: fp32 x{med[True, False] / med[False, False]:.3f}, "
        f"bf16 x{med[True, True] / med[False, True]:.3f}; "
        f"bf16 speed-up: fused x{med[True, True] / med[True, False]:.2f}, "
        f"plain x{med[False, True] / med[False, False]:.2f}"
    )


if __name__ == "__main__":
    main_until_ctrl_c(main)
