"""ibc_sac_continuous.py: smoke runs (of every env and variant through main() in the test process;
as a subprocess, the command line users type, CleanRL style) and unit tests of its pieces."""

import glob
import math
import os

import numpy as np
import pytest
import torch
from helpers import TINY, read_attempts, read_events, read_scalars, run_main, run_script, without_curriculum_flags

import envs_reset_free
import ibc_c_learning
import ibc_sac_continuous

SCRIPT = "ibc_sac_continuous.py"
BASE_TAGS = {
    "eval/success_rate",
    "eval/return",
    "eval/deployed_policy_metric",
    "charts/SPS",
    "charts/auxiliary_episode_ratio",
    "charts/forward_attempt_success",
    "losses/forward_qf_loss",
    "losses/forward_actor_loss",
    "losses/forward_alpha",
}
CURRICULUM_TAGS = {
    "curriculum/cost",
    "curriculum/forward_distance",
    "curriculum/auxiliary_distance",
    "curriculum/update_seconds",
}


def check_run(tmp_path, extra, curriculum=True, auxiliary=True, in_process=None):
    """A tiny run and what it logs; in_process=(monkeypatch, capsys) runs main() in this process."""
    base = without_curriculum_flags(TINY) if "--oracle" in extra else TINY
    if in_process:
        out = run_main(ibc_sac_continuous, base + extra, tmp_path, *in_process)
    else:
        res = run_script(SCRIPT, base + extra, cwd=tmp_path)
        assert res.returncode == 0, res.stderr[-3000:]
        out = res.stdout
    scalars, images, _ = read_events(tmp_path)
    missing = BASE_TAGS - set(scalars)
    assert not missing, missing
    assert [s for s, _ in scalars["eval/success_rate"]] == [0, 200, 400, 600]
    if curriculum:
        assert CURRICULUM_TAGS <= set(scalars)
        assert "curriculum/goals" in images
        assert len(scalars["curriculum/cost"]) >= 1
        assert all(np.isfinite(v) for _, v in scalars["curriculum/cost"])
    else:
        assert not CURRICULUM_TAGS & set(scalars)
    if auxiliary:
        assert any(v > 0 for _, v in scalars["charts/auxiliary_episode_ratio"]), "the auxiliary agent acted"
    if auxiliary == "updated":
        assert "losses/auxiliary_qf_loss" in scalars
    elif not auxiliary:
        assert not any(t.startswith("losses/auxiliary") for t in scalars)
        assert all(v == 0.0 for _, v in scalars["charts/auxiliary_episode_ratio"])
    assert "[eval] step       600" in out
    return out, scalars


@pytest.mark.slow
@pytest.mark.parametrize("env_id", envs_reset_free.ALL_ENV_IDS)
def test_smoke_every_env(tmp_path, env_id, monkeypatch, capsys):
    # an auxiliary buffer fills only once its first attempt ends: with 200-step door attempts
    # the auxiliary agent of a 600-step run never gets to update
    check_run(
        tmp_path,
        ["--env-id", env_id],
        auxiliary=True if envs_reset_free.TASKS[env_id].attempt_length > 100 else "updated",
        in_process=(monkeypatch, capsys),
    )


@pytest.mark.parametrize(
    "extra, curriculum, auxiliary",
    [
        (["--no-curriculum"], False, "updated"),
        (["--no-curriculum", "--no-auxiliary"], False, False),
        (["--always-auxiliary"], True, "updated"),
        (["--oracle"], True, False),
        (["--bf16", "--matching-method", "mcmf", "--value-scaling", "raw"], True, "updated"),
    ],
)
@pytest.mark.slow
def test_smoke_variants(tmp_path, extra, curriculum, auxiliary, monkeypatch, capsys):
    # the oracle is episodic: it never updates the curriculum
    check_run(
        tmp_path,
        ["--env-id", "TabletopManipulation"] + extra,
        curriculum=curriculum and "--oracle" not in extra,
        auxiliary=auxiliary,
        in_process=(monkeypatch, capsys),
    )


@pytest.mark.slow
def test_always_auxiliary_alternates(tmp_path):
    _, scalars = check_run(tmp_path, ["--env-id", "PointUMaze", "--always-auxiliary"])
    ratios = [v for _, v in scalars["charts/auxiliary_episode_ratio"]]
    assert all(abs(r - 0.5) < 0.2 for r in ratios)


@pytest.mark.slow
def test_capture_video_and_save_model(tmp_path):
    flags = TINY + [
        "--env-id",
        "PointUMaze",
        "--capture-video",
        "--save-model",
        "--total-timesteps",
        "300",
        "--eval-frequency",
        "300",
    ]  # later flags win
    res = run_script(SCRIPT, flags, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    videos = glob.glob(str(tmp_path / "videos" / "*" / "*.mp4"))
    assert len(videos) == 2 and all(os.path.getsize(v) > 1000 for v in videos)
    models = glob.glob(str(tmp_path / "runs" / "*" / "*.cleanrl_model"))
    assert len(models) == 1
    ckpt = torch.load(models[0], weights_only=True)
    assert set(ckpt) == {"forward", "auxiliary", "args"}
    assert ckpt["args"]["env_id"] == "PointUMaze"


@pytest.mark.slow
def test_help_documents_every_flag(tmp_path):
    res = run_script(SCRIPT, ["--help"], cwd=tmp_path, timeout=60)
    assert res.returncode == 0
    for flag in [
        "--critic-hidden-dim",
        "--curriculum-c",
        "--lipschitz-l",
        "--no-curriculum",
        "--no-auxiliary",
        "--always-auxiliary",
        "--oracle",
        "--curriculum-value-samples",
        "--bf16",
    ]:
        assert flag in res.stdout
    assert res.stdout.count("(default") > 30 or res.stdout.count("default:") > 30


# ---------------------------------------------------------------------------------------------
# units
# ---------------------------------------------------------------------------------------------
def marked_buffer(env, mode, attempts=((0, 7), (1, 3), (2, 11)), capacity=1000):
    """A buffer whose next achieved goals encode (attempt, t) so relabels can be traced."""
    task = env.task
    rng = np.random.default_rng(0)
    buf = ibc_sac_continuous.HERReplayBuffer(
        capacity,
        task.observation_dim,
        task.goal_dim,
        task.action_dim,
        lambda ag, g: env.compute_reward(ag, g, {"mode": mode}),
        4,
        rng,
    )
    for a, n in attempts:
        next_ag = np.zeros((n, task.goal_dim))
        next_ag[:, 0] = a
        next_ag[:, 1] = np.arange(n)
        obs = np.zeros((n, task.observation_dim))
        obs[:, 0] = a
        obs[:, 1] = np.arange(n)  # the step t inside the attempt
        goal = np.full((n, task.goal_dim), 99.0)
        buf.add_attempt(obs, next_ag - 0.01, goal, np.zeros((n, task.action_dim)), obs, next_ag)
    return buf


def split_batch(batch, task):
    """A batch as the agent reads it: (observation, next achieved goal, goal) of each row."""
    o, g = task.observation_dim, task.goal_dim
    return batch["x"][:, :o], batch["x_next"][:, o : o + g], batch["x"][:, o + g :]


@pytest.mark.parametrize("mode", envs_reset_free.MODES)
def test_her_relabelled_rewards_equal_compute_reward(mode):
    env = envs_reset_free.make_env("FetchPush")
    env.reset()
    buf = marked_buffer(env, mode)
    for _ in range(20):
        b = buf.sample(64)
        next_ag, goal = split_batch(b, env.task)[1:]
        expected = env.compute_reward(next_ag, goal, {"mode": mode})
        np.testing.assert_array_equal(b["reward"], expected.astype(np.float32))
        # the relabelled part contains successes (goal = a later achieved goal can be the next one)
        assert (b["reward"] == 0).any()


def test_her_goals_come_from_later_states_of_the_same_attempt():
    env = envs_reset_free.make_env("PointUMaze")
    buf = marked_buffer(env, "forward")
    b = buf.sample(5000)
    obs, _, goal = split_batch(b, env.task)
    n_relabel = int(round(5000 * 4 / 5))
    kept, relabelled = goal[n_relabel:], goal[:n_relabel]
    assert (kept == 99.0).all(), "a fraction 1/(k+1) keeps its commanded goal"
    attempt_of_i, t_of_i = obs[:n_relabel, 0], obs[:n_relabel, 1]
    np.testing.assert_array_equal(relabelled[:, 0], attempt_of_i)  # same attempt
    assert (relabelled[:, 1] >= t_of_i).all()  # next_ag[j], j >= t: states s_{t+1} ... s_T
    # and every later state is reachable: for t = 0 of the 11-step attempt, all of 0..10 occur
    from_start = relabelled[(attempt_of_i == 2) & (t_of_i == 0), 1]
    assert set(from_start.astype(int)) == set(range(11))


def test_her_respects_ring_buffer_wraparound():
    env = envs_reset_free.make_env("PointUMaze")
    buf = marked_buffer(env, "forward", attempts=((0, 7), (1, 6), (2, 6)), capacity=12)
    b = buf.sample(4000)
    n = int(round(4000 * 0.8))
    obs, _, goal = split_batch(b, env.task)
    np.testing.assert_array_equal(goal[:n, 0], obs[:n, 0])
    assert set(np.unique(buf.obs[:, 0])) == {1.0, 2.0}, "attempt 0 was overwritten"


class ScriptedEnv(envs_reset_free.ResetFreeGoalEnv):
    """PointUMaze whose attempt outcomes are scripted: attempt number n succeeds at its 3rd step
    iff n is in ``successes``."""

    def __init__(self, successes):
        task = envs_reset_free.TASKS["PointUMaze"]
        super().__init__(task, envs_reset_free.PointUMazeCore(), episodic=False, seed=0)
        self.successes, self.attempt_no, self.t_in_attempt = set(successes), 0, 0
        self.goals, self.pursued = [], set()  # the goals set_goal was given; every goal a step was taken towards

    def set_goal(self, goal, mode="forward"):
        self.attempt_no += 1
        self.t_in_attempt = 0
        self.goals.append((mode, tuple(goal)))
        return super().set_goal(goal, mode)

    def step(self, action):
        self.pursued.add(tuple(self.goal))
        obs, r, te, tr, info = super().step(action)
        self.t_in_attempt += 1
        success = self.attempt_no in self.successes and self.t_in_attempt == 3
        info["is_success"] = success
        return obs, 0.0 if success else -1.0, te, tr, info


def scripted_run(successes, steps, module=ibc_sac_continuous, hard_reset_horizon=None, **flags):
    """A tiny run of ``module`` on ScriptedEnv: its attempts (mode, success), run dir and env."""
    settings = dict(
        env_id="PointUMaze",
        total_timesteps=steps,
        eval_frequency=10**6,
        num_eval_episodes=1,
        critic_hidden_dim=16,
        actor_hidden_dim=16,
        batch_size=16,
        curriculum_pool_size=20,
        num_curriculum_goals=5,
        curriculum_update_frequency=2,
        learning_starts=50,
        random_steps=20,
        log_frequency=10**6,
    )
    env = ScriptedEnv(successes)
    env.hard_reset_horizon = hard_reset_horizon or env.hard_reset_horizon
    run_dir = module.train(
        module.Args(**settings | flags), env=env, eval_env=envs_reset_free.make_eval_env("PointUMaze")
    )["run_dir"]
    return [(m, s) for m, s, _ in read_attempts(run_dir)], run_dir, env


def test_switching_rule_against_a_scripted_env(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    # attempt numbers: 1 F success, 2 F success, 3 F fail, 4 A fail, 5 F fail, 6 A success, 7 F success
    attempts, run_dir, _ = scripted_run({1, 2, 6, 7}, 3 + 3 + 100 + 100 + 100 + 3 + 3)
    assert attempts == [
        ("forward", True),
        ("forward", True),
        ("forward", False),
        ("auxiliary", False),
        ("forward", False),
        ("auxiliary", True),
        ("forward", True),
    ]
    assert len(read_scalars(run_dir)["curriculum/update_seconds"]) == 2  # after forward attempts 2 and 4


def test_always_auxiliary_after_every_forward_attempt(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    attempts, _, _ = scripted_run({1, 2}, 3 + 3 + 100, always_auxiliary=True)
    assert attempts == [("forward", True), ("auxiliary", True), ("forward", False)]


@pytest.mark.parametrize("module", [ibc_sac_continuous, ibc_c_learning])
def test_task_goals_eval_trains_towards_the_evaluation_goal_only(tmp_path, monkeypatch, module):
    """Naive RL on the maze, every attempt failing, a hard reset every 150 steps: with --task-goals
    train its forward goals are the 30 waypoints along the U, with --task-goals eval only the
    evaluation goal (0, 8), also after a hard reset (where reset() commands a training goal)."""
    monkeypatch.chdir(tmp_path)
    pursued = {}
    for source in ("train", "eval"):
        flags = dict(curriculum=False, auxiliary=False, task_goals=source, run_name=f"goals-{source}")
        attempts, _, env = scripted_run(set(), 500, module, 150, learning_starts=450, random_steps=450, **flags)
        assert len(attempts) == 6  # 100 steps or to a hard reset: they end at 100, 150, 250, 300, 400, 450
        pursued[source] = env.pursued
    assert pursued["eval"] == {(0.0, 8.0)}
    assert len(pursued["train"]) > 3 and (0.0, 8.0) not in pursued["train"]  # the waypoints carry their jitter


def test_next_mode_table():
    assert ibc_sac_continuous.next_mode("forward", True, True, False) == "forward"
    assert ibc_sac_continuous.next_mode("forward", False, True, False) == "auxiliary"
    assert ibc_sac_continuous.next_mode("auxiliary", False, True, False) == "forward"
    assert ibc_sac_continuous.next_mode("auxiliary", True, True, True) == "forward"
    assert ibc_sac_continuous.next_mode("forward", True, True, True) == "auxiliary"
    assert ibc_sac_continuous.next_mode("forward", False, False, False) == "forward"


def test_curriculum_cost_hand_computed():
    task = envs_reset_free.TASKS["PointUMaze"]  # phi_f = phi_a = (x, y)

    def st(*xy):
        s = np.zeros((len(xy), 7))
        s[:, :2] = xy
        return s

    states = np.stack([st((0, 0), (3, 4)), st((1, 0), (1, 0))])  # 2 trajectories x 2 steps
    mask = np.array([[True, True], [True, False]])
    values = np.array([[-10.0, -50.0], [-20.0, 0.0]])
    target_inits = st((0, 0), (1, 1))
    target_goals = np.array([[3.0, 4.0], [0.0, 0.0]])
    c, scale = 3.0, 0.1
    cost, t_star = ibc_sac_continuous.curriculum_cost(task, states, mask, values, target_inits, target_goals, c, scale)
    # traj 0, target 0: t=0: 5 + 1 = 6; t=1: 0 + 5 = 5 -> 5 (t*=1); init term |(0,0)-(0,0)| = 0
    # traj 0, target 1: t=0: 0 + 1 = 1; t=1: 5 + 5 = 10 -> 1 (t*=0); init term |(0,0)-(1,1)| = sqrt 2
    # traj 1, target 0: only t=0: |(1,0)-(3,4)| = sqrt 20, + 2 ; init term |(1,0)-(0,0)| = 1
    # traj 1, target 1: t=0: 1 + 2 = 3; init term |(1,0)-(1,1)| = 1
    expected = np.array([[5.0, 1.0 + 3 * math.sqrt(2)], [math.sqrt(20) + 2 + 3.0, 3.0 + 3.0]])
    np.testing.assert_allclose(cost, expected)
    np.testing.assert_array_equal(t_star, [[1, 0], [0, 0]])


def make_curriculum(task_id="PointUMaze", k=5, seed=0):
    task = envs_reset_free.TASKS[task_id]
    args = ibc_sac_continuous.Args(env_id=task_id, num_curriculum_goals=k)
    obs, goals = envs_reset_free.sample_initial_observations(task_id, k, seed=seed)
    rng = np.random.default_rng(seed)
    tg = task.target_goal_sample(k, seed) if task.target_goals else goals
    cur = ibc_sac_continuous.BidirectionalCurriculum(task, args, obs, tg, 10.0, rng)
    return task, cur


def random_pool(task, n, rng, length=6):
    pool = ibc_sac_continuous.TrajectoryPool(100, task)
    while len(pool) < n:
        s = np.zeros((length, task.observation_dim))
        s[:, :2] = rng.uniform(-2, 10, 2) + np.cumsum(rng.normal(size=(length, 2)), axis=0)
        pool.add(s)
    return pool


def match(task, cur, pool, value_fn):
    """The matching the curriculum's update runs, called directly: (chosen trajectories, t*)."""
    states, mask = pool.padded()
    chosen, t_star, _, _ = ibc_sac_continuous.match_curriculum(
        task,
        states,
        mask,
        value_fn,
        cur.target_inits,
        cur.target_goals,
        cur.args.curriculum_c,
        cur.value_scale,
        -1.0 / (1.0 - cur.args.gamma),
    )
    return chosen, t_star


def test_one_state_per_trajectory_in_the_chosen_goals():
    task, cur = make_curriculum(k=5)
    rng = np.random.default_rng(1)
    pool = random_pool(task, 12, rng)
    value = {}

    def value_fn(s0, states, mask):  # random, but the same for a state however often it is asked
        return np.array([value.setdefault(s.tobytes(), -rng.uniform(0, 100)) for s in states[mask]])

    chosen, t = match(task, cur, pool, value_fn)
    out = cur.update(pool, value_fn)
    assert len(set(chosen.tolist())) == 5, "distinct trajectories"
    trajs = list(pool.trajectories)
    for j in range(5):
        np.testing.assert_array_equal(cur.forward_goals[j], task.phi_f_of(trajs[chosen[j]][t[j]]))
        np.testing.assert_array_equal(cur.auxiliary_goals[j], task.phi_a_of(trajs[chosen[j]][0]))
    assert np.isfinite(out["cost"]) and out["forward_distance"] >= 0


def test_small_pool_is_repeated_only_as_needed():
    task, cur = make_curriculum(k=5)
    rng = np.random.default_rng(2)
    pool = random_pool(task, 2, rng)
    chosen, _ = match(task, cur, pool, lambda s0, states, mask: np.zeros(mask.sum()))
    counts = np.bincount(chosen, minlength=2)
    assert counts.max() <= math.ceil(5 / 2)


def test_value_fn_is_one_batched_pass_and_clipped():
    task = envs_reset_free.TASKS["FetchReach"]
    args = ibc_sac_continuous.Args(critic_hidden_dim=16, actor_hidden_dim=16)
    agent = ibc_sac_continuous.SACAgent(
        task.observation_dim + 2 * task.goal_dim, task.action_dim, args, torch.device("cpu")
    )
    calls = []
    orig = agent.actor.forward
    agent.actor.forward = lambda x: (calls.append(x.shape[0]), orig(x))[1]
    fn = ibc_sac_continuous.make_value_fn(agent, task, num_samples=3, gamma=0.99, chunk=256)
    states = np.random.default_rng(0).normal(size=(40, 9, task.observation_dim))
    mask = np.ones((40, 9), bool)
    mask[:, 7:] = False
    v = fn(states[:, 0], states, mask)
    assert v.shape == (40 * 7,) and calls == [256, 24]  # the actor runs once per state, in chunks of 256
    assert (v <= 0).all() and (v >= -100).all()


def test_sac_update_changes_parameters_and_follows_the_temperature_rule():
    args = ibc_sac_continuous.Args(critic_hidden_dim=16, actor_hidden_dim=16, init_temperature=0.5, temperature_lr=1e-2)
    agent = ibc_sac_continuous.SACAgent(8, 2, args, torch.device("cpu"))
    rng = np.random.default_rng(0)
    batch = {
        "x": rng.normal(size=(32, 8)).astype(np.float32),
        "action": rng.uniform(-1, 1, (32, 2)).astype(np.float32),
        "reward": -np.ones(32, np.float32),
        "x_next": rng.normal(size=(32, 8)).astype(np.float32),
    }
    before = [p.clone() for p in agent.critic.parameters()]
    target_before = [p.clone() for p in agent.critic_target.parameters()]
    losses = agent.update(batch, global_step=1)  # odd step: actor forced on the first call only
    assert "actor_loss" in losses
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.critic.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(target_before, agent.critic_target.parameters()))
    losses = agent.update(batch, global_step=3)
    assert "actor_loss" not in losses
    alpha = agent.alpha
    losses = agent.update(batch, global_step=4)
    entropy_gap = float(losses["entropy"]) - agent.target_entropy
    assert agent.alpha == pytest.approx(np.clip(alpha - 1e-2 * entropy_gap, 1e-3, 0.5))
    assert agent.alpha <= 0.5


def test_fused_critic_matches_two_separate_heads():
    critic = ibc_sac_continuous.FusedCritic(6, 2, 8, 16, 2)
    x, a = torch.randn(5, 6), torch.randn(5, 2)
    q = critic(x, a)
    h = torch.cat([critic.trunk(x), a], -1)
    for e in range(2):
        z = h
        for i, layer in enumerate(critic.heads):
            z = z @ layer.weight[e] + layer.bias[e]
            if i < len(critic.heads) - 1:
                z = torch.relu(z)
        torch.testing.assert_close(q[e], z.squeeze(-1))
    assert not torch.allclose(q[0], q[1]), "independent heads"


def test_critic_many_actions_matches_per_action_calls():
    critic = ibc_sac_continuous.Critic(6, 2, 8, 16, 3)
    x, acts = torch.randn(5, 6), torch.rand(4, 5, 2) * 2 - 1
    torch.testing.assert_close(
        ibc_sac_continuous.q_values_for_many_actions(critic, x, acts),
        torch.stack([critic(x, acts[m]) for m in range(4)], 1),
    )


@pytest.mark.parametrize("script", [ibc_sac_continuous, ibc_c_learning], ids=["sac", "c_learning"])
def test_without_the_curriculum_the_auxiliary_goals_are_where_the_resets_put_the_hand(script):
    """IBC w/o bidirectional's auxiliary goals are phi_a of the reset observations themselves: on the
    door T*'s noise would put many of them beyond the hand's y range, which the hand starts at the end
    of, so the auxiliary agent could not bring the hand back there."""
    task = envs_reset_free.get_task("SawyerDoor")
    init_obs, _, _ = script.target_pairs(task, 50, seed=1)
    goals = script.TaskGoals(task, lambda: None, init_obs, np.random.default_rng(0))
    drawn = np.array([goals.sample("auxiliary") for _ in range(100)])
    starts = task.phi_a_of(init_obs)
    assert all(np.isclose(starts, g).all(axis=1).any() for g in drawn)  # each one a reset's hand position
    y_low = envs_reset_free._DOOR_HAND_BOX[1][0]
    noisy = task.phi_a_of(task.noisy_initial_states(init_obs, np.random.default_rng(1)))
    assert (noisy[:, 1] < y_low).sum() >= 10 and (drawn[:, 1] >= y_low).all()
