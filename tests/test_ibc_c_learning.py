"""ibc_c_learning.py: smoke runs on every env (with and without the curriculum, through main() in
the test process) and units."""

import math

import numpy as np
import pytest
import torch
from helpers import TINY, read_events, read_scalars, run_main, run_script

import envs_reset_free
import ibc_c_learning
import ibc_sac_continuous

SHORT = TINY + ["--total-timesteps", "400"]  # later flags win
TAGS = {
    "eval/success_rate",
    "eval/normalized_distance",
    "eval/return",
    "eval/deployed_policy_metric",
    "charts/SPS",
    "charts/auxiliary_episode_ratio",
    "charts/forward_attempt_success",
    "losses/forward_critic_loss",
    "losses/forward_actor_loss",
}
CURRICULUM_TAGS = {
    "curriculum/cost",
    "curriculum/forward_distance",
    "curriculum/auxiliary_distance",
    "curriculum/update_seconds",
}


@pytest.mark.slow
@pytest.mark.parametrize("curriculum", [False, True])
@pytest.mark.parametrize("env_id", envs_reset_free.ALL_ENV_IDS)
def test_smoke_every_env(tmp_path, env_id, curriculum, monkeypatch, capsys):
    # 200-step door attempts: the forward buffer fills at step 200, its next attempt starts at 400
    long_attempts = envs_reset_free.TASKS[env_id].attempt_length > 100
    flags = (TINY if long_attempts else SHORT) + ["--env-id", env_id] + (["--curriculum"] if curriculum else [])
    run_main(ibc_c_learning, flags, tmp_path, monkeypatch, capsys)
    scalars, images, _ = read_events(tmp_path)
    assert TAGS <= set(scalars), TAGS - set(scalars)
    assert [s for s, _ in scalars["eval/success_rate"]] == ([0, 200, 400, 600] if long_attempts else [0, 200, 400])
    assert all(v >= 0 for _, v in scalars["eval/normalized_distance"])
    if curriculum:
        assert CURRICULUM_TAGS <= set(scalars) and "curriculum/goals" in images
    else:
        assert not CURRICULUM_TAGS & set(scalars)


@pytest.mark.slow
def test_the_command_line_trains(tmp_path):
    # the smoke runs above call main() in the test process; this one is `python ibc_c_learning.py`
    flags = SHORT + ["--env-id", "PointUMaze", "--curriculum"]
    res = run_script("ibc_c_learning.py", flags, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "[eval] step       400" in res.stdout and "done: runs/" in res.stdout
    scalars, images, _ = read_events(tmp_path)
    assert TAGS | CURRICULUM_TAGS <= set(scalars) and "curriculum/goals" in images


def test_critic_loss_equals_the_formula_on_a_hand_computed_batch():
    gamma, w_max, n_next = 0.9, 5.0, 2
    logits = torch.tensor([[0.5, -1.0, 2.0, -0.3, 0.1], [0.2, 0.4, -2.0, 1.5, -0.7]])
    target = torch.tensor([[1.0, 0.0, 3.0, -1.0, 0.3], [0.5, 2.0, 2.5, -2.0, 0.6]])
    loss, w = ibc_c_learning.c_learning_critic_loss(logits, target, n_next, gamma, w_max)

    sig = lambda z: 1.0 / (1.0 + math.exp(-z))  # noqa: E731
    total = 0.0
    ws = []
    for i in range(5):
        wi = min(math.exp(min(target[0, i].item(), target[1, i].item())), w_max)
        ws.append(wi)
        for k in range(2):
            c = sig(logits[k, i].item())
            if i < n_next:  # next-state positive, weight (1 - gamma)
                total += (1 - gamma) * -math.log(c)
            else:  # random goal: -(gamma w log C + log(1 - C))
                total += -(gamma * wi * math.log(c) + math.log(1 - c))
    expected = 0.5 * total / 5
    assert loss.item() == pytest.approx(expected, rel=1e-5)
    np.testing.assert_allclose(w.numpy(), ws, rtol=1e-6)
    assert ws[2] == w_max, "clipped"


def test_buffer_split_next_positives_and_replay_marginal_negatives():
    rng = np.random.default_rng(0)
    buf = ibc_c_learning.CLearningReplayBuffer(100, 3, 2, 1, 0.5, rng)
    obs = np.arange(30, dtype=float).reshape(10, 3)
    ag = obs[:, :2] + 0.5
    buf.add_attempt(obs, ag, np.zeros((10, 1)), obs + 100, ag + 100)
    b = buf.sample(16)
    assert b["n_next"] == 8
    i = (b["x"][:, 0] // 3).astype(int)  # the row each sample came from: obs[i, 0] = 3 i
    goal = b["x"][:, 3:]
    np.testing.assert_array_equal(goal[:8], buf.next_ag[i[:8]])
    # random goals are achieved goals of the batch's own random rows, shuffled
    assert sorted(map(tuple, goal[8:])) == sorted(map(tuple, buf.ag[i[8:]]))
    np.testing.assert_array_equal(b["x_next"][:, 3:], goal)
    np.testing.assert_array_equal(b["x_next"][:, :3], buf.next_obs[i])


class CorruptRewardEnv(envs_reset_free.ResetFreeGoalEnv):
    """PointUMaze whose rewards -- from step() and from compute_reward() -- are garbage."""

    def __init__(self):
        super().__init__(envs_reset_free.TASKS["PointUMaze"], envs_reset_free.PointUMazeCore(), episodic=False, seed=0)
        self.garbage = np.random.default_rng(123)

    def step(self, action):
        obs, r, te, tr, info = super().step(action)
        return obs, float(self.garbage.normal() * 50), te, tr, info

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        return self.garbage.normal(size=np.shape(achieved_goal)[:-1]) * 50


def final_losses(module, env, tmp_path, **kw):
    args = module.Args(
        env_id="PointUMaze",
        total_timesteps=260,
        eval_frequency=10**6,
        num_eval_episodes=1,
        critic_hidden_dim=16,
        actor_hidden_dim=16,
        batch_size=16,
        learning_starts=60,
        random_steps=30,
        log_frequency=260,
        seed=3,
        **kw,
    )
    torch.manual_seed(0)
    run_dir = module.train(args, env=env, eval_env=envs_reset_free.make_eval_env("PointUMaze"))["run_dir"]
    return {tag: values[-1][1] for tag, values in read_scalars(run_dir).items() if tag.startswith("losses/")}


@pytest.mark.parametrize("goal_space", ["state", "task"])
def test_learner_never_reads_the_reward(tmp_path, monkeypatch, goal_space):
    monkeypatch.chdir(tmp_path)
    clean = final_losses(
        ibc_c_learning, envs_reset_free.make_env("PointUMaze", seed=0), tmp_path, goal_space=goal_space
    )
    corrupt = final_losses(ibc_c_learning, CorruptRewardEnv(), tmp_path, goal_space=goal_space)
    assert "losses/forward_critic_loss" in clean and clean == corrupt
    # control: the SAC learner does read rewards, and the same corruption changes its losses
    clean_sac = final_losses(ibc_sac_continuous, envs_reset_free.make_env("PointUMaze", seed=0), tmp_path)
    corrupt_sac = final_losses(ibc_sac_continuous, CorruptRewardEnv(), tmp_path)
    assert clean_sac["losses/forward_qf_loss"] != corrupt_sac["losses/forward_qf_loss"]


class ScriptedAgent:
    """Moves the tabletop hand +x for ``n`` steps without grasping, then stands still."""

    def __init__(self, n):
        self.n, self.t = n, 0

    def act(self, x, deterministic):
        self.t += 1
        return np.array([1.0 if self.t <= self.n else 0.0, 0.0, -1.0])


def test_normalized_distance_on_a_scripted_episode():
    env = envs_reset_free.make_eval_env("TabletopManipulation", seed=0)
    probe = envs_reset_free.make_eval_env("TabletopManipulation", seed=0)
    obs0, _ = probe.reset()  # same seed: the same goal the evaluation will draw
    d0 = np.linalg.norm(obs0["achieved_goal"] - obs0["desired_goal"])
    metrics, _ = ibc_c_learning.evaluate(ScriptedAgent(5), env, 1)
    success, ret, dist = metrics["success_rate"], metrics["return"], metrics["normalized_distance"]
    assert not success and ret == -200.0
    # hand moved 5 x 0.2 = 1.0 along x; mug untouched
    assert dist == pytest.approx(math.sqrt(1.0 + d0**2) / d0, rel=1e-12)
    env = envs_reset_free.make_eval_env("TabletopManipulation", seed=0)
    assert ibc_c_learning.evaluate(ScriptedAgent(0), env, 3)[0]["normalized_distance"] == pytest.approx(1.0)


def test_value_proxy_range_and_monotonicity():
    task = envs_reset_free.TASKS["FetchReach"]
    args = ibc_c_learning.Args(critic_hidden_dim=16, actor_hidden_dim=16)
    agent = ibc_c_learning.CLearningAgent(
        task.observation_dim + task.goal_dim, task.action_dim, args, torch.device("cpu")
    )
    fn = ibc_c_learning.make_value_fn(agent, task, num_samples=4, gamma=0.99, goal_of=task.phi_f_of)
    states = np.random.default_rng(0).normal(size=(10, 5, task.observation_dim))
    v = fn(states[:, 0], states, np.ones((10, 5), bool))
    assert v.shape == (50,) and (v <= 0).all() and (v >= -100).all()
    # a classifier that is sure (huge logits) gives V -> 0, an unsure one V -> -1/(1-gamma)
    with torch.no_grad():
        agent.critic.layers[-1].bias.fill_(50.0)
    assert np.allclose(fn(states[:, 0], states, np.ones((10, 5), bool)), 0.0, atol=1e-6)
    with torch.no_grad():
        agent.critic.layers[-1].bias.fill_(-50.0)
    assert np.allclose(fn(states[:, 0], states, np.ones((10, 5), bool)), -100.0, atol=1e-4)


def test_classifier_many_actions_matches_per_action_calls():
    clf = ibc_c_learning.Classifier(7, 3, 16, 2)
    x, acts = torch.randn(5, 7), torch.rand(4, 5, 3) * 2 - 1
    torch.testing.assert_close(
        ibc_c_learning.logits_for_many_actions(clf, x, acts), torch.stack([clf(x, acts[m]) for m in range(4)], 1)
    )


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["FetchReach", "TabletopManipulation"])
def test_smoke_task_goal_space(tmp_path, env_id, monkeypatch, capsys):
    flags = SHORT + ["--env-id", env_id, "--goal-space", "task", "--curriculum"]
    run_main(ibc_c_learning, flags, tmp_path, monkeypatch, capsys)
    scalars, _, _ = read_events(tmp_path)
    assert TAGS <= set(scalars)


def test_state_goal_space_lifts_goals_to_the_evaluation_goal_states():
    """In 'state' the classifier sees whole observations; the eval goal becomes EARL's goal state."""
    door = envs_reset_free.TASKS["SawyerDoor"]
    env = envs_reset_free.make_eval_env("SawyerDoor", seed=0)
    obs, _ = env.reset()
    view = ibc_c_learning.goal_space_view(door, "state", obs["observation"])
    seen = view(obs, "forward")
    np.testing.assert_allclose(
        seen["desired_goal"], [0.29072163, 0.74286009, 0.10003595, 1.0, 0.29072163, 0.74286009, 0.10003595]
    )
    np.testing.assert_array_equal(seen["achieved_goal"], obs["observation"])
    table = envs_reset_free.TASKS["TabletopManipulation"]
    g = np.array([0.0, 0.0, -2.5, 1.0])
    np.testing.assert_array_equal(table.goal_state(g, "forward", np.zeros(6)), [0, 0, -2.5, 1.0, -1, -1])
    # auxiliary: the reference state with the agent at the goal; phi of a lifted goal is the goal
    for env_id, task in envs_reset_free.TASKS.items():
        ref = envs_reset_free.sample_initial_observations(env_id, 1, seed=0)[0][0]
        for mode in envs_reset_free.MODES:
            goal = task.phi(ref, mode) + 0.01 * (
                np.arange(task.goal_dim) < len(task.phi_f if mode == "forward" else task.phi_a)
            )
            lifted = task.goal_state(goal, mode, ref)
            assert lifted.shape == (task.observation_dim,)
            np.testing.assert_allclose(task.phi(lifted, mode), goal, err_msg=f"{env_id} {mode}")
    assert ibc_c_learning.goal_space_view(door, "task", None)(obs, "forward") is obs
