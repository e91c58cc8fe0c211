"""Training speed at the paper's sizes (512x3 MLPs, batch 512) on this machine.

    python -m benchmarks.bench_speed [--env-id FetchPush] [--steps 600] [--bf16]

Runs, one after the other in this process, ``--steps`` environment steps *after* learning starts
(one gradient step per env step) for:

* ``ibc``       ibc_sac_continuous.py with its defaults (curriculum + switching, 2 agents);
* ``naive``     the same script with --no-curriculum --no-auxiliary;
* ``ibc-bf16``, ``naive-bf16`` with --bf16 (when ``--bf16`` is given);
* with ``--c-learning``: ibc_c_learning.py and ibc_sac_continuous.py (both IBC without the
  curriculum) at the same sizes, C-learning's defaults (2x256 MLPs, batch 256);

and prints the env steps/s of each update phase (read from the run's tensorboard log, as a user
would: the SPS points' wall times from learning start to the end) plus the ratios the project
tracks (IBC / naive, bf16 speed-ups).  ``textbook`` times the SAC update alone (no env): the
script's ``SACAgent`` against a textbook one (two separate Q MLPs, unfused Adam, Adam on log
alpha), interleaved, on the same random batches.  The evaluation and the curriculum are left on
their default schedules; use ``--curriculum-update-frequency`` to stress the curriculum.
"""

import argparse
import contextlib
import io
import math
import os
import sys
import tempfile
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

import envs_reset_free
import ibc_c_learning
import ibc_sac_continuous


class TextbookSACAgent:
    """SAC as in textbooks / CleanRL: two independent Q networks, Adam everywhere (log alpha too)."""

    def __init__(self, in_dim, act_dim, args, device):
        self.args, self.device = args, device
        self.actor = ibc_sac_continuous.Actor(
            in_dim, act_dim, args.trunk_dim, args.actor_hidden_dim, args.actor_hidden_depth
        ).to(device)

        def q_net():
            return nn.Sequential(
                nn.Linear(in_dim + act_dim, args.critic_hidden_dim),
                nn.ReLU(),
                *[
                    m
                    for _ in range(args.critic_hidden_depth - 1)
                    for m in (nn.Linear(args.critic_hidden_dim, args.critic_hidden_dim), nn.ReLU())
                ],
                nn.Linear(args.critic_hidden_dim, 1),
            ).to(device)

        self.q1, self.q2, self.q1_t, self.q2_t = q_net(), q_net(), q_net(), q_net()
        self.q1_t.load_state_dict(self.q1.state_dict())
        self.q2_t.load_state_dict(self.q2.state_dict())
        self.q_opt = torch.optim.Adam(list(self.q1.parameters()) + list(self.q2.parameters()), lr=args.learning_rate)
        self.pi_opt = torch.optim.Adam(self.actor.parameters(), lr=args.learning_rate)
        self.log_alpha = torch.tensor(math.log(args.init_temperature), requires_grad=True)
        self.a_opt = torch.optim.Adam([self.log_alpha], lr=args.learning_rate)
        self.target_entropy = -float(act_dim)
        self.num_updates = 0

    def update(self, batch, global_step):
        x, a, r, xn = (torch.as_tensor(batch[k], dtype=torch.float32) for k in ("x", "action", "reward", "x_next"))
        alpha = self.log_alpha.exp().item()
        with torch.no_grad():
            an, logpn = self.actor.sample(xn)
            xan = torch.cat([xn, an], -1)
            y = r + self.args.gamma * (torch.min(self.q1_t(xan), self.q2_t(xan)).squeeze(-1) - alpha * logpn)
        xa = torch.cat([x, a], -1)
        q_loss = F.mse_loss(self.q1(xa).squeeze(-1), y) + F.mse_loss(self.q2(xa).squeeze(-1), y)
        self.q_opt.zero_grad()
        q_loss.backward()
        self.q_opt.step()
        if global_step % self.args.actor_update_frequency == 0 or self.num_updates == 0:
            ap, logp = self.actor.sample(x)
            xap = torch.cat([x, ap], -1)
            pi_loss = (alpha * logp - torch.min(self.q1(xap), self.q2(xap)).squeeze(-1)).mean()
            self.pi_opt.zero_grad()
            pi_loss.backward()
            self.pi_opt.step()
            a_loss = (-self.log_alpha.exp() * (logp.detach() + self.target_entropy)).mean()
            self.a_opt.zero_grad()
            a_loss.backward()
            self.a_opt.step()
        if global_step % self.args.critic_target_update_frequency == 0:
            with torch.no_grad():
                for net, tgt in ((self.q1, self.q1_t), (self.q2, self.q2_t)):
                    for p, tp in zip(net.parameters(), tgt.parameters()):
                        tp.lerp_(p, self.args.critic_target_tau)
        self.num_updates += 1
        return {"qf_loss": q_loss.detach()}


def random_batch(task, batch_size, rng):
    """A SAC batch of the task's shapes with random contents (speed does not depend on them)."""
    in_dim = task.observation_dim + 2 * task.goal_dim
    return {
        "x": rng.normal(size=(batch_size, in_dim)),
        "x_next": rng.normal(size=(batch_size, in_dim)),
        "action": rng.uniform(-1, 1, (batch_size, task.action_dim)),
        "reward": -rng.integers(0, 2, batch_size).astype(np.float32),
    }


def updates_per_second(agent, batch, steps):
    """``steps`` SAC updates of ``agent`` on ``batch`` after one warm-up update, per second."""
    agent.update(batch, 0)
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        agent.update(batch, step)
    return steps / (time.perf_counter() - t0)


def update_speed(agent_cls, a, steps):
    """SAC updates per second of ``agent_cls`` at the paper's sizes on random batches."""
    task, args = envs_reset_free.get_task(a.env_id), ibc_sac_continuous.Args(env_id=a.env_id)
    torch.manual_seed(a.seed)
    agent = agent_cls(task.observation_dim + 2 * task.goal_dim, task.action_dim, args, torch.device("cpu"))
    return updates_per_second(agent, random_batch(task, args.batch_size, np.random.default_rng(a.seed)), steps)


def run(name, extra, a, module=ibc_sac_continuous):
    if name == "textbook":
        return update_speed(TextbookSACAgent, a, a.steps)
    if name == "fused":
        return update_speed(ibc_sac_continuous.SACAgent, a, a.steps)
    args = module.Args(
        env_id=a.env_id,
        total_timesteps=a.learning_starts + a.steps,
        learning_starts=a.learning_starts,
        random_steps=min(400, a.learning_starts),
        eval_frequency=10**9,
        num_eval_episodes=1,
        log_frequency=100,
        seed=a.seed,
        checkpoint_frequency=0,
        **extra,
    )
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    with contextlib.redirect_stdout(io.StringIO()):  # the run's own progress lines would bury the figures
        result = module.train(args)
    if result["stopped_by"]:  # Ctrl-C (or SIGTERM) stopped the run after a step: stop the benchmark too
        print(f"interrupted by signal {result['stopped_by']} while timing {name}: stopped", file=sys.stderr)
        sys.exit(128 + result["stopped_by"])
    run_dir = result["run_dir"]
    events = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    events.Reload()
    points = [e for e in events.Scalars("charts/SPS") if e.step >= a.learning_starts]
    return (points[-1].step - points[0].step) / (points[-1].wall_time - points[0].wall_time)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env-id", default="FetchPush", choices=envs_reset_free.ALL_ENV_IDS)
    p.add_argument("--steps", type=int, default=600, help="env steps timed after learning starts (a multiple of 100)")
    p.add_argument("--learning-starts", type=int, default=800, help="a multiple of 100")
    p.add_argument("--curriculum-update-frequency", type=int, default=20)
    p.add_argument("--bf16", action="store_true", help="also time the bf16 autocast variants")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--c-learning", action="store_true", help="only compare the C-learning and SAC scripts")
    p.add_argument("--only", nargs="+", default=None, help="time only these configs (e.g. naive textbook)")
    p.add_argument("--repeats", type=int, default=1, help="interleaved repeats; the median is reported")
    a = p.parse_args()
    if a.steps % 100 or a.learning_starts % 100 or a.steps < 100:
        p.error(
            f"--steps {a.steps} and --learning-starts {a.learning_starts} must be multiples of 100 (steps >= 100): "
            "the SPS is read from log points every 100 steps"
        )
    os.chdir(tempfile.mkdtemp(prefix="ibc_bench_speed_"))  # tensorboard logs go to a scratch dir
    configs = [
        ("ibc", dict(curriculum_update_frequency=a.curriculum_update_frequency)),
        ("naive", dict(curriculum=False, auxiliary=False)),
        ("fused", {}),
        ("textbook", {}),
    ]
    if a.bf16:
        configs += [
            ("ibc-bf16", dict(curriculum_update_frequency=a.curriculum_update_frequency, bf16=True)),
            ("naive-bf16", dict(curriculum=False, auxiliary=False, bf16=True)),
        ]
    if a.c_learning:
        same = dict(
            critic_hidden_dim=256,
            critic_hidden_depth=2,
            actor_hidden_dim=256,
            actor_hidden_depth=2,
            batch_size=256,
            curriculum=False,
        )
        sps_c = run("c-learning", same, a, module=ibc_c_learning)
        sps_s = run("sac", same, a, module=ibc_sac_continuous)
        print(
            f"{a.env_id}, 2x256 MLPs, batch 256, no curriculum: C-learning {sps_c:.2f} env steps/s, "
            f"SAC {sps_s:.2f} env steps/s, ratio C/SAC = {sps_c / sps_s:.3f}"
        )
        return
    if a.only:
        configs = [c for c in configs if c[0] in a.only]
    runs = {name: [] for name, _ in configs}
    for r in range(a.repeats):  # interleaved, so slow drifts of the machine hit every config alike
        for name, extra in configs:
            runs[name].append(run(name, extra, a))
            unit = "SAC updates/s (no env)" if name in ("fused", "textbook") else "env steps/s (update phase)"
            print(
                f"{name:12s} {runs[name][-1]:7.2f} {unit}, {a.steps} steps, repeat {r + 1}, "
                f"torch threads {torch.get_num_threads()}",
                flush=True,
            )
    sps = {name: sorted(v)[len(v) // 2] for name, v in runs.items()}
    print()
    if "ibc" in sps and "naive" in sps:
        print(f"{a.env_id}: IBC / naive = {sps['ibc'] / sps['naive']:.3f} (median of {a.repeats})")
    if "fused" in sps and "textbook" in sps:
        ratios = [n / t for n, t in zip(runs["fused"], runs["textbook"])]
        print(
            f"{a.env_id}: SAC updates/s, ours / textbook = {sps['fused'] / sps['textbook']:.3f} (medians); per repeat "
            + ", ".join(f"{x:.3f}" for x in ratios)
        )
    if {"ibc", "naive", "ibc-bf16", "naive-bf16"} <= set(sps):
        print(f"bf16 speed-up: IBC x{sps['ibc-bf16'] / sps['ibc']:.2f}, naive x{sps['naive-bf16'] / sps['naive']:.2f}")


def main_until_ctrl_c(main) -> None:
    """Run a benchmark's main(): Ctrl-C ends it with one line and exit code 130, not a traceback."""
    try:
        main()
    except KeyboardInterrupt:
        print("interrupted by signal 2 (Ctrl-C): stopped", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main_until_ctrl_c(main)
