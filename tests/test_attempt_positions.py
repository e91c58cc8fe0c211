"""attempts.csv says where every attempt started and ended in the forward goal space, and how far
its start lay from rho_0: in a reset-free stream each attempt starts where the one before ended."""

import csv

import numpy as np
import pytest
from helpers import TINY_KW

import envs_reset_free
import ibc_c_learning
import ibc_sac_continuous


@pytest.mark.parametrize(
    "module,env_id,flags",
    [
        (ibc_sac_continuous, "FetchPush", {}),
        (ibc_sac_continuous, "PointUMaze", {"auxiliary": False}),  # the ibc-no-auxiliary variant
        (ibc_c_learning, "FetchReach", {}),
    ],
)
def test_each_attempt_starts_where_the_last_ended_and_its_distance_to_rho0_is_the_nearest(
    tmp_path, monkeypatch, module, env_id, flags
):
    monkeypatch.chdir(tmp_path)
    args = module.Args(run_name="pos", env_id=env_id, total_timesteps=400, **(TINY_KW | flags))
    module.train(args)
    task = envs_reset_free.get_task(env_id)
    n = len(task.phi_f)
    with open("runs/pos/attempts.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 3
    starts = np.array([[float(r[f"start_{i}"]) for i in range(n)] for r in rows])
    ends = np.array([[float(r[f"end_{i}"]) for i in range(n)] for r in rows])
    assert f"start_{n}" not in rows[0] and f"end_{n - 1}" in rows[0]  # one column per coordinate of phi_f
    # no hard reset within 400 steps on these tasks: the stream is one trajectory
    np.testing.assert_allclose(starts[1:], ends[:-1], atol=1e-4)
    if flags.get("auxiliary") is False:
        assert {r["mode"] for r in rows} == {"forward"}
    # the first attempt starts at the env's reset state, seeded as train() seeds it
    env = envs_reset_free.make_env(env_id, seed=args.seed)
    obs, _ = env.reset(seed=args.seed)
    np.testing.assert_allclose(starts[0], task.phi_f_of(obs["observation"])[:n], atol=1e-4)
    init_obs, _, _ = module.target_pairs(task, args.num_curriculum_goals, args.seed)
    rho0 = task.phi_f_of(init_obs)
    padded = np.zeros((len(rows), task.goal_dim))
    padded[:, :n] = starts
    nearest = task.goal_distance(padded[:, None], rho0[None]).min(axis=1)
    np.testing.assert_allclose([float(r["start_to_rho0"]) for r in rows], nearest, atol=2e-4)
    env.close()
