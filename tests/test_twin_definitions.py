"""The two training scripts repeat the paper's shared pieces on purpose (CleanRL style: each file
stands alone).  This test keeps the twins identical, so a fix to one cannot silently miss the
other."""

import ast
import difflib
import os

from helpers import ROOT

TWINS = [
    "TrajectoryPool",
    "goal_distances",
    "initial_state_distances",
    "values_at_every_state",
    "pool_values",
    "value_bias_scale",
    "curriculum_cost",
    "match_curriculum",
    "BidirectionalCurriculum",
    "target_pairs",
    "TaskGoals",
    "draw_goal",
    "next_mode",
    "LoopState",
    "evaluate_deployed",
    "make_envs",
    "mlp",
    "EnsembleLinear",
    "run_in_bf16",
    "forward_in_bf16",
    "main",
]


def definitions(script):
    src = open(os.path.join(ROOT, script)).read()
    tree = ast.parse(src)
    out = {n.name: ast.get_source_segment(src, n) for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    out.update(
        {
            t.id: ast.get_source_segment(src, n)
            for n in tree.body
            if isinstance(n, ast.Assign)
            for t in n.targets
            if isinstance(t, ast.Name)
        }
    )
    return out


def test_shared_definitions_are_identical_in_both_scripts():
    sac, c = definitions("ibc_sac_continuous.py"), definitions("ibc_c_learning.py")
    for name in TWINS:
        assert name in sac and name in c, name
        assert sac[name] == c[name], f"{name} differs between ibc_sac_continuous.py and ibc_c_learning.py"


def train_lines(script):
    """The non-blank lines of a script's train(), stripped of their indentation."""
    return [line.strip() for line in definitions(script)["train"].splitlines() if line.strip()]


# Where the two training loops differ, and only there: the agents and their buffers (C-learning
# stores no reward and relabels with next states, so no compute_reward and no HER), the
# classifier's goal space (``view``: full states or the task's goals), and the normalised
# distance that C-learning's evaluation reports too.  A change to one loop that is not made to
# the other fails here; if it is meant, add its lines below.
SAC_ONLY_TRAIN_LINES = [
    "# ---- Algorithm 1, line 1 (input): the two agents, each with its own HER buffer -------------",
    "in_dim, act_dim = task.observation_dim + 2 * task.goal_dim, task.action_dim",
    "agents = {m: SACAgent(in_dim, act_dim, args, device) for m in modes}",
    "dims = (task.observation_dim, task.goal_dim, act_dim)",
    'reward_fns = {m: (lambda ag, g, m=m: env.compute_reward(ag, g, {"mode": m})) for m in modes}  # r(s\', g) for HER',
    "buffers = {m: HERReplayBuffer(args.buffer_size, *dims, reward_fns[m], args.her_future_k, rng) for m in modes}",
    'value_fn = make_value_fn(agents["forward"], task, args.curriculum_value_samples, args.gamma)',
    'evaluation = partial(evaluate, agents["forward"], eval_env, args.num_eval_episodes, args.capture_video)',
    "# ends, so that HER can relabel them with the attempt's later states.",
    "action = agent.act(agent_input(obs), deterministic=False)",
    "next_obs, reward, terminated, truncated, info = env.step(action)  # line 7: s', r",
    'transition = (obs["observation"], obs["achieved_goal"], obs["desired_goal"], action)  # s, phi(s), g, a',
    'transition += (next_obs["observation"], next_obs["achieved_goal"])  # s\', phi(s\')',
]
C_LEARNING_ONLY_TRAIN_LINES = [
    "# ---- Algorithm 1, line 1 (input): the two agents, each with its own replay buffer (no rewards stored)",
    'goal_dim = task.observation_dim if args.goal_space == "state" else task.goal_dim  # the classifier\'s goals',
    "in_dim, act_dim = task.observation_dim + goal_dim, task.action_dim",
    "agents = {m: CLearningAgent(in_dim, act_dim, args, device) for m in modes}",
    "dims = (task.observation_dim, goal_dim, act_dim)",
    "buffers = {m: CLearningReplayBuffer(args.buffer_size, *dims, args.relabel_next_prob, rng) for m in modes}",
    "view = goal_space_view(task, args.goal_space, init_obs[0])",
    'goal_of = (lambda states: states) if args.goal_space == "state" else task.phi_f_of  # what the classifier reads',
    'value_fn = make_value_fn(agents["forward"], task, args.curriculum_value_samples, args.gamma, goal_of)',
    'evaluation = partial(evaluate, agents["forward"], eval_env, args.num_eval_episodes, args.capture_video, view)',
    "# ends.  C-learning's relabelling needs only s', so the second one only keeps this loop",
    "# the same as ibc_sac_continuous.py's, where HER relabels with the attempt's later states.",
    "seen = view(obs, mode)",
    "action = agent.act(agent_input(seen), deterministic=False)",
    "next_obs, _reward, terminated, truncated, info = env.step(action)  # line 7; the reward is never used",
    'transition = (obs["observation"], seen["achieved_goal"], action)  # s, its goal in the classifier\'s view, a',
    'transition += (next_obs["observation"], view(next_obs, mode)["achieved_goal"])  # s\', its goal',
    "# success thresholds enter only here (the switching rule) and in reporting",
]


def test_the_two_training_loops_differ_only_where_their_agents_do():
    sac, c = train_lines("ibc_sac_continuous.py"), train_lines("ibc_c_learning.py")
    diff = list(difflib.ndiff(sac, c))
    assert [line[2:] for line in diff if line.startswith("- ")] == SAC_ONLY_TRAIN_LINES
    assert [line[2:] for line in diff if line.startswith("+ ")] == C_LEARNING_ONLY_TRAIN_LINES
