# IBC, reward-free: the non-episodic loop and bidirectional curriculum of IBC (Kim, Cho & Kim, ICML 2023,
# Section 5.3 "Towards Reward-free Operation") with C-learning agents (Eysenbach, Salakhutdinov & Levine,
# ICLR 2021) in place of SAC: they learn from future-state classification and never see the environment
# reward; success thresholds are used only by the switching rule and for reporting.  CleanRL-style single
# file, repeating ibc_sac_continuous.py on purpose, in its order: Args -> networks and the agent -> replay
# -> curriculum -> evaluation -> train() (what you read is what runs by default); then the forms only a
# flag runs (--no-fused-critic, --bf16) and the flag checks (skip them on a first read).  The
# bookkeeping (logs, signals, checkpoints) is in run_bookkeeping.py.
#
#   python ibc_c_learning.py --env-id FetchReach                 # the paper's variant (no curriculum)
#   python ibc_c_learning.py --env-id FetchReach --curriculum    # with the bidirectional curriculum
# --curriculum is our addition (the paper did not add the curriculum to this variant, and the authors
# released no code for it).  C-learning follows its official code (Eysenbach et al., 2021).
import collections
import math
import os
import random
import sys
import time
import types
from dataclasses import dataclass
from functools import partial
from typing import Annotated, Literal, Optional

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro

import envs_reset_free
import run_bookkeeping
from matching import matching_cost, min_cost_matching
from run_bookkeeping import Diverged, check_finite


@dataclass
class Args(run_bookkeeping.RunFlags):  # + the run's own flags: --run-name, --track, --capture-video, ...
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment (part of the run name)"""
    seed: int = 1
    """seed of the experiment (python, numpy, torch and the envs)"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """if toggled, use CUDA when it is available"""

    # ---- environment and budget -------------------------------------------------------------
    env_id: Annotated[str, tyro.conf.arg(help=envs_reset_free.ENV_ID_HELP)] = "FetchPush"
    total_timesteps: Optional[int] = None
    """total environment steps (default: the task table's budget, 1e6 or 2e6)"""
    eval_frequency: int = 10000
    """evaluate the forward policy every this many environment steps (and at step 0 and the end)"""
    num_eval_episodes: int = 20
    """episodes per evaluation"""

    # ---- C-learning (the defaults of its official code) --------------------------------------
    critic_hidden_dim: int = 256
    """width of the classifier's hidden layers"""
    critic_hidden_depth: int = 2
    """number of hidden layers of each classifier head"""
    critic_target_tau: float = 0.005
    """soft-update coefficient of the target classifiers"""
    critic_target_update_frequency: int = 1
    """update the target classifiers when the global step is a multiple of this"""
    actor_hidden_dim: int = 256
    """width of the actor's hidden layers"""
    actor_hidden_depth: int = 2
    """number of hidden layers of the actor"""
    actor_update_frequency: int = 1
    """update the actor when the global step is a multiple of this"""
    batch_size: int = 256
    """batch size of both agents"""
    gamma: float = 0.99
    """discount of the future-state distribution"""
    learning_rate: float = 3e-4
    """Adam learning rate of actor and classifier"""
    w_clipping: float = 20.0
    """clip of the bootstrapped importance weight w = C/(1-C) (later official default; 1/(1-gamma)=100 originally)"""
    relabel_next_prob: float = 0.5
    """fraction of each batch whose goal is the next state (positives); the rest get random replay goals"""
    actor_loss: Literal["C", "logC"] = "C"
    """actor objective: maximise min C (official default) or log min C (the paper's form)"""
    goal_space: Literal["state", "task"] = "state"
    """'state': the classifier's goals are whole observations (C-learning's and the paper's); 'task': phi_f / phi_a"""
    buffer_size: int = 1_000_000
    """capacity of each agent's replay buffer (transitions)"""
    random_steps: int = 10000
    """uniformly random actions for the first this many steps"""
    learning_starts: int = 10000
    """no gradient updates before this global step"""
    bf16: bool = False
    """if toggled, bfloat16 autocast for the matmuls (fast with AMX/avx512_bf16 or a GPU, far slower without)"""
    fused_critic: bool = True
    """run the two classifiers as one batched ensemble: the same function, faster; --no-fused-critic: two plain MLPs"""

    # ---- bidirectional curriculum (Section 4.2), off by default here --------------------------
    curriculum: bool = False
    """add the bidirectional curriculum (our addition; the paper's reward-free variant has none)"""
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
    """actions sampled per pool state to estimate the value proxy in the cost"""
    value_scaling: Literal["normalized", "raw"] = "normalized"
    """'normalized': -V*(1-gamma)*max_goal_distance/L (the units L = 5 is meant in); 'raw': -V/L literally"""
    matching_method: Literal["scipy", "mcmf"] = "scipy"
    """solver of Eq. (hgg): scipy's linear_sum_assignment (fast) or our min-cost max-flow (same optimum)"""
    goal_draws: int = 2
    """draws of a curriculum goal that is already satisfied at the current state before giving up"""

    # ---- variants ------------------------------------------------------------------------------
    auxiliary: bool = True
    """use the auxiliary agent; --no-auxiliary is naive reset-free C-learning"""
    always_auxiliary: bool = False
    """activate the auxiliary agent after every forward attempt (FBRL), not only after failures"""
    task_goals: Literal["train", "eval"] = "train"
    """forward goals without the curriculum: 'train' the training env's goals (the task's target list on
    PointUMaze, Tabletop and the door, g_eval on Fetch; the paper's naive RL), 'eval' g_eval only (EARL's naive)"""
    oracle: bool = False
    """episodic C-learning: a true reset and an evaluation goal before every attempt"""


# ==== Networks: (256, 256) ReLU MLPs, Glorot-uniform init, as C-learning's official code ==========
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # TF-Agents leaves log sigma unclamped; the clamp is our safety margin


def mlp(in_dim, hidden_dim, depth, out_dim):
    layers, d = [], in_dim
    for _ in range(depth):
        layers += [nn.Linear(d, hidden_dim), nn.ReLU()]
        d = hidden_dim
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def glorot_init(module):
    if isinstance(module, nn.Linear):
        nn.init.xavier_uniform_(module.weight)
        nn.init.zeros_(module.bias)


# The twin classifiers are written as they run: one two-member ensemble, one batched matmul per layer,
# for the reason measured in ibc_sac_continuous.py (3-8 % faster updates in fp32 and 23-25 % under --bf16
# on a 2-core CPU than with two separate MLPs).  Those two MLPs, the textbook form, are Classifier below
# train() (--no-fused-critic); a test checks both give one function.
class EnsembleLinear(nn.Module):
    """E independent linear layers applied in one batched matmul: (E, B, in) -> (E, B, out)."""

    def __init__(self, ensemble_size, in_dim, out_dim):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(ensemble_size, in_dim, out_dim))
        self.bias = nn.Parameter(torch.zeros(ensemble_size, 1, out_dim))

    def forward(self, x):
        return torch.baddbmm(self.bias, x, self.weight)


class FusedClassifier(nn.Module):
    """Twin classifiers C_k(s, a, g) = sigmoid(logit_k), k = 1, 2: two MLPs on [x, a] run side by
    side as one ensemble, one batched matmul per layer, returning the logits stacked, (num_c, B)
    (downstream works in logit space, numerically stable).  Classifier k's layer l is
    ``layers[l].weight[k]`` (an nn.Linear weight transposed) and ``layers[l].bias[k]``."""

    def __init__(self, in_dim, act_dim, hidden_dim, depth, num_c=2):
        super().__init__()
        self.num_c = num_c
        dims = [in_dim + act_dim] + [hidden_dim] * depth + [1]
        self.layers = nn.ModuleList(EnsembleLinear(num_c, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.apply(self.init_weights)

    @staticmethod
    def init_weights(module):
        """glorot_init, and an EnsembleLinear member by member."""
        if isinstance(module, EnsembleLinear):
            with torch.no_grad():
                for e in range(module.weight.shape[0]):
                    nn.init.xavier_uniform_(module.weight[e])
                module.bias.zero_()
        else:
            glorot_init(module)

    def forward(self, x, action):
        h = torch.cat([x, action], dim=-1)
        h = h.unsqueeze(0).expand(self.num_c, *h.shape)
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i < len(self.layers) - 1:
                h = F.relu(h)
        return h.squeeze(-1)


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy pi(a | s, g), sigma = exp(raw) (clamped for safety)."""

    def __init__(self, in_dim, act_dim, hidden_dim, depth):
        super().__init__()
        self.policy = mlp(in_dim, hidden_dim, depth, 2 * act_dim)
        self.apply(glorot_init)

    def forward(self, x):
        mu, log_std = self.policy(x).chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    @staticmethod
    def squash(mu, log_std, eps):
        """a = tanh(mu + sigma * eps) and log pi(a) summed over action dims."""
        u = mu + log_std.exp() * eps
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob

    def sample(self, x):
        mu, log_std = self(x)
        return self.squash(mu, log_std, torch.randn_like(mu))


def c_learning_critic_loss(logits, target_logits_next, n_next, gamma, w_clipping):
    """TD C-learning loss of one batch, in logit space, for each twin:

        L = 1/B [ sum_{i < n_next} (1 - gamma) * BCE(logit_i, 1)                       (next-state positives)
                + sum_{i >= n_next} (1 + gamma w_i) * BCE(logit_i, gamma w_i / (1 + gamma w_i)) ]   (random goals)

    with w_i = clip(C/(1-C), 0, w_max) = exp(min(min_k target_logit_k(s'_i, a'_i, g_i), log w_max)),
    stop-gradient.  The second line equals -(gamma w log C + log(1 - C)).  Twin losses are
    summed, then halved (the official critic_loss_weight 0.5).
    logits: (num_c, B); target_logits_next: (num_c, B) at (s', a' ~ pi(s', g), g)."""
    b = logits.shape[-1]
    with torch.no_grad():
        min_target = target_logits_next.min(dim=0).values.clamp(max=math.log(w_clipping))
        w = min_target.exp()
        labels = torch.sigmoid(min_target + math.log(gamma))  # = gamma w / (1 + gamma w)
        weights = 1.0 + gamma * w
        labels[:n_next] = 1.0
        weights[:n_next] = 1.0 - gamma
    bce = F.binary_cross_entropy_with_logits(logits, labels.expand_as(logits), reduction="none")  # (num_c, B)
    return 0.5 * (weights * bce).sum() / b, w


class CLearningAgent:
    """One goal-conditioned C-learning agent (the forward or the auxiliary one)."""

    def __init__(self, in_dim, act_dim, args: Args, device):
        self.args, self.device = args, device
        self.actor = Actor(in_dim, act_dim, args.actor_hidden_dim, args.actor_hidden_depth).to(device)
        classifier = (
            FusedClassifier if args.fused_critic else Classifier
        )  # the same function; Classifier: --no-fused-critic
        self.critic = classifier(in_dim, act_dim, args.critic_hidden_dim, args.critic_hidden_depth).to(device)
        self.critic_target = classifier(in_dim, act_dim, args.critic_hidden_dim, args.critic_hidden_depth).to(device)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        if args.bf16:  # --bf16: every forward of the three networks under bfloat16 autocast, outputs in float32
            run_in_bf16(self.actor, self.critic, self.critic_target)
        adam = dict(lr=args.learning_rate, eps=1e-8, fused=True)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), **adam)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), **adam)
        self.num_updates = 0

    @torch.no_grad()
    def act(self, x: np.ndarray, deterministic: bool) -> np.ndarray:
        mu, log_std = self.actor(torch.as_tensor(x, dtype=torch.float32, device=self.device).unsqueeze(0))
        a = torch.tanh(mu) if deterministic else Actor.squash(mu, log_std, torch.randn_like(mu))[0]
        a = a.clamp(-1.0, 1.0)[0].cpu().numpy()
        if not np.isfinite(a).all():
            raise Diverged("actor output")
        return a

    def update(self, batch: dict, global_step: int) -> dict:
        args = self.args
        x, a, x_next = (
            torch.as_tensor(batch[k], dtype=torch.float32, device=self.device) for k in ("x", "action", "x_next")
        )
        # 1. classifier step
        with torch.no_grad():
            a_next, _ = self.actor.sample(x_next)  # a' ~ pi(. | s', g) from the current actor
            target_logits = self.critic_target(x_next, a_next)
        logits = self.critic(x, a)
        critic_loss, w = c_learning_critic_loss(logits, target_logits, batch["n_next"], args.gamma, args.w_clipping)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()
        losses = dict(critic_loss=critic_loss.detach(), logit_mean=logits.detach().mean(), w_mean=w.mean())
        # 2. actor step on all rows, through the just-updated online classifiers; no entropy term
        if global_step % args.actor_update_frequency == 0 or self.num_updates == 0:
            a_pi, logp = self.actor.sample(x)
            min_logit = self.critic(x, a_pi).min(dim=0).values
            objective = torch.sigmoid(min_logit) if args.actor_loss == "C" else F.logsigmoid(min_logit)
            actor_loss = -objective.mean()
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_optimizer.step()
            losses.update(actor_loss=actor_loss.detach(), entropy=-logp.detach().mean())
        # 3. Polyak update of the target classifiers
        if global_step % args.critic_target_update_frequency == 0:
            with torch.no_grad():
                for p, tp in zip(self.critic.parameters(), self.critic_target.parameters()):
                    tp.lerp_(p, args.critic_target_tau)
        self.num_updates += 1
        return losses

    def load_weights(self, weights: dict) -> None:
        """The networks of state_dict(): a saved model, or a checkpoint's agent."""
        for name in ("actor", "critic", "critic_target"):
            getattr(self, name).load_state_dict(weights[name])

    def state_dict(self):
        return {name: getattr(self, name).state_dict() for name in ("actor", "critic", "critic_target")}

    def state(self) -> dict:
        """Everything a resumed run needs: networks, optimizers, the update counter."""
        optimizers = {name: getattr(self, name).state_dict() for name in ("actor_optimizer", "critic_optimizer")}
        return self.state_dict() | optimizers | {"num_updates": self.num_updates}

    def load_state(self, state: dict) -> None:
        for name in ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.num_updates = int(state["num_updates"])


# ==== Replay for C-learning: next-state positives and replay-marginal random goals, no rewards ====
class CLearningReplayBuffer:
    """Transitions (s, a, s') of finished attempts with the achieved goals phi(s), phi(s') of this
    agent's goal map; no reward (C-learning never reads it).  A batch is ``[next | random]``, split
    at n_next = round(B * relabel_next_prob): rows [0, n_next) take g = phi(s') (label 1), the
    others g = phi(s_t) of a random permutation of those rows, i.e. goals from the replay marginal."""

    def __init__(self, capacity, obs_dim, goal_dim, act_dim, relabel_next_prob, rng):
        self.capacity, self.rng, self.relabel_next_prob = capacity, rng, relabel_next_prob
        f = np.float32
        self.obs, self.next_obs = np.zeros((capacity, obs_dim), f), np.zeros((capacity, obs_dim), f)
        self.ag, self.next_ag = np.zeros((capacity, goal_dim), f), np.zeros((capacity, goal_dim), f)
        self.action = np.zeros((capacity, act_dim), f)
        self.total = 0

    FIELDS = ("obs", "next_obs", "ag", "next_ag", "action")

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
        return 4 * (2 * task.observation_dim + 2 * task.goal_dim + task.action_dim)

    def __len__(self):
        return min(self.total, self.capacity)

    def add_attempt(self, obs, ag, action, next_obs, next_ag):
        idx = np.arange(self.total, self.total + len(action)) % self.capacity
        for name, value in zip(TRANSITION, (obs, ag, action, next_obs, next_ag)):
            getattr(self, name)[idx] = value
        self.total += len(action)

    def sample(self, batch_size):
        i = self.rng.integers(0, len(self), size=batch_size)
        n_next = int(round(batch_size * self.relabel_next_prob))
        goal = np.empty_like(self.ag[i])
        goal[:n_next] = self.next_ag[i[:n_next]]
        goal[n_next:] = self.ag[i[n_next:]][self.rng.permutation(batch_size - n_next)]
        return {
            "x": np.concatenate([self.obs[i], goal], axis=1),
            "action": self.action[i],
            "x_next": np.concatenate([self.next_obs[i], goal], axis=1),
            "n_next": n_next,
        }


# what an attempt keeps of each step, s, phi(s), a, s', phi(s') (no reward): add_attempt's parameters
TRANSITION = ("obs", "ag", "action", "next_obs", "next_ag")


def agent_input(obs: dict) -> np.ndarray:
    """Classifier and policy see concat(s_full, g)."""
    return np.concatenate([obs["observation"], obs["desired_goal"]])


def goal_space_view(task, goal_space: str, reference):
    """The env observation as the classifier sees it.  'task': unchanged (goals in phi_f / phi_a).
    'state': achieved goal = the whole observation, desired goal = the full state the env's goal
    stands for (``Task.goal_state`` with a fixed rho_0 reference observation), as in the paper's
    Section 5.3.  Success, the switching rule and the normalised distance stay in the goal space."""
    if goal_space == "task":
        return lambda obs, mode: obs

    def view(obs, mode):
        o, desired = obs["observation"], task.goal_state(obs["desired_goal"], mode, reference)
        return {"observation": o, "achieved_goal": o.copy(), "desired_goal": desired}

    return view


# ==== Bidirectional curriculum (Section 4.2): the pool, Eq. (hgg_cost), Eq. (hgg), T*, each attempt's goal ====
class TrajectoryPool:
    """FIFO pool of past forward attempts (states s_0 ... s_T), final state included: the paper's
    trajectories run to s_{t_final}."""

    def __init__(self, capacity, task):
        self.trajectories = collections.deque(maxlen=capacity)
        self.task = task

    def add(self, states: np.ndarray) -> bool:
        """Insert if the object (phi_f) or the agent (phi_a) moved during the attempt."""
        task = self.task
        moved = max(
            np.linalg.norm(task.phi_f_of(states[-1]) - task.phi_f_of(states[0])),
            np.linalg.norm(task.phi_a_of(states[-1]) - task.phi_a_of(states[0])),
        )
        if moved > task.pool_min_displacement:
            self.trajectories.append(np.asarray(states, dtype=np.float64))
            return True
        return False

    def padded(self):
        """The pool as one array (N, T_max, obs_dim) and its validity mask (N, T_max); the
        padding repeats s_0, so every entry is finite."""
        trajs = list(self.trajectories)
        n, t_max = len(trajs), max(len(s) for s in trajs)
        states = np.repeat(np.stack([s[:1] for s in trajs]), t_max, axis=1)
        mask = np.zeros((n, t_max), dtype=bool)
        for i, s in enumerate(trajs):
            states[i, : len(s)], mask[i, : len(s)] = s, True
        return states, mask

    def __len__(self):
        return len(self.trajectories)

    def state(self) -> list:
        return list(self.trajectories)

    def load_state(self, state: list) -> None:
        self.trajectories.extend(state)


def goal_distances(task, states, target_goals):
    """The distance d(., .) of Eq. (lipschitz) on goals, Euclidean in the forward goal space:
    d(phi_f(s_t^i), g*_j) for every pool state and target, (N, T, K)."""
    goals = task.phi_f_of(states)
    squared = np.zeros(goals.shape[:-1] + (len(target_goals),))
    for d in range(goals.shape[-1]):  # one goal coordinate at a time: no (N, T, K, dim) temporary
        squared += (goals[..., d, None] - target_goals[:, d]) ** 2
    return np.sqrt(squared)


def initial_state_distances(task, states, target_inits):
    """||phi_a(s0*_j) - phi_a(s_0^i)||: the initial-state term of Eq. (hgg_cost) before its weight c, (N, K)."""
    return np.linalg.norm(task.phi_a_of(states[:, 0])[:, None, :] - task.phi_a_of(target_inits)[None], axis=-1)


def value_bias_scale(value_scaling, gamma, lipschitz_l, max_goal_distance):
    """The factor in front of V in Eq. (hgg_cost), where the paper writes 1/L (L from Eq. (lipschitz),
    which turns Eq. (value_ftn) into the surrogate Eq. (surrogate)).  'normalized' (default):
    (1 - gamma) * max_goal_distance / L, the paper's V/L applied to the value normalised to [-1, 0]
    ((1 - gamma) V) and to distances normalised by the largest rho_0-to-target distance: the units in
    which L = 5 (Table 2) is meaningful.  'raw': 1/L literally, with V in [-1/(1-gamma), 0] -- with
    L = 5 the value term (up to 20) then swamps goal distances of ~0.3 m."""
    if value_scaling == "normalized":
        return (1.0 - gamma) * max_goal_distance / lipschitz_l
    return 1.0 / lipschitz_l


def curriculum_cost(task, states, mask, values, target_inits, target_goals, c, value_scale, dist=None, init_dist=None):
    """The cost of Eq. (hgg_cost) for every (trajectory i, target j):

        w_ij = c * ||phi_a(s0*_j) - phi_a(s_0^i)|| + min_t ( d(phi_f(s_t^i), g*_j) - value_scale * V_it )

    with value_scale from ``value_bias_scale`` (the paper's 1/L) and V_it = V^{pi_f}(s_0^i,
    phi_f(s_t^i)) of Eq. (value_ftn), in [-1/(1-gamma), 0]; d in the task's goal units.
    states (N, T, obs_dim) are padded trajectories with a validity mask (N, T); values (N, T).
    ``dist`` and ``init_dist`` may be passed when already computed.  Returns the cost (N, K)
    and the minimising t* (N, K)."""
    dist = goal_distances(task, states, target_goals) if dist is None else dist  # (N, T, K)
    init_dist = initial_state_distances(task, states, target_inits) if init_dist is None else init_dist
    term = np.where(mask[:, :, None], dist - value_scale * values[:, :, None], np.inf)
    t_star = term.argmin(axis=1)  # (N, K)
    forward_term = np.take_along_axis(term, t_star[:, None, :], axis=1)[:, 0, :]
    return c * init_dist + forward_term, t_star


def values_at_every_state(states, mask, value_fn, v_min):
    """V^{pi_f}(s_0^i, phi_f(s_t^i)) of Eq. (value_ftn) at every pool state, in one batched pass:
    the values V_it of Eq. (hgg_cost), (N, T), with ``v_min`` at the padding."""
    values = np.full(mask.shape, float(v_min))
    values[mask] = value_fn(states[:, 0], states, mask)
    check_finite({"values": values}, "curriculum")
    return values


def pool_values(task, states, mask, value_fn, dist, init_cost, value_scale, v_min, needed=None):
    """match_curriculum's default value pass: V^{pi_f}(s_0^i, phi_f(s_t^i)) wherever it can change
    the matching of Eq. (hgg), ``v_min`` elsewhere (``values_at_every_state``, the reference, values
    everywhere).  ``init_cost`` (N, K) is Eq. (hgg_cost)'s weighted initial-state term; ``needed`` is
    how many rows of each target's column the matching can use (K when every trajectory is one row;
    None: all).  The value term -value_scale * V lies in [0, B], B = -value_scale * v_min, so w_ij
    lies in [lower_ij, lower_ij + B], lower_ij = init_cost_ij + min_t d_tj.  Three exact reductions:

    * V depends on t only through phi_f(s_t) (``value_fn.goal_of(s_t)`` where it reads more of the
      state): a run of states with the same goal (a block or door that did not move) is valued once.
    * An optimal matching gives target j one of its ``needed`` cheapest rows (else moving j to a free
      one would lower the total): a pair whose lower bound exceeds an upper bound on that needed-th
      cheapest cost never enters it.  The bound starts at lower + B and tightens once each pair's
      closest state is valued.
    * In a pair that can enter it, a state whose distance exceeds the smallest cost term found so
      far is never the argmin of min_t.

    Skipped states get ``v_min``, which raises only costs that never enter the matching: the total
    cost equals the full pass's, and so do the chosen (trajectory, t*) pairs when the optimum is
    unique.  With sampled actions, a run of k equal goals gets one estimate of V where the full pass
    drew k and kept the most optimistic (unbiased instead of biased upwards), so costs are not
    identical in distribution.  Returns the values (N, T) and the number of states valued."""
    n, t_max = mask.shape
    goals = getattr(value_fn, "goal_of", task.phi_f_of)(states)  # what V reads of s_t (phi_f, or all of it)
    new_goal = np.ones(mask.shape, dtype=bool)
    new_goal[:, 1:] = np.any(goals[:, 1:] != goals[:, :-1], axis=-1)
    new_goal &= mask
    run = np.cumsum(new_goal.ravel()).reshape(mask.shape) - 1  # run of equal goals -> one id
    run_value = np.zeros(int(new_goal.sum()))
    done = np.zeros(len(run_value), dtype=bool)
    heads = np.flatnonzero(new_goal.ravel())  # the first state of every run, row-major

    def value(selected):
        todo = np.unique(run[selected])
        todo = todo[~done[todo]]
        if len(todo):
            first = np.zeros(n * t_max, dtype=bool)
            first[heads[todo]] = True
            run_value[todo] = value_fn(states[:, 0], states, first.reshape(mask.shape))  # one batched pass
            done[todo] = True
            check_finite({"values": run_value[todo]}, "curriculum")

    d = np.where(mask[:, :, None], dist, np.inf)
    closest = d.argmin(axis=1)  # (N, K)
    lower = init_cost + np.take_along_axis(d, closest[:, None, :], axis=1)[:, 0]  # the cost if V were 0
    live = np.ones(lower.shape, dtype=bool)  # pairs (i, j) that can enter the matching

    def keep_the_cheapest(upper):
        if needed is not None and needed < n:
            live[:] &= lower <= np.partition(np.where(live, upper, np.inf), needed - 1, axis=0)[needed - 1]

    keep_the_cheapest(lower - value_scale * v_min)
    at_closest = np.zeros(mask.shape, dtype=bool)
    at_closest[np.nonzero(live)[0], closest[live]] = True
    value(at_closest)
    known = done[run] & mask
    term = np.where(known[:, :, None], d - value_scale * run_value[run][:, :, None], np.inf)
    bound = term.min(axis=1)  # (N, K): min_t of the cost term is at most this
    keep_the_cheapest(init_cost + bound)
    value(mask & ~known & ((d <= bound[:, None, :]) & live[:, None, :]).any(axis=2))
    return np.where(mask & done[run], run_value[run], v_min), int(done.sum())


def match_curriculum(
    task, states, mask, value_fn, target_inits, target_goals, c, value_scale, v_min, method="mcmf", exhaustive=False
):
    """Eq. (hgg): the K pool states, one per target, that minimise the total cost of Eq. (hgg_cost)
    under Eq. (with_constraint) (each trajectory supplies at most one state).  The cost reads V at
    every pool state (``values_at_every_state``, ``exhaustive=True``); by default it goes through
    ``pool_values`` (faster: exact reductions), which values only the states that can enter the matching: the
    same total cost, and the same chosen states when the optimum is unique.  With fewer distinct
    trajectories than targets the pool is repeated, only as often as needed (ceil(K / N) copies).
    Returns the chosen trajectory and t* per target, the total cost, and the share of states valued."""
    n, k = len(states), len(target_goals)
    copies = max(1, math.ceil(k / n))
    dist = goal_distances(task, states, target_goals)
    init_dist = initial_state_distances(task, states, target_inits)
    if exhaustive:
        values, n_valued = values_at_every_state(states, mask, value_fn, v_min), int(mask.sum())
    else:
        values, n_valued = pool_values(
            task, states, mask, value_fn, dist, c * init_dist, value_scale, v_min, needed=k if copies == 1 else None
        )
    cost, t_star = curriculum_cost(
        task, states, mask, values, target_inits, target_goals, c, value_scale, dist, init_dist
    )
    row_traj = np.tile(np.arange(n), copies)
    rows = min_cost_matching(cost[row_traj], method=method)
    chosen = row_traj[rows]
    return chosen, t_star[chosen, np.arange(k)], matching_cost(cost[row_traj], rows), n_valued / float(mask.sum())


class BidirectionalCurriculum:
    """K forward goals and K auxiliary goals, re-chosen by the matching of Eq. (hgg)."""

    def __init__(self, task, args: Args, initial_observations, target_goals, max_goal_distance, rng):
        self.task, self.args, self.rng = task, args, rng
        # T*: rho_0,tar = rho_0 observations + noise (redrawn per update where the task says so), rho_tar
        self.initial_observations = initial_observations
        self.target_inits = task.noisy_initial_states(initial_observations, rng)
        self.target_goals = target_goals
        self.max_goal_distance = max_goal_distance
        # Before the first update the goals sit near rho_0, so the first attempts are easy:
        # phi(s0) + N(0, delta^2) on the used goal dims.
        self.forward_goals = self._jitter(task.phi_f_of(self.target_inits), "forward")
        self.auxiliary_goals = self._jitter(task.phi_a_of(self.target_inits), "auxiliary")
        self.value_scale = value_bias_scale(args.value_scaling, args.gamma, args.lipschitz_l, max_goal_distance)

    def _jitter(self, goals, mode):
        task = self.task
        std = np.zeros(task.goal_dim)
        std[: len(task.phi_f if mode == "forward" else task.phi_a)] = task.threshold(mode)
        return task.clip_goal(goals + self.rng.normal(size=goals.shape) * std, mode)

    def state(self) -> dict:
        return {key: getattr(self, key) for key in ("target_inits", "forward_goals", "auxiliary_goals")}

    def load_state(self, state: dict) -> None:
        for key, value in state.items():
            setattr(self, key, value)

    def update(self, pool: TrajectoryPool, value_fn) -> dict:
        """Re-choose the K forward and K auxiliary goals.  Returns what the scripts log: the total
        cost, forward_distance = mean_j ||g_f,j - g*_j|| / max_goal_distance (and its p90 and max),
        auxiliary_distance = mean_j ||g_a,j - phi_a(s0*_j)|| / max_goal_distance (Fig.
        curriculum-visualize), the share of pool states valued, and the update's wall time."""
        t0 = time.perf_counter()
        task = self.task
        if task.redraw_targets_each_update:
            self.target_inits = task.noisy_initial_states(self.initial_observations, self.rng)
        if not len(pool):  # nothing to match yet: use T* itself
            self.forward_goals = self.target_goals.copy()
            self.auxiliary_goals = task.phi_a_of(self.target_inits)
            return {"update_seconds": time.perf_counter() - t0}
        states, mask = pool.padded()
        targets, v_min = (self.target_inits, self.target_goals), -1.0 / (1.0 - self.args.gamma)
        chosen, t_star, cost, valued_fraction = match_curriculum(
            task,
            states,
            mask,
            value_fn,
            *targets,
            self.args.curriculum_c,
            self.value_scale,
            v_min,
            self.args.matching_method,
        )
        self.forward_goals = task.phi_f_of(states[chosen, t_star])  # phi_f(s_t*) of the matched trajectory
        self.auxiliary_goals = task.phi_a_of(states[chosen, 0])  # phi_a(s_0): where that attempt started
        forward_distances = task.goal_distance(self.forward_goals, self.target_goals) / self.max_goal_distance
        return {
            "cost": cost,
            "forward_distance": float(np.mean(forward_distances)),
            "forward_distance_p90": float(np.percentile(forward_distances, 90)),  # the far targets, which a mean hides
            "forward_distance_max": float(np.max(forward_distances)),
            "auxiliary_distance": float(
                np.mean(task.goal_distance(self.auxiliary_goals, task.phi_a_of(self.target_inits)))
                / self.max_goal_distance
            ),
            "valued_fraction": valued_fraction,
            "update_seconds": time.perf_counter() - t0,
        }

    def sample(self, mode):
        goals = self.forward_goals if mode == "forward" else self.auxiliary_goals
        return self.task.noisy_goal(goals[self.rng.integers(len(goals))], mode, self.rng)


def target_pairs(task, k, seed):
    """T* = (rho_0,tar, rho_tar) before its noise: K initial observations drawn from rho_0 and K
    target goals (K samples of the evaluation goals, fixed for the run, or K from the task's target
    list, as the task table says), and the largest rho_0-to-target distance, which normalises goal
    distances."""
    init_obs, eval_goals = envs_reset_free.sample_initial_observations(task.env_id, k, seed=seed + 30_000)
    target_goals = eval_goals if task.target_goals is None else task.target_goal_sample(k, seed)
    max_goal_distance = float(task.goal_distance(task.phi_f_of(init_obs)[:, None], target_goals[None]).max())
    return init_obs, target_goals, max_goal_distance


class TaskGoals:
    """The goal source without the bidirectional curriculum (IBC w/o bidirectional, naive RL):
    forward goals from ``forward_goal`` (the training env's goals, or the evaluation goals with
    --task-goals eval), auxiliary goals phi_a of a rho_0 state, i.e. of one of the reset
    observations T* is built from, without T*'s noise: a place the system starts from, so one the
    auxiliary agent can bring it back to (T*'s noise can put a goal out of reach: on the door, half
    of it lies beyond the hand's y range, whose end the hand starts at)."""

    def __init__(self, task, forward_goal, initial_observations, rng):
        self.task, self.forward_goal, self.rng = task, forward_goal, rng
        self.initial_goals = task.phi_a_of(np.asarray(initial_observations))

    def state(self) -> dict:  # nothing changes during a run: the goals are rebuilt from the seed
        return {}

    def load_state(self, state: dict) -> None:
        pass

    def sample(self, mode):
        if mode == "forward":
            return self.forward_goal()
        return self.initial_goals[self.rng.integers(len(self.initial_goals))]


def draw_goal(task, goals, mode, obs, goal_draws, task_goal):
    """Algorithm 1, line 4: the goal of the next attempt from ``goals`` (the curriculum or
    TaskGoals), redrawn while it is already satisfied at the current state, since a goal reached
    before the attempt starts teaches nothing.  After ``goal_draws`` satisfied draws a forward
    attempt takes ``task_goal()`` (a training goal of the task, or g_eval with --task-goals eval),
    an auxiliary one keeps the last draw.  That goal can be met already too (the door at its open
    start, given the open target): the attempt then succeeds at its first step, as in the
    released code."""
    achieved = task.phi(obs["observation"], mode)
    for _ in range(max(1, goal_draws)):
        goal = goals.sample(mode)
        if not task.is_success(achieved, goal, mode):
            return goal
    return task_goal() if mode == "forward" else goal


def logits_for_many_actions(classifier, x, actions):
    """Logits for M actions per state, actions (M, B, A) -> (2, M, B), float32: what
    make_value_fn averages.  A FusedClassifier runs the state part of its first layer once per
    state, under bf16 autocast when its forward runs in bf16; any other classifier runs its
    forward once on all M x B (state, action) pairs."""
    m, b, a = actions.shape
    if not isinstance(classifier, FusedClassifier):
        return classifier(x.expand(m, *x.shape).reshape(m * b, -1), actions.reshape(m * b, a)).view(-1, m, b)
    with torch.autocast(x.device.type, torch.bfloat16, enabled=getattr(classifier, "runs_in_bf16", False)):
        first = classifier.layers[0]
        n_x = x.shape[-1]
        h_state = torch.baddbmm(first.bias, x.unsqueeze(0).expand(classifier.num_c, *x.shape), first.weight[:, :n_x])
        h_action = torch.bmm(actions.reshape(1, m * b, a).expand(classifier.num_c, m * b, a), first.weight[:, n_x:])
        h = F.relu(h_action.view(classifier.num_c, m, b, -1) + h_state.unsqueeze(1)).view(classifier.num_c, m * b, -1)
        for i, layer in enumerate(classifier.layers[1:]):
            h = layer(h)
            if i < len(classifier.layers) - 2:
                h = F.relu(h)
    return h.view(classifier.num_c, m, b).float()


def make_value_fn(agent: CLearningAgent, task, num_samples, gamma, goal_of, chunk=512):
    """The value proxy of C-learning for Eq. (hgg_cost).  The classifier estimates C(s, a, g) =
    p+(g | s, a) / (p+(g | s, a) + p(g)), the probability that g is a discounted-future state of
    (s, a) rather than a random replay state (its logit: the log density ratio).  We use

        V(s0, g) = -(1 - E_{a ~ pi_f}[min_k C_k(s0, a, g)]) / (1 - gamma)   in [-1/(1-gamma), 0],

    the range and orientation of the SAC value under -1/0 rewards, monotone in the log ratio, so the
    cost's value bias and --value-scaling keep their meaning; C, unlike the raw ratio, is bounded,
    so an over-confident far-off logit cannot dominate the matching."""

    @torch.no_grad()
    def value_fn(s0, states, mask):
        idx_i, _ = np.nonzero(mask)
        x = np.concatenate([s0[idx_i], goal_of(states[mask])], axis=1)  # goal_of: phi_f, or the whole state
        out = np.empty(len(x))
        for a in range(0, len(x), chunk):
            xb = torch.as_tensor(x[a : a + chunk], dtype=torch.float32, device=agent.device)
            mu, log_std = agent.actor(xb)
            eps = torch.randn((num_samples,) + mu.shape, device=agent.device)
            act, _ = Actor.squash(mu, log_std, eps)  # (M, B, A)
            logit = logits_for_many_actions(agent.critic, xb, act).min(dim=0).values  # (M, B)
            classifier = torch.sigmoid(logit).mean(0)
            out[a : a + chunk] = (-(1.0 - classifier) / (1.0 - gamma)).cpu().numpy()
        return out

    value_fn.goal_of = goal_of  # what the value reads of s_t: pool_values groups states on it
    return value_fn


def next_mode(mode: str, succeeded: bool, use_auxiliary: bool, always_auxiliary: bool) -> str:
    """The switching rule of Algorithm 1 (conditional activation, Section 4.1):
    after the auxiliary agent, always the forward agent; after a successful forward attempt, the
    forward agent again; after a failed one, the auxiliary agent (FBRL: after every one)."""
    if mode == "auxiliary" or not use_auxiliary:
        return "forward"
    if always_auxiliary:
        return "auxiliary"
    return "forward" if succeeded else "auxiliary"


# ==== Evaluation: deterministic forward policy; success rate and normalised distance ==============
def evaluate(agent: CLearningAgent, eval_env, num_episodes, record=False, view=lambda obs, mode: obs):
    """Success rate, return and normalized_distance = ||phi_f(s_final) - g|| / ||phi_f(s_0) - g||
    (1 = no progress, 0 = at the goal; s_final is the state at the first success or the eval
    horizon; an episode that starts at its goal counts as 0), averaged over the episodes."""

    def policy(obs):
        return agent.act(agent_input(view(obs, "forward")), deterministic=True)

    successes, returns, distances, frames = [], [], [], []
    for ep in range(num_episodes):
        obs, _ = eval_env.reset()
        d0 = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        ret, done, video = 0.0, False, record and ep == 0
        frames += [eval_env.render()] if video else []
        while not done:
            obs, r, terminated, truncated, info = eval_env.step(policy(obs))
            ret, done = ret + r, terminated or truncated  # the return is reported only; never used for learning
            frames += [eval_env.render()] if video else []
        if video:  # on past the end, so that a quick success is seen (the env is put back as it was)
            frames += eval_env.video_tail(policy, obs)
        d_final = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
        distances.append(d_final / d0 if d0 > 0 else 0.0)
        successes.append(bool(info["is_success"]))
        returns.append(ret)
    metrics = {"success_rate": successes, "return": returns, "normalized_distance": distances}
    return {k: float(np.mean(v)) for k, v in metrics.items()}, frames


# ==== Algorithm 1: the non-episodic loop ==========================================================
@dataclass
class LoopState:
    """What the loop of train() carries from one env step to the next: a checkpoint keeps it and a
    resumed run gets it back."""

    mode: str  # O of Algorithm 1: the agent of the attempt in progress, "forward" or "auxiliary"
    obs: dict  # s, with the attempt's goal g
    attempt: dict  # the transitions of the attempt in progress (TRANSITION's keys)
    n_forward: int = 0  # finished forward attempts
    eval_success: float = float("nan")  # the deployed policy's success at its last evaluation
    last_eval_step: int = 0
    deployed_policy_metric: float = 0.0  # D(A) of Eq. (arl), with J = success rate and J(pi*) = 1


def evaluate_deployed(evaluation, loop: LoopState, step: int, run) -> None:
    """Run ``evaluation`` (the deployed forward policy on the evaluation env: its metrics and the
    frames of its first episode) at ``step`` and log it with D(A) of Eq. (arl): the policy deployed
    during (last evaluation, step] is the one evaluated last, so that interval is charged 1 - its
    success."""
    metrics, frames = evaluation()
    if step > loop.last_eval_step:
        loop.deployed_policy_metric += (1.0 - loop.eval_success) * (step - loop.last_eval_step)
    loop.last_eval_step, loop.eval_success = step, metrics["success_rate"]
    run.evaluation(step, metrics | {"deployed_policy_metric": loop.deployed_policy_metric}, frames)


def make_envs(args, env=None, eval_env=None):
    """The training env (the oracle trains episodically on the evaluation task) and the evaluation
    env, each unless given.  Rendering never changes the simulation, so a video changes no logged number."""
    if env is None:
        env = (envs_reset_free.make_eval_env if args.oracle else envs_reset_free.make_env)(args.env_id, seed=args.seed)
    if eval_env is None:
        render_mode = "rgb_array" if args.capture_video else None
        eval_env = envs_reset_free.make_eval_env(args.env_id, seed=args.seed + 10_000, render_mode=render_mode)
    return env, eval_env


def train(args: Args, env=None, eval_env=None):
    task = envs_reset_free.get_task(args.env_id)
    total_timesteps = args.total_timesteps or task.total_timesteps
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    rng = np.random.default_rng(args.seed)
    env, eval_env = make_envs(args, env, eval_env)

    # ---- Algorithm 1, line 1 (input): the two agents, each with its own replay buffer (no rewards stored)
    modes = ("forward", "auxiliary") if (args.auxiliary and not args.oracle) else ("forward",)
    goal_dim = task.observation_dim if args.goal_space == "state" else task.goal_dim  # the classifier's goals
    in_dim, act_dim = task.observation_dim + goal_dim, task.action_dim
    agents = {m: CLearningAgent(in_dim, act_dim, args, device) for m in modes}
    dims = (task.observation_dim, goal_dim, act_dim)
    buffers = {m: CLearningReplayBuffer(args.buffer_size, *dims, args.relabel_next_prob, rng) for m in modes}

    # ---- T* = (rho_0,tar, rho_tar), and where the goals of Algorithm 1, line 4 come from --------
    init_obs, target_goals, max_goal_distance = target_pairs(task, args.num_curriculum_goals, args.seed)
    task_goal = env.sample_task_goal if args.task_goals == "train" else env.sample_eval_goal
    if args.curriculum and not args.oracle:
        goal_source = BidirectionalCurriculum(task, args, init_obs, target_goals, max_goal_distance, rng)
    else:  # the oracle's goals come with each env.reset(); these serve only --no-curriculum
        goal_source = TaskGoals(task, task_goal, init_obs, rng)
    pool = TrajectoryPool(args.curriculum_pool_size, task)
    view = goal_space_view(task, args.goal_space, init_obs[0])
    goal_of = (lambda states: states) if args.goal_space == "state" else task.phi_f_of  # what the classifier reads
    value_fn = make_value_fn(agents["forward"], task, args.curriculum_value_samples, args.gamma, goal_of)

    attempt_length = task.eval_horizon if args.oracle else task.attempt_length  # the oracle's are eval episodes
    evaluation = partial(evaluate, agents["forward"], eval_env, args.num_eval_episodes, args.capture_video, view)

    # Algorithm 1, line 2: s ~ rho_0 by env.reset(), once; O = {f}.  Line 4 for the first attempt:
    # its curriculum goal.
    loop = LoopState(mode="forward", obs=env.reset(seed=args.seed)[0], attempt={k: [] for k in TRANSITION})
    if not args.oracle:
        loop.obs = env.set_goal(
            draw_goal(task, goal_source, "forward", loop.obs, args.goal_draws, task_goal), "forward"
        )

    # ---- bookkeeping (skip on a first read): logs, checkpoints, signals.  A resumed run restores
    # everything handed to run.start, loop included, and goes on exactly where its checkpoint left off.
    with run_bookkeeping.Run(args, total_timesteps, EVAL_COLUMNS, env, eval_env, task.phi_f_of(init_obs)) as run:
        start = run.start(loop, agents=agents, buffers=buffers, pool=pool, goal_source=goal_source, rng=rng)

        # Algorithm 1, lines 3 and 5 in one loop over env steps: an attempt (line 5's inner loop)
        # ends at its goal or its length, then lines 12-17 run and the next attempt starts.  Two
        # departures from the paper's order: the update (line 9) runs before env.step, on the
        # transitions stored so far, and transitions enter the buffer (line 8) when their attempt
        # ends.  C-learning's relabelling needs only s', so the second one only keeps this loop
        # the same as ibc_sac_continuous.py's, where HER relabels with the attempt's later states.
        for global_step in range(start, total_timesteps):
            if run.between_steps(global_step):  # the progress line, checkpoints; a stop signal ends the loop
                break
            if global_step % args.eval_frequency == 0:
                evaluate_deployed(evaluation, loop, global_step, run)
            mode, obs = loop.mode, loop.obs
            agent, buffer = agents[mode], buffers[mode]

            # ---- line 6: act; line 9: update only the acting agent (one gradient step per env step)
            seen = view(obs, mode)
            if global_step < args.random_steps:
                action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            else:
                action = agent.act(agent_input(seen), deterministic=False)
            if global_step >= args.learning_starts and len(buffer) > 0:
                losses = agent.update(buffer.sample(args.batch_size), global_step)
                run.record_losses(mode, losses)

            next_obs, _reward, terminated, truncated, info = env.step(action)  # line 7; the reward is never used
            transition = (obs["observation"], seen["achieved_goal"], action)  # s, its goal in the classifier's view, a
            transition += (next_obs["observation"], view(next_obs, mode)["achieved_goal"])  # s', its goal
            for key, value in zip(TRANSITION, transition):
                loop.attempt[key].append(value)
            loop.obs = next_obs  # line 10: s <- s'

            # ---- attempt boundary: success or attempt length (the env never ends one itself) ---
            # success thresholds enter only here (the switching rule) and in reporting
            succeeded, attempt, n = bool(info["is_success"]), loop.attempt, len(loop.attempt["action"])
            hard_reset = truncated and not args.oracle
            if succeeded or n >= attempt_length or truncated or terminated:
                buffer.add_attempt(**attempt)  # line 8, for the whole attempt
                run.attempt(global_step + 1, mode, succeeded, n, attempt["obs"][0], next_obs["observation"])
                if mode == "forward":
                    loop.n_forward += 1
                    if args.curriculum and not args.oracle:  # the pool is read only by curriculum updates
                        pool.add(np.concatenate([attempt["obs"][:1], attempt["next_obs"]]))  # s_0 ... s_T

                if args.oracle or hard_reset:
                    # a true reset: the oracle before every attempt; reset-free runs only at the
                    # env's hard-reset horizon (EARL's occasional resets), which skips the switch
                    loop.obs, loop.mode = env.reset()[0], "forward"
                    if hard_reset and args.task_goals == "eval":  # reset() commanded a training goal
                        loop.obs = env.set_goal(task_goal(), loop.mode)
                else:
                    # Algorithm 1, lines 12-14: update T-hat by solving Eq. (hgg) once every N forward attempts
                    if args.curriculum and mode == "forward" and loop.n_forward % args.curriculum_update_frequency == 0:
                        curriculum_stats = goal_source.update(pool, value_fn)
                        run.curriculum(global_step, curriculum_stats, goal_source)
                    # Algorithm 1, lines 15-17: the switching rule; then line 4: the next curriculum goal
                    loop.mode = next_mode(mode, succeeded, "auxiliary" in agents, args.always_auxiliary)
                    goal = draw_goal(task, goal_source, loop.mode, loop.obs, args.goal_draws, task_goal)
                    loop.obs = env.set_goal(goal, loop.mode)
                loop.attempt = {k: [] for k in TRANSITION}

        if run.finish():  # the budget reached: the last checkpoint, then the final evaluation
            evaluate_deployed(evaluation, loop, total_timesteps, run)
    return run.result()


# ==== Forms that run only under a flag (skip on a first read): the textbook twin classifiers, bf16 ====
# Each computes what the code above does (the tests compare them); --no-fused-critic and --bf16 pick them.
class Classifier(nn.Module):
    """FusedClassifier's function written as two independent MLPs on [x, a] (--no-fused-critic),
    returning the logits stacked, (2, B)."""

    def __init__(self, in_dim, act_dim, hidden_dim, depth):
        super().__init__()
        self.c1 = mlp(in_dim + act_dim, hidden_dim, depth, 1)
        self.c2 = mlp(in_dim + act_dim, hidden_dim, depth, 1)
        self.apply(glorot_init)

    def forward(self, x, action):
        h = torch.cat([x, action], dim=-1)
        return torch.stack([self.c1(h).squeeze(-1), self.c2(h).squeeze(-1)])


# ---- --bf16: the networks' forwards under bfloat16 autocast -----------------------------------
def run_in_bf16(*nets):
    """Make each network's forward run under bfloat16 autocast (its matmuls in bf16: fast on CPUs
    with AMX or avx512_bf16) and return float32, so that the code around it reads as in fp32.
    Only these instances' forward changes (call it after .to(device)); parameters, state_dict
    keys and optimizers stay as they are.  ``runs_in_bf16`` tells the many-actions value pass,
    which bypasses forward, to autocast too."""
    for net in nets:
        net.forward = types.MethodType(forward_in_bf16, net)
        net.runs_in_bf16 = True


def forward_in_bf16(net, *inputs):
    with torch.autocast(device_type=next(net.parameters()).device.type, dtype=torch.bfloat16):
        out = type(net).forward(net, *inputs)
    return out.float() if isinstance(out, torch.Tensor) else tuple(o.float() for o in out)


# ==== Flag checks (bookkeeping: skip on a first read); the checks both scripts share are in run_bookkeeping.py ====
EVAL_COLUMNS = ["success_rate", "return", "deployed_policy_metric", "auxiliary_ratio", "normalized_distance"]


def check_args(args: Args) -> list:
    """Every invalid flag value or contradictory variant, as one message each."""
    errors = run_bookkeeping.check_args(args, CLearningReplayBuffer.bytes_per_transition)
    if errors:
        return errors
    if args.batch_size < 2:
        errors.append(f"--batch-size must be at least 2 (positives and random goals), got {args.batch_size}")
    if args.oracle and args.curriculum:
        errors.append("--oracle trains on the evaluation goals: it takes no --curriculum")
    return errors


def load_agent(path: str, device: str = "cpu"):
    """The trained forward agent, ready to act, and the flags it was trained with (an ``Args``).
    ``path``: a run directory (its newest checkpoint that verifies, else its --save-model file), a
    checkpoint or a --save-model file.  The agent sees observations through ``trained_view(args)``:
    its deployed policy is ``agent.act(agent_input(trained_view(args)(obs, "forward")), deterministic=True)``."""
    trained = run_bookkeeping.load_trained(path, Args)
    return forward_agent(trained, torch.device(device)), trained["run_args"]


def forward_agent(trained: dict, device) -> CLearningAgent:
    run_args = trained["run_args"]
    task = envs_reset_free.get_task(run_args.env_id)
    goal_dim = task.observation_dim if run_args.goal_space == "state" else task.goal_dim
    agent = CLearningAgent(task.observation_dim + goal_dim, task.action_dim, run_args, device)
    agent.load_weights(trained["agents"]["forward"])
    return agent


def trained_view(run_args: Args):
    """The classifier's view of an observation, as the run with these flags trained it."""
    task = envs_reset_free.get_task(run_args.env_id)
    init_obs, _, _ = target_pairs(task, run_args.num_curriculum_goals, run_args.seed)
    return goal_space_view(task, run_args.goal_space, init_obs[0])


def evaluate_trained(args: Args) -> dict:
    """--evaluate PATH: the trained run's forward policy on the evaluation env."""
    trained, device, eval_env = run_bookkeeping.open_trained(args, Args)
    view = trained_view(trained["run_args"])
    metrics, frames = evaluate(
        forward_agent(trained, device), eval_env, args.num_eval_episodes, args.capture_video, view
    )
    return run_bookkeeping.report_evaluation(trained, metrics, frames)


def main(argv=None):
    """Parse the flags and refuse bad ones (one line each, exit 2); then train, or with --evaluate
    evaluate a trained run.  A run stopped by a signal exits with 128 + the signal's number."""
    args = run_bookkeeping.parse_args(Args, argv)
    with run_bookkeeping.one_line_errors():
        if args.evaluate is not None:
            run_bookkeeping.refuse(run_bookkeeping.check_evaluate_args(args))
            return evaluate_trained(args)
        run_bookkeeping.refuse(check_args(args))
        result = train(args)
    if result["stopped_by"]:
        sys.exit(128 + result["stopped_by"])
    return result


if __name__ == "__main__":
    main()
