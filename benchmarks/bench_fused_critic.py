"""The fused twin Q against two separate Q heads, everything else equal.

    python -m benchmarks.bench_fused_critic [--env-id FetchPush] [--updates 100] [--repeats 3]

Builds ibc_sac_continuous.py's ``SACAgent`` at the paper's sizes (512x3, batch 512) twice: as it
is (both Q heads as one ensemble, one batched matmul per layer) and with its critic replaced by
``SeparateHeadsCritic`` (the same trunk, then two ``nn.Sequential`` heads, as CleanRL writes
them), with the same optimizer and update.  Prints SAC updates per second and the time of one
curriculum value pass (2000 states x 10 sampled actions), fp32 and --bf16, median of
interleaved repeats.
"""

import argparse
import time

import numpy as np
import torch
import torch.nn as nn

import envs_reset_free
import ibc_sac_continuous
from benchmarks.bench_speed import random_batch, updates_per_second


class SeparateHeadsCritic(nn.Module):
    """The textbook twin Q: a shared trunk, then Q1 and Q2 as two independent MLPs."""

    def __init__(self, in_dim, act_dim, trunk_dim, hidden_dim, depth):
        super().__init__()
        self.num_q = 2
        self.trunk = nn.Sequential(nn.Linear(in_dim, trunk_dim), nn.LayerNorm(trunk_dim), nn.Tanh())
        self.q1 = ibc_sac_continuous.mlp(trunk_dim + act_dim, hidden_dim, depth, 1)
        self.q2 = ibc_sac_continuous.mlp(trunk_dim + act_dim, hidden_dim, depth, 1)
        self.apply(ibc_sac_continuous.orthogonal_init)

    def forward(self, x, action):
        h = torch.cat([self.trunk(x), action], dim=-1)
        return torch.stack([self.q1(h).squeeze(-1), self.q2(h).squeeze(-1)])


def q_values_for_many_actions(critic, x, actions):
    """The value pass with separate heads: every state repeated once per sampled action."""
    m, b, _ = actions.shape
    t = critic.trunk(x)
    h = torch.cat([t.unsqueeze(0).expand(m, b, t.shape[-1]), actions], -1).reshape(m * b, -1)
    return torch.stack([critic.q1(h), critic.q2(h)]).view(2, m, b)


def make_agent(task, separate_heads, bf16):
    args = ibc_sac_continuous.Args(env_id=task.env_id, bf16=bf16)
    in_dim = task.observation_dim + 2 * task.goal_dim
    agent = ibc_sac_continuous.SACAgent(in_dim, task.action_dim, args, torch.device("cpu"))
    if separate_heads:
        sizes = (in_dim, task.action_dim, args.trunk_dim, args.critic_hidden_dim, args.critic_hidden_depth)
        agent.critic, agent.critic_target = SeparateHeadsCritic(*sizes), SeparateHeadsCritic(*sizes)
        agent.critic_target.load_state_dict(agent.critic.state_dict())
        agent.critic_target.requires_grad_(False)
        agent.critic_optimizer = torch.optim.Adam(agent.critic.parameters(), lr=args.learning_rate, eps=1e-8, fused=True)
    return agent, args


def value_pass_seconds(agent, task, separate_heads, rng):
    states = rng.normal(size=(20, 100, task.observation_dim))
    x = np.concatenate([states.reshape(2000, -1), task.phi_f_of(states).reshape(2000, -1),
                        task.phi_f_of(states).reshape(2000, -1)], axis=1)
    many = q_values_for_many_actions if separate_heads else ibc_sac_continuous.q_values_for_many_actions
    t0 = time.perf_counter()
    with torch.no_grad():
        for a in range(0, 2000, 512):
            xb = torch.as_tensor(x[a:a + 512], dtype=torch.float32)
            with agent.mixed_precision():
                mu, log_std = agent.actor(xb)
            act, _ = ibc_sac_continuous.Actor.squash(mu.float(), log_std.float(), torch.randn((10,) + mu.shape))
            with agent.mixed_precision():
                many(agent.critic, xb, act).float()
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
        for separate in (False, True):
            for bf16 in (False, True):
                torch.manual_seed(repeat)
                agent, _ = make_agent(task, separate, bf16)
                speed = updates_per_second(agent, batch, a.updates)
                results.setdefault((separate, bf16), []).append((speed, value_pass_seconds(agent, task, separate, rng)))
    print(f"{a.env_id}, 512x3, batch 512, {a.updates} updates, median of {a.repeats} interleaved repeats, "
          f"torch threads {torch.get_num_threads()}")
    print("| critic | precision | SAC updates/s | value pass, 2000 states x 10 actions |")
    print("|---|---|---|---|")
    med = {}
    for (separate, bf16), values in results.items():
        med[separate, bf16] = float(np.median([v for v, _ in values]))
        print(f"| {'separate heads' if separate else 'fused (ours)'} | {'bf16' if bf16 else 'fp32'} | "
              f"{med[separate, bf16]:.1f} | {np.median([s for _, s in values]):.3f} s |")
    print(f"fused / separate: fp32 x{med[False, False] / med[True, False]:.3f}, bf16 x{med[False, True] / med[True, True]:.3f}; "
          f"bf16 speed-up: fused x{med[False, True] / med[False, False]:.2f}, separate x{med[True, True] / med[True, False]:.2f}")


if __name__ == "__main__":
    main()
