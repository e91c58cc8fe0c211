# IBC: Demonstration-free Autonomous RL via Implicit and Bidirectional Curriculum
# (Kim, Cho & Kim, ICML 2023), with SAC + HER agents.  CleanRL-style single file: read it top to
# bottom next to the paper -- Args -> networks -> HER buffer -> curriculum -> the non-episodic
# loop with the switching rule (Algorithm 1) -> evaluation.
#
#   python ibc_sac_continuous.py --env-id FetchPush                    # IBC
#   python ibc_sac_continuous.py --env-id FetchPush --no-curriculum    # IBC w/o bidirectional curriculum
#   python ibc_sac_continuous.py --env-id FetchPush --no-curriculum --no-auxiliary   # naive reset-free RL
#   python ibc_sac_continuous.py --env-id FetchPush --always-auxiliary # FBRL-style: backward after every forward
#   python ibc_sac_continuous.py --env-id FetchPush --oracle           # episodic SAC+HER (oracle RL)
#
# Every per-environment fact (goal maps, thresholds, horizons, T*, noise) comes from the task
# table of envs_reset_free.py; this file never branches on the env id.
import collections
import glob
import json
import math
import os
import random
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, fields
from typing import Literal, Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro

import envs_reset_free
from matching import matching_cost, min_cost_matching


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run name)"""
    run_name: Optional[str] = None
    """the run's directory under runs/ (default: env id, experiment, variant, seed, start time and process id)"""
    seed: int = 1
    """seed of the experiment (python, numpy, torch and the envs)"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """if toggled, use CUDA when it is available"""
    track: bool = False
    """if toggled, also log to Weights and Biases (needs `pip install wandb`)"""
    wandb_project_name: str = "ibc"
    """the wandb project name"""
    wandb_entity: Optional[str] = None
    """the entity (team) of the wandb project"""
    capture_video: bool = False
    """if toggled, record the first (counted) episode of every evaluation to `videos/<run-name>/`"""
    save_model: bool = False
    """if toggled, save both agents to `runs/<run-name>/<exp-name>.cleanrl_model` (also on a crash)"""
    checkpoint_frequency: int = 50_000
    """write a resumable checkpoint to runs/<run-name>/ every this many env steps, at the end and on SIGTERM/SIGINT/SIGUSR1 (0: never); rerunning with the same --run-name resumes"""

    # ---- environment and budget -------------------------------------------------------------
    env_id: str = "FetchPush"
    """the task: FetchPush, FetchPickAndPlace, FetchReach, PointUMaze, TabletopManipulation, SawyerDoor (or SawyerDoorVel)"""
    total_timesteps: Optional[int] = None
    """total environment steps (default: the task table's budget, 1e6 or 2e6)"""
    eval_frequency: int = 10000
    """evaluate the forward policy every this many environment steps (and at step 0 and the end)"""
    num_eval_episodes: int = 20
    """episodes per evaluation"""
    log_frequency: int = 1000
    """print a progress line and log losses every this many environment steps"""

    # ---- SAC (paper Table 2) -----------------------------------------------------------------
    critic_hidden_dim: int = 512
    """width of the critic's hidden layers"""
    critic_hidden_depth: int = 3
    """number of hidden layers of each Q head"""
    critic_target_tau: float = 0.01
    """soft-update coefficient of the target critic"""
    critic_target_update_frequency: int = 2
    """update the target critic when the global step is a multiple of this"""
    actor_hidden_dim: int = 512
    """width of the actor's hidden layers"""
    actor_hidden_depth: int = 3
    """number of hidden layers of the actor"""
    actor_update_frequency: int = 2
    """update actor and temperature when the global step is a multiple of this"""
    trunk_dim: int = 50
    """width of the LayerNorm+tanh input trunk of actor and critic"""
    batch_size: int = 512
    """SAC batch size of both agents (the released code halved the forward batch by accident)"""
    gamma: float = 0.99
    """discount factor"""
    learning_rate: float = 1e-4
    """Adam learning rate of actor and critic"""
    init_temperature: float = 0.5
    """initial (and maximal) entropy temperature alpha"""
    temperature_lr: float = 1e-5
    """step size of the plain-SGD temperature rule"""
    min_temperature: float = 1e-3
    """lower clamp of alpha"""
    buffer_size: int = 1_000_000
    """capacity of each agent's replay buffer (transitions)"""
    random_steps: int = 400
    """uniformly random actions for the first this many steps"""
    learning_starts: int = 800
    """no gradient updates before this global step"""
    her_future_k: int = 4
    """HER 'future' ratio k: a fraction k/(k+1) of every batch is relabelled"""
    bf16: bool = False
    """if toggled, run the network matmuls under bfloat16 autocast (fast on CPUs with AMX)"""

    # ---- bidirectional curriculum (Section 4.2) ---------------------------------------------
    curriculum_pool_size: int = 1000
    """number of past forward attempts kept as curriculum candidates"""
    num_curriculum_goals: int = 50
    """K: size of the target sample T* and of the matched curriculum"""
    curriculum_update_frequency: int = 20
    """solve the matching of Eq. (hgg) after every this many forward attempts"""
    curriculum_c: float = 3.0
    """c of Eq. (hgg_cost): weight of the initial-state distance"""
    lipschitz_l: float = 5.0
    """L of Eq. (hgg_cost): the Lipschitz constant dividing the value bias"""
    curriculum_value_samples: int = 10
    """actions sampled per pool state to estimate V(s0, g) = E_a[min Q] in the cost"""
    value_scaling: Literal["normalized", "raw"] = "normalized"
    """'normalized': -V*(1-gamma)*max_goal_distance/L (V and distances normalised, as the released code); 'raw': -V/L literally"""
    matching_method: Literal["scipy", "mcmf"] = "scipy"
    """solver of Eq. (hgg): scipy's linear_sum_assignment (fast) or our min-cost max-flow (same optimum)"""
    goal_draws: int = 2
    """draws of a curriculum goal that is already satisfied at the current state before giving up"""

    # ---- variants ------------------------------------------------------------------------------
    curriculum: bool = True
    """use the bidirectional curriculum; --no-curriculum draws goals from the task's own distributions"""
    auxiliary: bool = True
    """use the auxiliary agent; --no-auxiliary (with --no-curriculum) is naive reset-free RL"""
    always_auxiliary: bool = False
    """activate the auxiliary agent after every forward attempt (FBRL), not only after failures"""
    oracle: bool = False
    """episodic SAC+HER: a true reset and an evaluation goal before every attempt (the paper's oracle RL)"""


# =============================================================================================
# Networks (paper Table 2): LayerNorm+tanh trunk, 3x512 ReLU MLPs, orthogonal init
# =============================================================================================
LOG_STD_MIN, LOG_STD_MAX = -10.0, 2.0


def mlp(in_dim, hidden_dim, depth, out_dim):
    layers, d = [], in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, hidden_dim), nn.ReLU()]
        d = hidden_dim
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def orthogonal_init(module):
    if isinstance(module, nn.Linear):
        nn.init.orthogonal_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, EnsembleLinear):
        with torch.no_grad():
            for e in range(module.weight.shape[0]):  # member e is (in, out): an nn.Linear weight transposed
                w = torch.empty(module.weight.shape[2], module.weight.shape[1])
                nn.init.orthogonal_(w)
                module.weight[e].copy_(w.T)
            module.bias.zero_()


class EnsembleLinear(nn.Module):
    """E independent linear layers applied in one batched matmul: (E, B, in) -> (E, B, out)."""

    def __init__(self, ensemble_size, in_dim, out_dim):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(ensemble_size, in_dim, out_dim))
        self.bias = nn.Parameter(torch.zeros(ensemble_size, 1, out_dim))

    def forward(self, x):
        return torch.baddbmm(self.bias, x, self.weight)


class Critic(nn.Module):
    """Twin Q as one fused ensemble: a shared trunk, then both Q heads in batched matmuls."""

    def __init__(self, in_dim, act_dim, trunk_dim, hidden_dim, depth, num_q=2):
        super().__init__()
        self.num_q = num_q
        self.trunk = nn.Sequential(nn.Linear(in_dim, trunk_dim), nn.LayerNorm(trunk_dim), nn.Tanh())
        dims = [trunk_dim + act_dim] + [hidden_dim] * depth + [1]
        self.heads = nn.ModuleList(EnsembleLinear(num_q, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.apply(orthogonal_init)

    def forward(self, x, action):
        """Q values of shape (num_q, B)."""
        h = torch.cat([self.trunk(x), action], dim=-1)
        h = h.unsqueeze(0).expand(self.num_q, *h.shape)
        for i, layer in enumerate(self.heads):
            h = layer(h)
            if i < len(self.heads) - 1:
                h = F.relu(h)
        return h.squeeze(-1)

    def forward_many_actions(self, x, actions):
        """Q for M actions per state, actions (M, B, A) -> (num_q, M, B).  The trunk and the state
        part of the first layer run once per state, not once per action (the curriculum's value
        pass evaluates 10 actions for each of ~50k pool states)."""
        first = self.heads[0]
        t = self.trunk(x)  # (B, trunk)
        n_t = t.shape[-1]
        h_state = torch.baddbmm(first.bias, t.unsqueeze(0).expand(self.num_q, *t.shape), first.weight[:, :n_t])
        m, b, a = actions.shape
        h_action = torch.bmm(actions.reshape(1, m * b, a).expand(self.num_q, m * b, a), first.weight[:, n_t:])
        h = F.relu(h_action.view(self.num_q, m, b, -1) + h_state.unsqueeze(1)).view(self.num_q, m * b, -1)
        for i, layer in enumerate(self.heads[1:]):
            h = layer(h)
            if i < len(self.heads) - 2:
                h = F.relu(h)
        return h.view(self.num_q, m, b)


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy; log sigma mapped into [-10, 2] by a tanh."""

    def __init__(self, in_dim, act_dim, trunk_dim, hidden_dim, depth):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(in_dim, trunk_dim), nn.LayerNorm(trunk_dim), nn.Tanh())
        self.policy = mlp(trunk_dim, hidden_dim, depth, 2 * act_dim)
        self.apply(orthogonal_init)

    def forward(self, x):
        mu, raw_log_std = self.policy(self.trunk(x)).chunk(2, dim=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(raw_log_std) + 1.0)
        return mu, log_std

    @staticmethod
    def squash(mu, log_std, eps):
        """a = tanh(mu + sigma * eps) and log pi(a) summed over action dims."""
        u = mu + log_std.exp() * eps
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)  # tanh Jacobian
        return torch.tanh(u), log_prob

    def sample(self, x):
        mu, log_std = self(x)
        mu, log_std = mu.float(), log_std.float()
        return self.squash(mu, log_std, torch.randn_like(mu))


class SACAgent:
    """One goal-conditioned SAC agent (the forward pi_f/Q_f or the auxiliary pi_a/Q_a)."""

    def __init__(self, in_dim, act_dim, args: Args, device):
        self.args, self.device = args, device
        self.actor = Actor(in_dim, act_dim, args.trunk_dim, args.actor_hidden_dim, args.actor_hidden_depth).to(device)
        self.critic = Critic(in_dim, act_dim, args.trunk_dim, args.critic_hidden_dim, args.critic_hidden_depth).to(device)
        self.critic_target = Critic(in_dim, act_dim, args.trunk_dim, args.critic_hidden_dim, args.critic_hidden_depth).to(device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        adam = dict(lr=args.learning_rate, eps=1e-8, fused=True)  # fused Adam: ~10% faster updates on CPU
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), **adam)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), **adam)
        self.alpha = args.init_temperature
        self.target_entropy = -float(act_dim)
        self.num_updates = 0
        self.autocast = dict(device_type=device.type, dtype=torch.bfloat16, enabled=args.bf16)

    @torch.no_grad()
    def act(self, x: np.ndarray, deterministic: bool) -> np.ndarray:
        with torch.autocast(**self.autocast):
            mu, log_std = self.actor(torch.as_tensor(x, dtype=torch.float32, device=self.device).unsqueeze(0))
        mu, log_std = mu.float(), log_std.float()
        a = torch.tanh(mu) if deterministic else Actor.squash(mu, log_std, torch.randn_like(mu))[0]
        a = a.clamp(-1.0, 1.0)[0].cpu().numpy()
        if not np.isfinite(a).all():
            raise Diverged("actor output")
        return a  # one scalar range, [-1, 1], for every action dim of every task

    def update(self, batch: dict, global_step: int) -> dict:
        args = self.args
        x, a, r, x_next = (torch.as_tensor(batch[k], dtype=torch.float32, device=self.device)
                           for k in ("x", "action", "reward", "x_next"))
        losses = {}
        # ---- critic: y = r + gamma * (min Q'(s', a') - alpha log pi(a'|s')) --------------------
        # No (1 - done) mask: in the reset-free stream an attempt that reaches its goal does not
        # end the MDP, so the target always bootstraps (as the released code does).
        with torch.no_grad(), torch.autocast(**self.autocast):
            a_next, logp_next = self.actor.sample(x_next)
            q_next = self.critic_target(x_next, a_next).float().min(dim=0).values
            y = r + args.gamma * (q_next - self.alpha * logp_next)
        with torch.autocast(**self.autocast):
            q = self.critic(x, a).float()
        qf_loss = F.mse_loss(q[0], y) + F.mse_loss(q[1], y)
        self.critic_optimizer.zero_grad(set_to_none=True)
        qf_loss.backward()
        self.critic_optimizer.step()
        losses.update(qf_loss=qf_loss.detach(), q_mean=q.detach().mean())

        # ---- actor and temperature, on the global step's parity (first call forced) ----------
        if global_step % args.actor_update_frequency == 0 or self.num_updates == 0:
            with torch.autocast(**self.autocast):
                a_pi, logp = self.actor.sample(x)
                q_pi = self.critic(x, a_pi).float().min(dim=0).values
            actor_loss = (self.alpha * logp - q_pi).mean()
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_optimizer.step()
            # Temperature rule of the released code: plain SGD on alpha itself,
            #   alpha <- clamp(alpha - lr * mean(-log pi - H_target), min, init),  H_target = -|A|.
            # Standard SAC instead runs Adam on log alpha with the loss -log alpha (log pi + H).
            # Starting at the upper clamp, alpha can only decrease (or stay).  Done outside
            # autograd, which also avoids the released code's ever-growing graph.
            g = (-logp.detach() - self.target_entropy).mean().item()
            self.alpha = float(np.clip(self.alpha - args.temperature_lr * g, args.min_temperature, args.init_temperature))
            losses.update(actor_loss=actor_loss.detach(), alpha=torch.tensor(self.alpha),
                          alpha_loss=torch.tensor(self.alpha * g), entropy=-logp.detach().mean())

        if global_step % args.critic_target_update_frequency == 0:
            with torch.no_grad():
                for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                    tp.lerp_(p, args.critic_target_tau)
        self.num_updates += 1
        return losses

    def state_dict(self):
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "critic_target": self.critic_target.state_dict(), "alpha": self.alpha}

    def checkpoint_state(self) -> dict:
        """Everything a resumed run needs: networks, optimizers, temperature, the update counter."""
        return self.state_dict() | {"actor_optimizer": self.actor_optimizer.state_dict(),
                                    "critic_optimizer": self.critic_optimizer.state_dict(), "num_updates": self.num_updates}

    def load_checkpoint_state(self, state: dict) -> None:
        for name in ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.alpha, self.num_updates = float(state["alpha"]), int(state["num_updates"])


# =============================================================================================
# Replay with hindsight relabelling (HER 'future', k = 4), one buffer per agent
# =============================================================================================
class HERReplayBuffer:
    """Transitions of finished attempts; goals relabelled at sample time.

    A transition at absolute index i belongs to an attempt whose last transition is
    ``attempt_end[i]``.  A relabelled goal is the achieved goal of s_{j+1} for j uniform in
    [i, attempt_end[i]], i.e. one of the *later* states s_{t+1} ... s_T of the same attempt (the
    HER 'future' strategy; the released code never picks s_{t+1} except for the last step).
    Rewards are recomputed with the env's batched compute_reward under this agent's goal map."""

    def __init__(self, capacity, obs_dim, goal_dim, act_dim, compute_reward, her_future_k, rng):
        self.capacity, self.rng, self.compute_reward = capacity, rng, compute_reward
        self.relabel_fraction = her_future_k / (her_future_k + 1.0)
        f = np.float32
        self.obs, self.next_obs = np.zeros((capacity, obs_dim), f), np.zeros((capacity, obs_dim), f)
        self.ag, self.next_ag = np.zeros((capacity, goal_dim), f), np.zeros((capacity, goal_dim), f)
        self.goal = np.zeros((capacity, goal_dim), f)
        self.action = np.zeros((capacity, act_dim), f)
        self.attempt_end = np.zeros(capacity, np.int64)  # absolute index of the attempt's last transition
        self.total = 0  # transitions ever written

    FIELDS = ("obs", "next_obs", "ag", "next_ag", "goal", "action", "attempt_end")

    def state(self) -> dict:
        """The filled part and the write position (for checkpoints)."""
        n = len(self)
        return {"total": self.total} | {k: getattr(self, k)[:n] for k in self.FIELDS}

    def load_state(self, state: dict) -> None:
        self.total = int(state["total"])
        for k in self.FIELDS:
            getattr(self, k)[: len(state[k])] = state[k]

    @staticmethod
    def bytes_per_transition(task) -> int:
        return 4 * (2 * task.observation_dim + 3 * task.goal_dim + task.action_dim) + 8

    def __len__(self):
        return min(self.total, self.capacity)

    def add_attempt(self, obs, ag, goal, action, next_obs, next_ag):
        n = len(action)
        idx = np.arange(self.total, self.total + n) % self.capacity
        for name, value in (("obs", obs), ("ag", ag), ("goal", goal), ("action", action),
                            ("next_obs", next_obs), ("next_ag", next_ag)):
            getattr(self, name)[idx] = value
        self.attempt_end[idx] = self.total + n - 1
        self.total += n

    def sample(self, batch_size):
        i_abs = self.rng.integers(self.total - len(self), self.total, size=batch_size)
        i = i_abs % self.capacity
        goal = self.goal[i].copy()
        n_relabel = int(round(batch_size * self.relabel_fraction))
        if n_relabel:
            ends = self.attempt_end[i[:n_relabel]]
            j_abs = i_abs[:n_relabel] + (self.rng.random(n_relabel) * (ends - i_abs[:n_relabel] + 1)).astype(np.int64)
            goal[:n_relabel] = self.next_ag[j_abs % self.capacity]
        reward = self.compute_reward(self.next_ag[i], goal).astype(np.float32)
        return {
            "x": np.concatenate([self.obs[i], self.ag[i], goal], axis=1),
            "action": self.action[i],
            "reward": reward,
            "x_next": np.concatenate([self.next_obs[i], self.next_ag[i], goal], axis=1),
            "goal": goal, "index": i,
        }


class Diverged(RuntimeError):
    """A loss or a network output became non-finite: the run stops rather than act on it."""


def check_finite(values: dict, what: str) -> None:
    bad = [k for k, v in values.items() if not torch.isfinite(torch.as_tensor(v)).all()]
    if bad:
        raise Diverged(f"{what} {', '.join(bad)}")


REPLAY_BUFFER = HERReplayBuffer


def agent_input(obs: dict) -> np.ndarray:
    """The agent sees observation (+) achieved goal (+) desired goal."""
    return np.concatenate([obs["observation"], obs["achieved_goal"], obs["desired_goal"]])


# =============================================================================================
# Bidirectional curriculum (Section 4.2): trajectory pool, Eq. (hgg_cost), Eq. (hgg)
# =============================================================================================
class TrajectoryPool:
    """FIFO pool of past forward attempts (states s_0 ... s_T).  Unlike the released code we keep
    the final state s_T: the paper's trajectories run to s_{t_final}."""

    def __init__(self, capacity, task):
        self.trajectories = collections.deque(maxlen=capacity)
        self.task = task

    def add(self, states: np.ndarray) -> bool:
        """Insert if the object (phi_f) or the agent (phi_a) moved during the attempt."""
        t = self.task
        moved = max(np.linalg.norm(t.phi_f_of(states[-1]) - t.phi_f_of(states[0])),
                    np.linalg.norm(t.phi_a_of(states[-1]) - t.phi_a_of(states[0])))
        if moved > t.pool_min_displacement:
            self.trajectories.append(np.asarray(states, dtype=np.float64))
            return True
        return False

    def __len__(self):
        return len(self.trajectories)


def goal_distances(task, states, target_goals):
    """The distance d(., .) of Eq. (lipschitz) on goals, Euclidean in the forward goal space:
    d(phi_f(s_t^i), g*_j) for every pool state and target, (N, T, K)."""
    return np.linalg.norm(task.phi_f_of(states)[:, :, None, :] - target_goals[None, None], axis=-1)


def pool_values(task, states, mask, value_fn, dist, value_scale, v_min):
    """V^{pi_f}(s_0^i, phi_f(s_t^i)) wherever it can change the matching of Eq. (hgg), and a
    value that keeps a state out of every argmin elsewhere.  Two exact reductions:

    * V depends on t only through phi_f(s_t) (through ``value_fn.goal_of(s_t)`` where a value
      function reads more of the state): a run of states with the same goal coordinates (a
      block or a door that did not move) is valued once.
    * The cost term of Eq. (hgg_cost), d_tj - value_scale * V_t, is never below d_tj.  The
      states closest to each target are valued first; their terms bound min_t from above, and a
      state whose distance to every target exceeds that bound can never be the argmin -- it
      gets ``v_min``, which keeps its term above the bound too.

    With a deterministic value function the chosen (trajectory, t*) pairs and the total cost
    equal those of the full pass.  With sampled actions the skipped states still never enter the
    matching, but a run of k equal goals now gets one estimate of V where the full pass drew k
    and kept the most optimistic: the estimate is unbiased instead of biased upwards, so costs
    are not identical in distribution to the full pass's.  Returns the values and the number of
    states valued."""
    n, t_max = mask.shape
    goals = getattr(value_fn, "goal_of", task.phi_f_of)(states)  # what V reads of s_t (phi_f, or all of it)
    new_goal = np.ones(mask.shape, dtype=bool)
    new_goal[:, 1:] = np.any(goals[:, 1:] != goals[:, :-1], axis=-1)
    new_goal &= mask
    group = np.cumsum(new_goal.ravel()).reshape(mask.shape) - 1  # run of equal goals -> one id
    group_value = np.zeros(int(new_goal.sum()))
    done = np.zeros(len(group_value), dtype=bool)
    heads = np.flatnonzero(new_goal.ravel())  # the first state of every run, row-major

    def value(selected):
        todo = np.unique(group[selected])
        todo = todo[~done[todo]]
        if len(todo):
            rep = np.zeros(n * t_max, dtype=bool)
            rep[heads[todo]] = True
            group_value[todo] = value_fn(states[:, 0], states, rep.reshape(mask.shape))  # one batched pass
            done[todo] = True
            check_finite({"values": group_value[todo]}, "curriculum")

    d = np.where(mask[:, :, None], dist, np.inf)
    closest = np.zeros(mask.shape, dtype=bool)
    closest[np.arange(n)[:, None], d.argmin(axis=1)] = True
    value(closest & mask)
    known = done[group] & mask
    term = np.where(known[:, :, None], d - value_scale * group_value[group][:, :, None], np.inf)
    bound = term.min(axis=1, keepdims=True)  # (N, 1, K): min_t of the cost term is at most this
    value(mask & ~known & (d <= bound).any(axis=2))  # the rest: d > bound, so never the argmin
    values = np.where(mask & done[group], group_value[group], v_min)
    return values, int(done.sum())


def value_bias_scale(value_scaling, gamma, lipschitz_l, max_goal_distance):
    """The factor in front of V in Eq. (hgg_cost), where the paper writes 1/L (L from Eq.
    (lipschitz), which turns Eq. (value_ftn) into the surrogate Eq. (surrogate)).

    'normalized' (default, as the released code): (1 - gamma) * max_goal_distance / L, i.e. the
    paper's V/L applied to the value normalised to [-1, 0] ((1 - gamma) V) and to distances
    normalised by the largest rho_0-to-target distance: the units in which L = 5 (Table 2) is
    meaningful.  'raw': 1/L literally, with V in [-1/(1-gamma), 0] -- with L = 5 the value term
    (up to 20) then swamps goal distances of ~0.3 m."""
    if value_scaling == "normalized":
        return (1.0 - gamma) * max_goal_distance / lipschitz_l
    return 1.0 / lipschitz_l


def curriculum_cost(task, states, mask, values, target_inits, target_goals, c, value_scale, dist=None):
    """The cost of Eq. (hgg_cost) for every (trajectory i, target j):

        w_ij = c * ||phi_a(s0*_j) - phi_a(s_0^i)|| + min_t ( d(phi_f(s_t^i), g*_j) - value_scale * V_it )

    with value_scale from ``value_bias_scale`` (the paper's 1/L) and V_it = V^{pi_f}(s_0^i,
    phi_f(s_t^i)) of Eq. (value_ftn).  states (N, T, obs_dim) are padded trajectories with a
    validity mask (N, T); values (N, T).  Returns the cost (N, K) and the minimising t* (N, K)."""
    if dist is None:
        dist = goal_distances(task, states, target_goals)  # (N, T, K)
    term = dist - value_scale * values[:, :, None]
    term[~mask] = np.inf
    t_star = term.argmin(axis=1)  # (N, K)
    forward_term = np.take_along_axis(term, t_star[:, None, :], axis=1)[:, 0, :]
    init_term = np.linalg.norm(task.phi_a_of(states[:, 0])[:, None, :] - task.phi_a_of(target_inits)[None], axis=-1)
    return c * init_term + forward_term, t_star


class BidirectionalCurriculum:
    """K forward goals and K auxiliary goals, re-chosen by the matching of Eq. (hgg)."""

    def __init__(self, task, args: Args, initial_observations, target_goals, max_goal_distance, rng):
        self.task, self.args, self.rng = task, args, rng
        # T*: rho_0,tar = rho_0 observations + noise (redrawn per update for the EARL tasks), rho_tar
        self.initial_observations = initial_observations
        self.target_inits = task.noisy_initial_states(initial_observations, rng)
        self.target_goals = target_goals
        self.max_goal_distance = max_goal_distance
        # Before the first update the goals sit near rho_0 (easy goals, as the released code):
        # phi(s0) + N(0, delta^2) on the used goal dims.
        self.forward_goals = self._jitter(task.phi_f_of(self.target_inits), "forward")
        self.auxiliary_goals = self._jitter(task.phi_a_of(self.target_inits), "auxiliary")
        self.value_scale = value_bias_scale(args.value_scaling, args.gamma, args.lipschitz_l, max_goal_distance)
        self.last_choice = None  # (trajectory index, t*) per target, for inspection and tests

    def _jitter(self, goals, mode):
        t = self.task
        n = len(t.phi_f if mode == "forward" else t.phi_a)
        std = np.zeros(t.goal_dim)
        std[:n] = t.threshold(mode)
        return t.clip_goal(goals + self.rng.normal(size=goals.shape) * std, mode)

    def update(self, pool: TrajectoryPool, value_fn) -> dict:
        """Re-choose the K forward and K auxiliary goals.  Returns what the scripts log:
        the matching's total cost, ``forward_distance`` = mean_j ||g_f,j - g*_j|| / max_goal_distance and
        ``auxiliary_distance`` = mean_j ||g_a,j - phi_a(s0*_j)|| / max_goal_distance (the average normalised
        distance of the curriculum goals to their assigned targets, Fig. curriculum-visualize),
        and the update's wall time."""
        t0 = time.perf_counter()
        task = self.task
        if task.redraw_targets_each_update:  # EARL envs: rho_0,tar redrawn at every update
            self.target_inits = task.noisy_initial_states(self.initial_observations, self.rng)
        trajs = list(pool.trajectories)
        if not trajs:  # nothing to match yet: use T* itself
            self.forward_goals = self.target_goals.copy()
            self.auxiliary_goals = task.phi_a_of(self.target_inits)
            return {"update_seconds": time.perf_counter() - t0}
        n, t_max = len(trajs), max(len(s) for s in trajs)
        states = np.zeros((n, t_max, trajs[0].shape[1]))
        mask = np.zeros((n, t_max), dtype=bool)
        for i, s in enumerate(trajs):
            states[i, : len(s)], mask[i, : len(s)] = s, True
        states[~mask] = states[:, :1].repeat(t_max, axis=1)[~mask]  # pad with s_0: finite, masked out
        # the value pass runs only where it can change the matching, once per run of equal goals
        dist = goal_distances(task, states, self.target_goals)
        values, n_valued = pool_values(task, states, mask, value_fn, dist, self.value_scale, -1.0 / (1.0 - self.args.gamma))
        check_finite({"values": values}, "curriculum")
        cost, t_star = curriculum_cost(task, states, mask, values, self.target_inits, self.target_goals,
                                       self.args.curriculum_c, self.value_scale, dist)
        # Eq. (with_constraint): each trajectory supplies at most one state.  With fewer distinct
        # trajectories than targets the matching is infeasible; like the released code we then
        # repeat the pool (here only as often as needed: ceil(K / N) copies).
        k = len(self.target_goals)
        copies = max(1, math.ceil(k / n))
        row_traj = np.tile(np.arange(n), copies)
        rows = min_cost_matching(cost[row_traj], method=self.args.matching_method)  # Eq. (hgg)
        chosen = row_traj[rows]
        t_chosen = t_star[chosen, np.arange(k)]
        self.forward_goals = task.phi_f_of(states[chosen, t_chosen])  # phi_f(s_t*) of the matched trajectory
        self.auxiliary_goals = task.phi_a_of(states[chosen, 0])  # phi_a(s_0): where that attempt started
        self.last_choice = (chosen, t_chosen)
        return {
            "cost": matching_cost(cost[row_traj], rows),
            "forward_distance": float(np.mean(task.goal_distance(self.forward_goals, self.target_goals)) / self.max_goal_distance),
            "auxiliary_distance": float(np.mean(task.goal_distance(
                self.auxiliary_goals, task.phi_a_of(self.target_inits))) / self.max_goal_distance),
            "update_seconds": time.perf_counter() - t0,
            "valued_fraction": n_valued / float(mask.sum()),  # of the pool states, those the value pass ran on
        }

    def sample(self, mode):
        goals = self.forward_goals if mode == "forward" else self.auxiliary_goals
        return self.task.noisy_goal(goals[self.rng.integers(len(goals))], mode, self.rng)


def make_value_fn(agent: SACAgent, task, num_samples, gamma, chunk=512):
    """V^{pi_f}(s_0, g) of Eq. (value_ftn) at g = phi_f(s_t): the mean over sampled a ~ pi_f of
    min(Q1, Q2), clipped to [-1/(1-gamma), 0] -- for all selected (i, t) at once, in large chunks."""

    @torch.no_grad()
    def value_fn(s0, states, mask):
        idx_i, _ = np.nonzero(mask)
        goals = task.phi_f_of(states[mask])
        x = np.concatenate([s0[idx_i], task.phi_f_of(s0)[idx_i], goals], axis=1)
        out = np.empty(len(x))
        for a in range(0, len(x), chunk):
            xb = torch.as_tensor(x[a:a + chunk], dtype=torch.float32, device=agent.device)
            with torch.autocast(**agent.autocast):
                mu, log_std = agent.actor(xb)
            mu, log_std = mu.float(), log_std.float()
            eps = torch.randn((num_samples,) + mu.shape, device=agent.device)
            act, _ = Actor.squash(mu, log_std, eps)  # (M, B, A): the actor runs once per state
            with torch.autocast(**agent.autocast):
                q = agent.critic.forward_many_actions(xb, act).float().min(dim=0).values  # (M, B)
            out[a:a + chunk] = q.mean(0).clamp(-1.0 / (1.0 - gamma), 0.0).cpu().numpy()
        return out

    value_fn.goal_of = task.phi_f_of  # what the value reads of s_t: pool_values groups states on it
    return value_fn


def goals_image(task, curriculum, size=256):
    """Curriculum figure without matplotlib: forward goals red, auxiliary goals blue, T* goals
    green and rho_0,tar black, in the task's 2-D projections.  HWC uint8."""
    fd, ad = list(task.plot_dims_f), list(task.plot_dims_a)
    groups = [(curriculum.target_goals[:, fd], (0, 160, 0)), (task.phi_a_of(curriculum.target_inits)[:, ad], (0, 0, 0)),
              (curriculum.forward_goals[:, fd], (220, 0, 0)), (curriculum.auxiliary_goals[:, ad], (0, 0, 220))]
    pts = np.concatenate([g for g, _ in groups])
    lo, hi = pts.min(0), pts.max(0)
    span = np.maximum(hi - lo, 1e-6).max() * 1.1
    centre = (lo + hi) / 2
    img = np.full((size, size, 3), 255, np.uint8)
    for p, colour in groups:
        uv = ((p - centre) / span + 0.5) * (size - 1)
        for u, v in uv.astype(int):
            img[max(0, size - 1 - v - 2): size - v + 1, max(0, u - 2): u + 3] = colour
    return img


def next_mode(mode: str, succeeded: bool, use_auxiliary: bool, always_auxiliary: bool) -> str:
    """The switching rule of Algorithm 1 (conditional activation, Section 4.1):
    after the auxiliary agent, always the forward agent; after a successful forward attempt, the
    forward agent again; after a failed one, the auxiliary agent (FBRL: after every one)."""
    if mode == "auxiliary" or not use_auxiliary:
        return "forward"
    if always_auxiliary:
        return "auxiliary"
    return "forward" if succeeded else "auxiliary"


# =============================================================================================
# Evaluation: deterministic forward policy on the episodic eval env
# =============================================================================================
def evaluate(agent: SACAgent, eval_env, num_episodes, record=False):
    successes, returns, frames = [], [], []
    for ep in range(num_episodes):
        env, video = eval_env, record and ep == 0  # frames of the first counted episode
        obs, _ = env.reset()
        ret, success = 0.0, False
        if video:
            frames.append(env.render())
        while True:
            obs, r, terminated, truncated, info = env.step(agent.act(agent_input(obs), deterministic=True))
            ret += r
            if video:
                frames.append(env.render())
            if terminated or truncated:
                success = bool(info["is_success"])
                break
        successes.append(success)
        returns.append(ret)
    return float(np.mean(successes)), float(np.mean(returns)), frames


# =============================================================================================
# Algorithm 1: the non-episodic loop
# =============================================================================================
def train(args: Args, env=None, eval_env=None):
    task = envs_reset_free.get_task(args.env_id)
    total_timesteps = args.total_timesteps or task.total_timesteps
    run_name = args.run_name or default_run_name(args)
    run_dir = os.path.join("runs", run_name)
    resume_path = latest_checkpoint(run_dir)
    resume_step = checkpoint_step(resume_path) if resume_path else 0
    from torch.utils.tensorboard import SummaryWriter

    if args.track:
        import wandb

        wandb.init(project=args.wandb_project_name, entity=args.wandb_entity, sync_tensorboard=True,
                   config=vars(args), name=run_name, save_code=True)
    # a resumed run drops whatever the killed one logged after its checkpoint (no duplicate points)
    writer = SummaryWriter(run_dir, purge_step=resume_step if resume_path else None)
    if not resume_path:
        writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items()))
        with open(os.path.join(run_dir, "run_config.json"), "w") as f:  # what a resume is checked against
            json.dump(asdict(args), f, indent=1)

    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    rng = np.random.default_rng(args.seed)

    # ---- envs: the oracle trains episodically on the evaluation task ---------------------------
    if env is None:
        env = (envs_reset_free.make_eval_env if args.oracle else envs_reset_free.make_env)(args.env_id, seed=args.seed)
    if args.capture_video:
        os.environ.setdefault("MUJOCO_GL", "egl")
        os.makedirs(f"videos/{run_name}", exist_ok=True)
    if eval_env is None:  # rendering never changes the simulation, so a video changes no logged number
        eval_env = envs_reset_free.make_eval_env(args.env_id, seed=args.seed + 10_000,
                                                 render_mode="rgb_array" if args.capture_video else None)
    in_dim = task.observation_dim + 2 * task.goal_dim
    act_dim = task.action_dim

    # ---- Algorithm 1, line 1 (input): the two agents, each with its own HER buffer -------------------------------------------
    modes = ("forward", "auxiliary") if (args.auxiliary and not args.oracle) else ("forward",)
    agents = {m: SACAgent(in_dim, act_dim, args, device) for m in modes}
    buffers = {m: HERReplayBuffer(args.buffer_size, task.observation_dim, task.goal_dim, act_dim,
                                  lambda ag, g, m=m: env.compute_reward(ag, g, {"mode": m}), args.her_future_k, rng)
               for m in modes}

    # ---- T* = (rho_0,tar, rho_tar): K target pairs ------------------------------------------------
    k = args.num_curriculum_goals
    init_obs, eval_goals = envs_reset_free.sample_initial_observations(args.env_id, k, seed=args.seed + 30_000)
    if task.target_goals is None:
        target_goals = eval_goals  # K samples of the evaluation goal distribution, fixed for the run
    else:
        target_goals = task.target_goal_set(args.seed)
        target_goals = target_goals[np.arange(k) % len(target_goals)]
    max_goal_distance = float(task.goal_distance(task.phi_f_of(init_obs)[:, None], target_goals[None]).max())
    curriculum = BidirectionalCurriculum(task, args, init_obs, target_goals, max_goal_distance, rng)
    pool = TrajectoryPool(args.curriculum_pool_size, task)
    value_fn = make_value_fn(agents["forward"], task, args.curriculum_value_samples, args.gamma)

    def draw_goal(mode, obs):
        """A goal for the next attempt, redrawn while it is already satisfied at the current state
        (a goal reached before the attempt starts teaches nothing): forward goals fall back to the task's own goal after
        ``goal_draws`` satisfied draws, auxiliary goals keep the last draw."""
        achieved = task.phi(obs["observation"], mode)
        for _ in range(max(1, args.goal_draws)):
            if mode == "forward":
                goal = curriculum.sample(mode) if args.curriculum else env.sample_task_goal()
            else:
                goal = curriculum.sample(mode) if args.curriculum else \
                    task.phi_a_of(curriculum.target_inits[rng.integers(len(curriculum.target_inits))])
            if not task.is_success(achieved, goal, mode):
                return goal
        return env.sample_task_goal() if mode == "forward" else goal

    # The oracle trains episodically on the evaluation task itself, so its attempts are the
    # evaluation episodes (eval horizon); reset-free attempts last the task's attempt length.
    attempt_length = task.eval_horizon if args.oracle else task.attempt_length

    # ---- state of the loop ------------------------------------------------------------------
    stats = {"evaluations": [], "curriculum_updates": 0, "attempts": []}
    recent_modes = collections.deque(maxlen=1000)  # 1 = auxiliary attempt (Fig. fb-ratio)
    recent_forward_success = collections.deque(maxlen=100)
    deployed_policy_metric = 0.0  # Eq. (arl) with J = success rate, J(pi*) = 1
    last_eval_step, eval_success = 0, float("nan")
    n_forward = 0  # finished forward attempts
    update_phase_start = None
    losses = {}
    start_time = time.time()
    eval_csv = open_eval_csv(os.path.join(run_dir, "eval.csv"), "step,wall_seconds,success_rate,return,deployed_policy_metric,auxiliary_ratio",
                             resume_step)  # one row per evaluation
    last_log = (0, start_time)  # (step, time) of the last progress line, for the recent SPS and ETA

    # Algorithm 1, line 2: s ~ rho_0 by env.reset(), once; O = {f}.  Line 4 for the first attempt:
    # its curriculum goal.
    obs, _ = env.reset(seed=args.seed)
    mode = "forward"
    if not args.oracle:
        obs = env.set_goal(draw_goal(mode, obs), mode)
    attempt = collections.defaultdict(list)
    attempt["states"].append(obs["observation"])

    if resume_path:  # continue exactly where the checkpoint left off
        ckpt = load_checkpoint(resume_path)  # (check_resume has already read it)
        for m, state in ckpt["torch"]["agents"].items():
            agents[m].load_checkpoint_state(state)
        losses = ckpt["torch"]["losses"]
        torch.set_rng_state(ckpt["torch"]["torch_rng"])
        if device.type == "cuda" and ckpt["torch"]["cuda_rng"]:
            torch.cuda.set_rng_state_all(ckpt["torch"]["cuda_rng"])
        plain = ckpt["plain"]
        for m, state in plain["buffers"].items():
            buffers[m].load_state(state)
        pool.trajectories.extend(plain["pool"])
        for key, value in plain["curriculum"].items():
            setattr(curriculum, key, value)
        env.set_state(plain["env"])
        eval_env.set_state(plain["eval_env"])
        rng.bit_generator.state = plain["rng"]
        random.setstate(plain["python_random"])
        np.random.set_state(plain["numpy_random"])
        loop = plain["loop"]
        mode, obs, n_forward = loop["mode"], loop["obs"], loop["n_forward"]
        attempt = collections.defaultdict(list, {k: list(v) for k, v in loop["attempt"].items()})
        recent_modes.extend(loop["recent_modes"])
        recent_forward_success.extend(loop["recent_forward_success"])
        deployed_policy_metric, last_eval_step, eval_success = (loop["deployed_policy_metric"], loop["last_eval_step"],
                                                                loop["eval_success"])
        stats = loop["stats"]
        start_time = time.time() - loop["elapsed"]
        last_log = (resume_step, time.time())
        print(f"resuming {run_dir} from step {resume_step} ({os.path.basename(resume_path)})", flush=True)

    def save_checkpoint(next_step):
        """Everything the loop needs to continue at ``next_step`` as if nothing happened."""
        for m, a in agents.items():  # a checkpoint is always a good one to go back to
            check_finite({"actor": torch.cat([p.detach().flatten() for p in a.actor.parameters()]),
                          "critic": torch.cat([p.detach().flatten() for p in a.critic.parameters()])},
                         f"{m} agent's weights")
        ckpt = {"step": next_step, "args": asdict(args), "torch": {
            "agents": {m: a.checkpoint_state() for m, a in agents.items()}, "losses": losses,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state_all() if device.type == "cuda" else []}}
        ckpt["plain"] = to_plain({
            "buffers": {m: b.state() for m, b in buffers.items()}, "pool": list(pool.trajectories),
            "curriculum": {k: getattr(curriculum, k) for k in ("target_inits", "forward_goals", "auxiliary_goals")},
            "env": env.get_state(), "eval_env": eval_env.get_state(), "rng": rng.bit_generator.state,
            "python_random": random.getstate(), "numpy_random": np.random.get_state(),
            "loop": {"mode": mode, "obs": obs, "n_forward": n_forward, "attempt": {k: np.asarray(v) for k, v in attempt.items()},
                     "recent_modes": list(recent_modes), "recent_forward_success": list(recent_forward_success),
                     "deployed_policy_metric": deployed_policy_metric, "last_eval_step": last_eval_step,
                     "eval_success": eval_success, "stats": stats, "elapsed": time.time() - start_time}})
        return write_checkpoint(run_dir, next_step, ckpt)

    def log_eval(step):
        nonlocal deployed_policy_metric, last_eval_step, eval_success
        success, ret, frames = evaluate(agents["forward"], eval_env, args.num_eval_episodes, args.capture_video)
        # Eq. (arl): the policy deployed during (last_eval_step, step] is the one evaluated at
        # last_eval_step, so that interval is charged 1 - (the previous evaluation's success).
        if step > last_eval_step:
            deployed_policy_metric += (1.0 - eval_success) * (step - last_eval_step)
        last_eval_step, eval_success = step, success
        aux_ratio = float(np.mean(recent_modes)) if recent_modes else 0.0  # over the last 1000 attempts
        eval_csv.write(f"{step},{time.time() - start_time:.1f},{success:.6g},{ret:.6g},{deployed_policy_metric:.6g},"
                       f"{aux_ratio:.6g}\n")
        eval_csv.flush()
        writer.add_scalar("eval/success_rate", success, step)
        writer.add_scalar("eval/return", ret, step)
        writer.add_scalar("eval/deployed_policy_metric", deployed_policy_metric, step)
        stats["evaluations"].append((step, success, ret))
        if frames:
            import imageio

            imageio.mimsave(f"videos/{run_name}/eval_step{step}.mp4", frames, fps=25)
        print(f"[eval] step {step:>9d} | success {success:.2f} | return {ret:7.2f} | D(A) {deployed_policy_metric:.0f}",
              flush=True)

    # SIGINT, SIGTERM (timeout, docker stop, schedulers) and SIGUSR1/SIGUSR2 (schedulers' warnings) end
    # the run after the current step: the model is saved and the logs are closed, then main exits
    # with 128 + the signal number.  A second SIGINT stops at once.
    stop = {"signal": None}

    def request_stop(signum, frame):
        if stop["signal"] == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt
        stop["signal"] = signum

    handled = [signal.SIGINT, signal.SIGTERM] + [getattr(signal, n) for n in ("SIGUSR1", "SIGUSR2") if hasattr(signal, n)]
    previous_handlers = {}
    if threading.current_thread() is threading.main_thread():
        previous_handlers = {sig: signal.signal(sig, request_stop) for sig in handled}
    global_step, next_step, last_checkpoint, diverged = resume_step, resume_step, None, None
    try:
        # Algorithm 1, lines 3 and 5 in one loop over env steps: an attempt (line 5's inner loop)
        # ends at its goal or its length, then lines 12-17 run and the next attempt starts.  Two
        # departures from the paper's order: the update (line 9) runs before env.step, on the
        # transitions stored so far, and transitions enter the buffer (line 8) when their attempt
        # ends, so that HER can relabel them with the attempt's later states.
        for global_step in range(resume_step, total_timesteps):
            if stop["signal"] is not None:
                break
            if global_step % args.eval_frequency == 0:
                log_eval(global_step)
            if global_step == args.learning_starts:
                update_phase_start = (global_step, time.time())
            agent, buffer = agents[mode], buffers[mode]

            # ---- line 6: act; line 9: update only the acting agent (one gradient step per env step)
            x = agent_input(obs)
            if global_step < args.random_steps:
                action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            else:
                action = agent.act(x, deterministic=False)
            if global_step >= args.learning_starts and len(buffer) > 0:
                new_losses = agent.update(buffer.sample(args.batch_size), global_step)
                check_finite(new_losses, f"{mode} agent's")
                losses.setdefault(mode, {}).update(new_losses)

            next_obs, reward, terminated, truncated, info = env.step(action)  # line 7: s', r
            for key, value in (("obs", obs["observation"]), ("ag", obs["achieved_goal"]), ("goal", obs["desired_goal"]),
                               ("action", action), ("next_obs", next_obs["observation"]),
                               ("next_ag", next_obs["achieved_goal"])):
                attempt[key].append(value)
            attempt["states"].append(next_obs["observation"])
            obs = next_obs  # line 10: s <- s'

            # ---- attempt boundary: success or attempt length (the env never ends one itself) ---
            succeeded = bool(info["is_success"])
            hard_reset = truncated and not args.oracle
            if succeeded or len(attempt["action"]) >= attempt_length or truncated or terminated:
                buffer.add_attempt(  # line 8, for the whole attempt
                    *(np.asarray(attempt[k]) for k in ("obs", "ag", "goal", "action", "next_obs", "next_ag")))
                recent_modes.append(mode == "auxiliary")
                stats["attempts"].append((mode, succeeded, len(attempt["action"])))
                if mode == "forward":
                    n_forward += 1
                    recent_forward_success.append(succeeded)
                    if args.curriculum and not args.oracle:  # the pool is read only by curriculum updates
                        pool.add(np.asarray(attempt["states"]))

                if args.oracle or hard_reset:
                    # a true reset: the oracle before every attempt; reset-free runs only at the
                    # env's hard-reset horizon (EARL's occasional resets), which skips the switch
                    obs, _ = env.reset()
                    mode = "forward"
                else:
                    # Algorithm 1, lines 12-14: update T-hat by solving Eq. (hgg) once every N forward attempts
                    if args.curriculum and mode == "forward" and n_forward % args.curriculum_update_frequency == 0:
                        curriculum_stats = curriculum.update(pool, value_fn)
                        stats["curriculum_updates"] += 1
                        for key, value in curriculum_stats.items():
                            writer.add_scalar(f"curriculum/{key}", value, global_step)
                        writer.add_image("curriculum/goals", goals_image(task, curriculum), global_step, dataformats="HWC")
                    # Algorithm 1, lines 15-17: the switching rule; then line 4: the next curriculum goal
                    mode = next_mode(mode, succeeded, "auxiliary" in agents, args.always_auxiliary)
                    obs = env.set_goal(draw_goal(mode, obs), mode)
                attempt = collections.defaultdict(list)
                attempt["states"].append(obs["observation"])

            # ---- logging and checkpoints ------------------------------------------------------
            step = next_step = global_step + 1
            if args.checkpoint_frequency and step % args.checkpoint_frequency == 0:
                last_checkpoint = save_checkpoint(step)
            if step % args.log_frequency == 0:
                sps = int(step / (time.time() - start_time))
                writer.add_scalar("charts/SPS", sps, step)
                aux_ratio = float(np.mean(recent_modes)) if recent_modes else 0.0
                fwd_success = float(np.mean(recent_forward_success)) if recent_forward_success else 0.0
                writer.add_scalar("charts/auxiliary_episode_ratio", aux_ratio, step)
                writer.add_scalar("charts/forward_attempt_success", fwd_success, step)
                for m, ls in losses.items():
                    for key, value in ls.items():
                        writer.add_scalar(f"losses/{m}_{key}", float(value), step)
                now = time.time()
                recent_sps = (step - last_log[0]) / max(now - last_log[1], 1e-9)
                last_log = (step, now)
                eta = format_duration((total_timesteps - step) / max(recent_sps, 1e-9))
                print(f"step {step:>9d}/{total_timesteps} | SPS {sps:5d} | ETA {eta} | eval success {eval_success:.2f} | "
                      f"forward attempt success {fwd_success:.2f} | auxiliary ratio {aux_ratio:.2f}", flush=True)
        if args.checkpoint_frequency and (last_checkpoint is None or checkpoint_step(last_checkpoint) != next_step):
            last_checkpoint = save_checkpoint(next_step)  # before the final evaluation: a longer run resumes here
        if stop["signal"] is None:
            global_step = total_timesteps
            log_eval(total_timesteps)
    except Diverged as err:
        # no evaluation is ever recorded from a non-finite policy, and no NaN model is saved
        diverged = f"diverged at step {global_step} ({err} not finite)"
    finally:
        if args.save_model and diverged is None:
            path = os.path.join(run_dir, f"{args.exp_name}.cleanrl_model")
            torch.save({m: a.state_dict() for m, a in agents.items()} | {"args": asdict(args)}, path + ".tmp")
            os.replace(path + ".tmp", path)  # a second signal during the save never tears the model
            print(f"model saved to {path}", flush=True)
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
        writer.close()
        eval_csv.close()
        env.close()
        eval_env.close()
    stats["run_name"] = run_name
    if diverged is not None:
        good = latest_checkpoint(run_dir)
        raise Diverged(f"{diverged}; " + (f"last good checkpoint: {good}" if good else f"no checkpoint to go back to in {run_dir}"))
    if stop["signal"] is not None:
        stats["stopped_by"] = int(stop["signal"])
        print(f"stopped by {signal.Signals(stop['signal']).name} at step {next_step}: logs closed"
              + (", model saved" if args.save_model else "")
              + (f", checkpoint {last_checkpoint} (" + ("run the same command to resume)" if args.run_name else
                                                           f"resume with --run-name {run_name})") if last_checkpoint else ""),
              flush=True)
    if update_phase_start is not None:  # env steps per second once every step also updates
        stats["update_phase_sps"] = (total_timesteps - update_phase_start[0]) / (time.time() - update_phase_start[1])
    stats["losses"] = {m: {key: float(v) for key, v in ls.items()} for m, ls in losses.items()}
    stats["deployed_policy_metric"] = deployed_policy_metric
    return stats


# =============================================================================================
# Checkpoints (bookkeeping: skip on a first read)
# =============================================================================================
# Flags that may differ when a run is resumed: they change where and what is logged, not what is
# learned.  --total-timesteps may grow (the run is extended).
RESUMABLE_CHANGES = {"total_timesteps", "run_name", "track", "wandb_project_name", "wandb_entity", "capture_video",
                     "save_model", "checkpoint_frequency", "log_frequency"}


def checkpoint_step(path: str) -> int:
    return int(os.path.basename(path)[len("checkpoint_"):-len(".pt")])


def list_checkpoints(run_dir: str) -> list:
    """The run's checkpoints, oldest first."""
    return sorted(glob.glob(os.path.join(run_dir, "checkpoint_*.pt")), key=checkpoint_step)


def latest_checkpoint(run_dir: str) -> Optional[str]:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def write_checkpoint(run_dir: str, step: int, ckpt: dict, keep: int = 2) -> str:
    """Atomic: written under a temporary name, then renamed, so a kill during the write leaves
    the previous checkpoint usable.  Keeps the last ``keep``."""
    path = os.path.join(run_dir, f"checkpoint_{step:012d}.pt")
    with open(path + ".tmp", "wb") as f:
        torch.save(ckpt, f)
        f.flush()
        os.fsync(f.fileno())  # on disk before the rename, so a crash cannot leave a torn latest file
    os.replace(path + ".tmp", path)
    for stale in glob.glob(os.path.join(run_dir, "checkpoint_*.pt.tmp")):
        os.remove(stale)
    for old in list_checkpoints(run_dir)[:-keep]:
        os.remove(old)
    return path


def load_checkpoint(path: str) -> dict:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain python only
    ckpt["plain"] = from_plain(ckpt["plain"])
    return ckpt


def to_plain(x):
    """numpy -> torch tensors and python scalars, so that a checkpoint loads with weights_only=True."""
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x.astype(np.int64) if x.dtype == np.uint32 else x))
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, collections.deque)):
        return [to_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(to_plain(v) for v in x)
    return x


def from_plain(x):
    if isinstance(x, torch.Tensor):
        return x.numpy()
    if isinstance(x, dict):
        return {k: from_plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [from_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(from_plain(v) for v in x)
    return x


def open_eval_csv(path: str, header: str, resume_step: int):
    """The run's eval.csv, for appending.  A resumed run keeps the rows before its checkpoint and
    drops those the killed run wrote after it, so no row is duplicated or missing."""
    rows = []
    if resume_step and os.path.exists(path):
        with open(path) as f:
            rows = [line for line in f.read().splitlines()[1:] if line and int(line.split(",")[0]) < resume_step]
    with open(path + ".tmp", "w") as f:  # a kill while rewriting never loses the rows
        f.write("\n".join([header] + rows) + "\n")
    os.replace(path + ".tmp", path)
    return open(path, "a")


def check_resume(args: Args) -> list:
    """An existing run directory is resumed only from its own checkpoint and with the same flags."""
    run_dir = os.path.join("runs", args.run_name)
    latest = latest_checkpoint(run_dir)
    config = os.path.join(run_dir, "run_config.json")
    if latest is None or not os.path.exists(config):
        return [f"runs/{args.run_name} already exists and holds no checkpoint: choose another --run-name "
                "(a finished or foreign run is never mixed into)"]
    with open(config) as f:
        saved = json.load(f)
    new = json.loads(json.dumps(asdict(args)))
    errors = [f"--{k.replace('_', '-')} {new.get(k)} contradicts {saved.get(k)} of the checkpointed run runs/{args.run_name}: "
              "resume with the same flags, or choose another --run-name"
              for k in sorted(set(saved) | set(new)) if k not in RESUMABLE_CHANGES and saved.get(k) != new.get(k)]
    total = args.total_timesteps or envs_reset_free.get_task(args.env_id).total_timesteps
    if total < checkpoint_step(latest):
        errors.append(f"--total-timesteps {total} is below the checkpoint's step {checkpoint_step(latest)}: a run is never shortened")
    return errors


def variant_name(args: Args) -> str:
    """A short name for the variant a run trains (part of the default run name)."""
    if args.oracle:
        return "oracle"
    if not args.auxiliary:
        return "naive" if not args.curriculum else "ibc-no-auxiliary"
    if args.always_auxiliary:
        return "fbrl" if not args.curriculum else "ibc-always-auxiliary"
    return "ibc" if args.curriculum else "ibc-no-bidirectional"


def default_run_name(args: Args) -> str:
    """env id, experiment, variant, seed, start time and process id: unique even for two
    starts in the same second."""
    name = f"{args.env_id}__{args.exp_name}__{variant_name(args)}__{args.seed}__{int(time.time())}_{os.getpid()}"
    suffix = 1
    while os.path.exists(os.path.join("runs", name + (f"_{suffix}" if suffix > 1 else ""))):
        suffix += 1  # a second run of this process within the same second
    return name + (f"_{suffix}" if suffix > 1 else "")


def format_duration(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


# =============================================================================================
# Flag checks (bookkeeping: skip on a first read)
# =============================================================================================
CURRICULUM_FLAGS = ("curriculum_pool_size", "num_curriculum_goals", "curriculum_update_frequency", "curriculum_c",
                    "lipschitz_l", "curriculum_value_samples", "value_scaling", "matching_method", "goal_draws")


def available_memory_bytes() -> int:
    """MemAvailable (free memory plus reclaimable cache) where the system reports it."""
    try:
        with open("/proc/meminfo") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 2**62


def check_memory(args: Args) -> list:
    """Refuse sizes whose buffers would not fit in memory (they are filled lazily, so numpy would
    only fail hours in) or whose curriculum cost tensor (pool x attempt length x K) would not."""
    task = envs_reset_free.get_task(args.env_id)
    agents = 1 if (args.oracle or not args.auxiliary) else 2
    buffers = agents * args.buffer_size * REPLAY_BUFFER.bytes_per_transition(task)
    curriculum = 0 if not args.curriculum else 4 * 8 * args.curriculum_pool_size * (task.attempt_length + 1) * (
        args.num_curriculum_goals + task.observation_dim)
    available = available_memory_bytes()
    errors = []
    if buffers > available:
        errors.append(f"--buffer-size {args.buffer_size} needs {buffers / 2**30:.1f} GiB for {agents} replay buffer(s), "
                      f"more than the {available / 2**30:.1f} GiB available")
    if curriculum > available:
        errors.append(f"--curriculum-pool-size {args.curriculum_pool_size} with --num-curriculum-goals "
                      f"{args.num_curriculum_goals} needs {curriculum / 2**30:.1f} GiB per curriculum update, "
                      f"more than the {available / 2**30:.1f} GiB available")
    return errors


def parse_step_counts(argv: list) -> list:
    """Accept integer-valued scientific notation for integer flags: --total-timesteps 2e6."""
    int_flags = {f"--{f.name.replace('_', '-')}" for f in fields(Args) if f.type in (int, Optional[int], "int")}
    out, expect = [], False
    for token in argv:
        name, eq, value = token.partition("=")
        if expect or (eq and name in int_flags):
            text = token if expect else value
            try:
                number = float(text)
                if "e" in text.lower() and number.is_integer():
                    text = str(int(number))
            except ValueError:
                pass
            token = text if expect else f"{name}={text}"
        expect = (not eq) and token in int_flags
        out.append(token)
    return out


def check_args(args: Args) -> list:
    """Every invalid flag value or contradictory variant, as one message each."""
    errors = []
    for f in fields(args):
        value = getattr(args, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            errors.append(f"--{f.name.replace('_', '-')} must be finite, got {value}")
    if not 0 <= args.seed < 2**32:
        errors.append(f"--seed must be in [0, 2**32 - 1] (numpy's seed range), got {args.seed}")
    for flag, name in (("--exp-name", args.exp_name), ("--run-name", args.run_name)):
        if name is not None and (not name or "/" in name or os.sep in name or ".." in name):
            errors.append(f"{flag} {name!r} must be a plain name: no path separators and no '..'")
    if args.run_name and os.path.exists(os.path.join("runs", args.run_name)):
        errors += check_resume(args)
    positive = ["eval_frequency", "num_eval_episodes", "log_frequency", "critic_hidden_dim", "critic_hidden_depth",
                "critic_target_update_frequency", "actor_hidden_dim", "actor_hidden_depth", "actor_update_frequency",
                "trunk_dim", "batch_size", "buffer_size", "curriculum_pool_size", "num_curriculum_goals",
                "curriculum_update_frequency", "curriculum_value_samples"]
    if args.checkpoint_frequency < 0:
        errors.append(f"--checkpoint-frequency must be >= 0, got {args.checkpoint_frequency}")
    for name in positive:
        if getattr(args, name) <= 0:
            errors.append(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    for name in ["random_steps", "learning_starts", "her_future_k", "goal_draws"]:
        if getattr(args, name) < 0:
            errors.append(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if args.total_timesteps is not None and args.total_timesteps <= 0:
        errors.append(f"--total-timesteps must be positive, got {args.total_timesteps}")
    total = args.total_timesteps or envs_reset_free.get_task(args.env_id).total_timesteps
    if total <= args.learning_starts:
        errors.append(f"--total-timesteps {total} is not above --learning-starts {args.learning_starts}: "
                      "no gradient step would ever run")
    errors += check_memory(args)
    if args.batch_size > args.buffer_size:
        errors.append(f"--batch-size {args.batch_size} is larger than --buffer-size {args.buffer_size}")
    if not 0.0 < args.gamma < 1.0:
        errors.append(f"--gamma must be in (0, 1), got {args.gamma}")
    if not 0.0 < args.critic_target_tau <= 1.0:
        errors.append(f"--critic-target-tau must be in (0, 1], got {args.critic_target_tau}")
    for name in ["learning_rate", "init_temperature", "lipschitz_l"]:
        if getattr(args, name) <= 0:
            errors.append(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    if args.min_temperature <= 0 or args.min_temperature > args.init_temperature:
        errors.append(f"--min-temperature must be in (0, --init-temperature], got {args.min_temperature}")
    if args.temperature_lr < 0 or args.curriculum_c < 0:
        errors.append("--temperature-lr and --curriculum-c must be >= 0")
    if args.curriculum and args.num_curriculum_goals > args.curriculum_pool_size:
        errors.append(f"--num-curriculum-goals {args.num_curriculum_goals} exceeds --curriculum-pool-size "
                      f"{args.curriculum_pool_size}: the matching needs at least K candidate trajectories")
    if args.always_auxiliary and not args.auxiliary:
        errors.append("--always-auxiliary contradicts --no-auxiliary")
    if args.oracle:
        defaults = Args()
        changed = [f"--{n.replace('_', '-')}" for n in CURRICULUM_FLAGS if getattr(args, n) != getattr(defaults, n)]
        if changed:
            errors.append(f"--oracle trains on the evaluation goals without a curriculum: it takes no {', '.join(changed)}")
    if args.oracle and (args.always_auxiliary or not args.auxiliary):
        errors.append("--oracle is episodic single-agent SAC+HER: it takes neither --always-auxiliary nor --no-auxiliary")
    return errors


def main(argv=None):
    args = tyro.cli(Args, args=parse_step_counts(sys.argv[1:] if argv is None else list(argv)))
    try:
        envs_reset_free.get_task(args.env_id)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    errors = check_args(args)
    if args.track:
        try:
            import wandb  # noqa: F401
        except ImportError:
            errors.append("--track needs wandb: pip install wandb")
    if errors:
        for e in errors:
            print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    try:
        stats = train(args)
    except Diverged as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(3)
    if "stopped_by" in stats:
        sys.exit(128 + stats["stopped_by"])
    return stats


if __name__ == "__main__":
    main()
