"""The curriculum's value pass runs only where it can change the matching: the chosen
(trajectory, t*) pairs and the total cost equal those of the full pass."""

import numpy as np
import pytest

import envs_reset_free
import ibc_c_learning
import ibc_sac_continuous
import run_bookkeeping


def deterministic_value_fn(task, calls):
    """V(s_0, phi_f(s_t)) without sampling noise, in [-1/(1-gamma), 0]; counts the states valued."""

    def value_fn(s0, states, mask):
        i, t = np.nonzero(mask)
        calls.append(len(i))
        g0, g = task.phi_f_of(s0[i]), task.phi_f_of(states[i, t])
        return -np.clip(25.0 * np.linalg.norm(g - g0, axis=1) + 7.0 * np.sin(g[:, 0] * 3.0 + i), 0.0, 100.0)

    return value_fn


def pruned_and_full(module, task, args, obs, targets, max_distance, trajectories, value_fn):
    """One matching with the pruned value pass, one with the full pass, on the same pool:
    [(chosen trajectories, t*, total cost, valued fraction)] for each."""
    pool = module.TrajectoryPool(1000, task)
    pool.trajectories.extend(trajectories)
    states, mask = pool.padded()
    target_inits = task.noisy_initial_states(obs, np.random.default_rng(0))
    scale = module.value_bias_scale(args.value_scaling, args.gamma, args.lipschitz_l, max_distance)
    return [
        module.match_curriculum(
            task,
            states,
            mask,
            value_fn,
            target_inits,
            targets,
            args.curriculum_c,
            scale,
            -1.0 / (1.0 - args.gamma),
            exhaustive=exhaustive,
        )
        for exhaustive in (False, True)
    ]


def pool_with_repeats(task, rng, n=60, length=30):
    """Trajectories that often stand still (repeated goals) and wander far from the targets."""
    pool = []
    for k in range(n):
        s = np.zeros((length, task.observation_dim))
        steps = rng.normal(scale=0.6, size=(length, 2)) * (rng.random((length, 1)) < 0.4)  # 60 % of steps stand still
        s[:, :2] = rng.uniform(-2, 10, 2) + np.cumsum(steps, axis=0) + (30.0 if k % 4 == 0 else 0.0)
        pool.append(s[: rng.integers(5, length + 1)])
    return pool


@pytest.mark.parametrize("module", [ibc_sac_continuous, ibc_c_learning])
@pytest.mark.parametrize("scaling", ["normalized", "raw"])
def test_pruned_value_pass_gives_the_same_matching(module, scaling):
    task = envs_reset_free.TASKS["PointUMaze"]
    k = 10
    args = module.Args(env_id="PointUMaze", num_curriculum_goals=k, value_scaling=scaling)
    obs, _ = envs_reset_free.sample_initial_observations("PointUMaze", k, seed=0)
    targets = task.target_goal_set(0)[np.arange(k) % 30]
    trajectories = pool_with_repeats(task, np.random.default_rng(5))
    calls = []
    (chosen_p, t_p, cost_p, fraction_p), (chosen_f, t_f, cost_f, _) = pruned_and_full(
        module, task, args, obs, targets, 11.3, trajectories, deterministic_value_fn(task, calls)
    )
    n_p, n_f = sum(calls[:-1]), calls[-1]  # the full pass is the last call; the pruned pass made the others
    np.testing.assert_array_equal(chosen_p, chosen_f)
    np.testing.assert_array_equal(t_p, t_f)
    assert cost_p == cost_f
    assert n_p < 0.5 * n_f, (n_p, n_f)  # repeats, far states and hopeless trajectories were skipped
    assert fraction_p == pytest.approx(n_p / sum(len(s) for s in trajectories))


def test_ties_and_clipped_values_keep_the_full_pass_argmin():
    """Values clipped at 0 and goals that repeat after a move (ties in the distance) are where a
    careless bound would pick another t* than the full pass."""
    task = envs_reset_free.TASKS["PointUMaze"]
    k = 4
    args = ibc_sac_continuous.Args(env_id="PointUMaze", num_curriculum_goals=k)
    obs, _ = envs_reset_free.sample_initial_observations("PointUMaze", k, seed=0)
    targets = np.array([[0.0, 0.0], [4.0, 0.0], [8.0, 0.0], [8.0, 8.0]])
    base = np.zeros((12, task.observation_dim))
    base[:, :2] = [[0, 0], [1, 0], [1, 0], [2, 0], [1, 0], [1, 0], [3, 0], [4, 0], [3, 0], [4, 0], [4, 0], [5, 0]]
    trajs = [base + [i * 0.5, 0, 0, 0, 0, 0] for i in range(6)]
    zero = lambda s0, states, m: np.zeros(m.sum())  # noqa: E731 -- every value clipped at 0
    (chosen_p, t_p, cost_p, _), (chosen_f, t_f, cost_f, _) = pruned_and_full(
        ibc_sac_continuous, task, args, obs, targets, 11.3, trajs, zero
    )
    np.testing.assert_array_equal(chosen_p, chosen_f)
    np.testing.assert_array_equal(t_p, t_f)
    assert cost_p == cost_f


def test_a_value_function_that_reads_the_whole_state_is_grouped_on_it():
    """C-learning's --goal-space state value reads all of s_t: a block that stands still while
    the gripper moves must not share one value (the grouping follows value_fn.goal_of)."""
    task = envs_reset_free.TASKS["FetchPush"]
    k = 5
    args = ibc_c_learning.Args(env_id="FetchPush", num_curriculum_goals=k, curriculum=True)
    obs, goals = envs_reset_free.sample_initial_observations("FetchPush", k, seed=0)
    rng = np.random.default_rng(3)
    trajs = []
    for _ in range(12):
        s = np.repeat(obs[:1], 20, axis=0).copy()
        s[:, 0:3] += np.cumsum(rng.normal(scale=0.02, size=(20, 3)), axis=0)  # the gripper moves
        s[10:, 3:6] += rng.normal(scale=0.05, size=3)  # the block jumps once, else stands still
        trajs.append(s)

    def value_fn(s0, states, mask):  # depends on the gripper too
        i, t = np.nonzero(mask)
        return -np.clip(300.0 * np.linalg.norm(states[i, t, 0:3] - s0[i, 0:3], axis=1), 0, 100)

    value_fn.goal_of = lambda states: states
    (_, t_p, cost_p, _), (_, t_f, cost_f, _) = pruned_and_full(
        ibc_c_learning, task, args, obs, goals, 0.3, trajs, value_fn
    )
    np.testing.assert_array_equal(t_p, t_f)
    assert cost_p == cost_f


def test_a_non_finite_value_is_never_hidden():
    task = envs_reset_free.TASKS["PointUMaze"]
    states = np.zeros((2, 3, task.observation_dim))
    states[:, :, 0] = [[0, 1, 2], [3, 4, 5]]
    mask = np.ones((2, 3), dtype=bool)
    dist = np.ones((2, 3, 1))
    with pytest.raises(run_bookkeeping.Diverged):
        ibc_sac_continuous.pool_values(
            task, states, mask, lambda s0, st, m: np.full(m.sum(), np.nan), dist, np.zeros((2, 1)), 0.1, -100.0
        )


def test_a_trajectory_no_target_can_use_is_never_valued():
    """Target j's match is one of its K cheapest trajectories: trajectories far from every
    target are never valued, even though each has a closest state to every target."""
    task = envs_reset_free.TASKS["PointUMaze"]
    k = 5
    args = ibc_sac_continuous.Args(env_id="PointUMaze", num_curriculum_goals=k)
    obs, _ = envs_reset_free.sample_initial_observations("PointUMaze", k, seed=0)
    targets = task.target_goal_set(0)[:k]
    rng = np.random.default_rng(7)
    trajs = []
    for i in range(80):
        s = np.zeros((15, task.observation_dim))
        s[:, :2] = (
            rng.uniform(-2, 10, 2) + np.cumsum(rng.normal(scale=0.3, size=(15, 2)), axis=0) + (40.0 if i % 2 else 0.0)
        )
        trajs.append(s)
    valued_rows = []
    inner = deterministic_value_fn(task, [])

    def value_fn(s0, states, mask):
        valued_rows.extend(np.nonzero(mask)[0].tolist())
        return inner(s0, states, mask)

    (chosen_p, t_p, cost_p, _), (chosen_f, t_f, cost_f, _) = pruned_and_full(
        ibc_sac_continuous, task, args, obs, targets, 11.3, trajs, value_fn
    )
    n_pruned_pass = len(valued_rows) - 80 * 15  # the full pass came last and valued every state
    assert not any(row % 2 for row in valued_rows[:n_pruned_pass]), "a far-away trajectory was valued"
    np.testing.assert_array_equal(chosen_p, chosen_f)
    np.testing.assert_array_equal(t_p, t_f)
    assert cost_p == cost_f


@pytest.mark.parametrize("seed", range(12))
def test_pruned_matching_equals_the_full_one_on_random_pools(seed):
    """Pools smaller and larger than K, short and long trajectories, both scalings."""
    rng = np.random.default_rng(100 + seed)
    task = envs_reset_free.TASKS["PointUMaze"]
    k = int(rng.integers(2, 12))
    args = ibc_sac_continuous.Args(
        env_id="PointUMaze", num_curriculum_goals=k, value_scaling=["normalized", "raw"][seed % 2]
    )
    obs, _ = envs_reset_free.sample_initial_observations("PointUMaze", k, seed=seed)
    targets = task.target_goal_set(seed)[rng.integers(0, 30, k)]
    trajs = pool_with_repeats(task, rng, n=int(rng.integers(1, 50)), length=int(rng.integers(2, 40)))
    (chosen_p, t_p, cost_p, _), (chosen_f, t_f, cost_f, _) = pruned_and_full(
        ibc_sac_continuous, task, args, obs, targets, 11.3, trajs, deterministic_value_fn(task, [])
    )
    np.testing.assert_array_equal(chosen_p, chosen_f)
    np.testing.assert_array_equal(t_p, t_f)
    assert cost_p == cost_f
