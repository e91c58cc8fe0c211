"""The curriculum picture (tensorboard's curriculum/goals) over every task's geometry, the
per-update log curriculum.jsonl (its records, and a resumed run's file equal to an uninterrupted
run's), and reproduce's curriculum figure drawn from such logs."""

import json
import os
import types

import numpy as np
import pytest
from helpers import TINY_KW

import envs_reset_free
import run_bookkeeping
from benchmarks import figures, reproduce

K = 12


def inside(panel, dims, rng, k=K, goal_dim=None):
    """k points inside ``panel``'s window in goal dims ``dims`` (other dims 0)."""
    g = np.zeros((k, goal_dim))
    for d, (lo, hi) in zip(dims, (panel.xlim, panel.ylim)):
        g[:, d] = rng.uniform(lo, hi, k)
    return g


def fake_curriculum(task, seed=0, k=K):
    """A curriculum object as the scripts hand one to Run.curriculum, its goals inside the
    task's panels (each dim drawn inside the window of the last panel showing it)."""
    rng = np.random.default_rng(seed)

    def goals(kind):
        g = np.zeros((k, task.goal_dim))
        for panel in task.curriculum_panels:
            dims = panel.forward_dims if kind == "forward" else panel.auxiliary_dims
            if dims is not None:
                p = inside(panel, dims, rng, k, task.goal_dim)
                g[:, list(dims)] = p[:, list(dims)]
        return g

    inits = np.zeros((k, task.observation_dim))
    inits[:, list(task.phi_a)] = goals("auxiliary")[:, : len(task.phi_a)]
    return types.SimpleNamespace(
        task=task,
        forward_goals=goals("forward"),
        auxiliary_goals=goals("auxiliary"),
        target_goals=goals("forward"),
        target_inits=inits,
        max_goal_distance=2.5,
    )


@pytest.mark.parametrize("env_id", envs_reset_free.ALL_ENV_IDS)
def test_every_task_has_panels_whose_windows_hold_its_targets(env_id):
    """The task table gives every task at least one panel, of valid goal dims, and each window
    holds the task's own rho_tar and phi_a(rho_0,tar) (as the scripts build T*)."""
    task = envs_reset_free.get_task(env_id)
    assert task.curriculum_panels
    shown = {"forward": set(), "auxiliary": set()}
    for panel in task.curriculum_panels:
        assert panel.xlim[0] < panel.xlim[1] and panel.ylim[0] < panel.ylim[1]
        assert panel.xlabel and panel.ylabel and panel.title
        for kind, dims in (("forward", panel.forward_dims), ("auxiliary", panel.auxiliary_dims)):
            if dims is not None:
                used = len(task.phi_f if kind == "forward" else task.phi_a)
                assert len(dims) == 2 and all(0 <= d < used for d in dims), (kind, dims)
                shown[kind].add(dims)
        for shape in panel.shapes:
            assert shape.kind in ("polygon", "line", "point") and np.shape(shape.points)[1:] == (2,)
    assert shown["forward"] and shown["auxiliary"], "both kinds of goal appear in some panel"
    init_obs, eval_goals = envs_reset_free.sample_initial_observations(env_id, 20, seed=1)
    targets = eval_goals if task.target_goals is None else task.target_goal_sample(20, seed=1)
    starts = task.phi_a_of(task.noisy_initial_states(init_obs, np.random.default_rng(0)))
    for panel in task.curriculum_panels:
        for points, dims in ((targets, panel.forward_dims), (starts, panel.auxiliary_dims)):
            if dims is None:
                continue
            p = points[:, list(dims)]
            assert (p[:, 0] >= panel.xlim[0]).all() and (p[:, 0] <= panel.xlim[1]).all(), (panel.title, p)
            assert (p[:, 1] >= panel.ylim[0]).all() and (p[:, 1] <= panel.ylim[1]).all(), (panel.title, p)


def test_the_geometry_matches_the_envs():
    """The door's hinge and range are the model's, and its handle arc passes through both handle
    targets; Fetch's tables, block boxes and Reach's gripper start are the models' (the goal
    boxes holding the evaluation goals is checked above)."""
    start, closed = envs_reset_free._DOOR_INIT_HANDLE[:2], envs_reset_free._DOOR_GOAL_HANDLE[:2]
    np.testing.assert_allclose(envs_reset_free._door_handle_xy(0.0), closed, atol=1e-9)
    np.testing.assert_allclose(envs_reset_free._door_handle_xy(-np.pi / 3), start, atol=2e-3)
    door = envs_reset_free.make_env("SawyerDoor")
    door.reset(seed=0)
    joint = door.core.env.model.joint("doorjoint")
    np.testing.assert_allclose(door.core.env.data.xanchor[joint.id][:2], envs_reset_free._DOOR_HINGE, atol=1e-9)
    np.testing.assert_allclose(joint.range, envs_reset_free._DOOR_HINGE_RANGE)
    handle = door.reset(seed=1)[0]["observation"][4:6]
    np.testing.assert_allclose(
        np.linalg.norm(handle - envs_reset_free._DOOR_HINGE), np.linalg.norm(closed - envs_reset_free._DOOR_HINGE)
    )
    door.close()
    for env_id, kind in (("FetchPush", "push"), ("FetchReach", "reach")):
        env = envs_reset_free.make_env(env_id)
        m = env.core.env.model
        table = m.body("table0")
        size = m.geom_size[m.body_geomadr[table.id]]
        x0, x1, y0, y1 = envs_reset_free._FETCH_TABLE[kind]
        (px, py, pz), (sx, sy, sz) = table.pos, size
        np.testing.assert_allclose([x0, x1, y0, y1], [px - sx, px + sx, py - sy, py + sy])
        assert pz + sz == pytest.approx(envs_reset_free._FETCH_TABLE_TOP)
        fetch = env.core.env
        if kind == "reach":
            np.testing.assert_allclose(fetch.initial_gripper_xpos, envs_reset_free._FETCH_REACH_GRIPPER, atol=1e-6)
        else:
            assert fetch.height_offset == pytest.approx(envs_reset_free._FETCH_BLOCK_Z, abs=1e-4)
            np.testing.assert_allclose(fetch.block_box_world()[1, 2], 1.025)
        env.close()


@pytest.mark.parametrize("env_id", envs_reset_free.ALL_ENV_IDS)
def test_the_picture_is_a_fixed_frame_that_moves_with_the_goals(env_id):
    task = envs_reset_free.get_task(env_id)
    a = fake_curriculum(task, seed=0)
    img = figures.curriculum_picture(task, a, size=200, step=1000)
    assert img.dtype == np.uint8 and img.shape == (200, 200 * len(task.curriculum_panels), 3)
    assert img.flags.c_contiguous
    b = fake_curriculum(task, seed=0)
    b.forward_goals = fake_curriculum(task, seed=1).forward_goals
    assert np.array_equal(figures.curriculum_picture(task, a, size=200, step=1000), img)  # deterministic
    assert not np.array_equal(figures.curriculum_picture(task, b, size=200, step=1000), img)
    # the window is the table's, whatever the goals: even with one far outside it (counted in a corner)
    from matplotlib.figure import Figure

    far = fake_curriculum(task, seed=2)
    far.forward_goals[0] += 1e3
    for curriculum in (a, far):
        fig = Figure()
        for panel in task.curriculum_panels:
            ax = fig.add_subplot()
            figures.draw_curriculum(ax, panel, run_bookkeeping.curriculum_goals(curriculum))
            assert ax.get_xlim() == pytest.approx(panel.xlim) and ax.get_ylim() == pytest.approx(panel.ylim)
            corner = [t.get_text() for t in ax.texts]
            assert corner == (["1 goals outside"] if curriculum is far and panel.forward_dims else [])


def test_the_picture_leaves_pyplot_alone():
    import matplotlib
    import matplotlib.pyplot as plt

    backend, open_figures = matplotlib.get_backend(), plt.get_fignums()
    task = envs_reset_free.get_task("PointUMaze")
    figures.curriculum_picture(task, fake_curriculum(task))
    assert matplotlib.get_backend() == backend and plt.get_fignums() == open_figures


def test_a_record_holds_the_goals_the_distances_and_the_stats_rounded():
    task = envs_reset_free.get_task("TabletopManipulation")
    c = fake_curriculum(task)
    c.forward_goals[0, 2] = 1.0 / 3.0
    stats = {"cost": 12.3456789, "forward_distance": 0.5, "update_seconds": 0.01234567, "valued_fraction": float("nan")}
    record = run_bookkeeping.curriculum_record(4000, stats, c)
    text = json.dumps(record, allow_nan=False)  # strict JSON: non-finite values are null
    assert json.loads(text) == record
    assert record["step"] == 4000 and record["max_goal_distance"] == 2.5
    assert record["forward_goals"][0][2] == 0.33333
    assert record["stats"] == {
        "cost": 12.346,
        "forward_distance": 0.5,
        "update_seconds": 0.012346,
        "valued_fraction": None,
    }
    np.testing.assert_allclose(record["target_auxiliary_goals"], task.phi_a_of(c.target_inits), rtol=1e-4)
    expected = np.linalg.norm(c.forward_goals - c.target_goals, axis=1) / 2.5
    np.testing.assert_allclose(record["forward_distances"], expected, rtol=1e-4)
    assert len(record["auxiliary_distances"]) == K


def test_a_resumed_log_keeps_whole_records_before_the_checkpoint(tmp_path):
    path = str(tmp_path / "curriculum.jsonl")
    lines = [json.dumps({"step": s, "x": s}) for s in (10, 30, 31, 40)]
    with open(path, "w") as f:
        f.write("\n".join(lines[:2] + ["not json", '{"no": "step"}', lines[2], lines[3]]) + '\n{"step": 5')  # torn
    run_bookkeeping.prune_curriculum_log(path, 31)
    assert open(path).read() == lines[0] + "\n" + lines[1] + "\n"
    assert run_bookkeeping.read_curriculum_log(path) == [{"step": 10, "x": 10}, {"step": 30, "x": 30}]
    run_bookkeeping.prune_curriculum_log(path, 0)  # a new run starts without one
    assert not os.path.exists(path)
    run_bookkeeping.prune_curriculum_log(path, 100)  # nothing to prune: nothing happens
    assert run_bookkeeping.read_curriculum_log(path) == []


def without_wall_clock(records):
    return [r | {"stats": {k: v for k, v in r["stats"].items() if k != "update_seconds"}} for r in records]


@pytest.mark.slow
def test_a_resumed_run_writes_the_curriculum_log_of_an_uninterrupted_one(tmp_path, monkeypatch):
    """Three in-process runs: straight to TOTAL; split, stopped one step after a curriculum update
    (its checkpoint holds that update), with what a killed run would have logged after its
    checkpoint and a torn line appended; then resumed to TOTAL.  Both logs agree record for record
    (update_seconds aside)."""
    import ibc_sac_continuous

    monkeypatch.chdir(tmp_path)
    total = 400
    kw = TINY_KW | dict(env_id="FetchReach", curriculum_update_frequency=1, checkpoint_frequency=10**6)

    def train(name, steps):
        ibc_sac_continuous.train(ibc_sac_continuous.Args(run_name=name, total_timesteps=steps, **kw))

    train("straight", total)
    straight = run_bookkeeping.read_curriculum_log("runs/straight/curriculum.jsonl")
    assert len(straight) >= 3, "too few curriculum updates to split the run between two"
    assert [r["step"] for r in straight] == sorted({r["step"] for r in straight})
    stop = straight[len(straight) // 2]["step"] + 1
    train("split", stop)
    assert os.path.exists(f"runs/split/checkpoint_{stop:012d}.pt")
    with open("runs/split/curriculum.jsonl", "a") as f:  # as if killed after its checkpoint
        f.write("".join(json.dumps(r) + "\n" for r in straight if r["step"] >= stop) + '{"step": 39')
    train("split", total)
    split = run_bookkeeping.read_curriculum_log("runs/split/curriculum.jsonl")
    assert without_wall_clock(split) == without_wall_clock(straight)
    assert open("runs/split/curriculum.jsonl").read().endswith("}\n")  # the torn line is gone
    first = straight[0]
    assert len(first["forward_goals"]) == TINY_KW["num_curriculum_goals"] and len(first["forward_goals"][0]) == 3


def write_runs(tmp_path, argv, env_ids, with_log=True, from_dir=None):
    """An eval.csv for every run of ``argv``'s grid, and a curriculum log of 6 updates drawn from
    fake curricula for the first seed of each env."""
    runs = reproduce.main(argv + ["--dry-run"])
    for run in runs:
        run_dir = tmp_path / "runs" / run.name
        run_dir.mkdir(parents=True)
        (run_dir / "eval.csv").write_text("step,wall_seconds,success_rate\n0,0.1,0.0\n100,1.0,0.5\n")
        if with_log and run.seed == 1:
            task = envs_reset_free.get_task(run.env_id)
            records = []
            for i in range(6):
                c = fake_curriculum(task, seed=i)
                stats = {} if i == 0 else {"cost": float(i), "forward_distance": 0.1, "update_seconds": 0.01}
                records.append(run_bookkeeping.curriculum_record(1000 * (i + 1), stats, c))
            records[3]["forward_distances"][0] = None  # a non-finite distance, as the log writes it
            path = (
                tmp_path / from_dir / f"{run.name}_curriculum.jsonl"
                if from_dir
                else run_dir / run_bookkeeping.CURRICULUM_LOG
            )
            path.parent.mkdir(exist_ok=True)
            path.write_text("".join(json.dumps(r) + "\n" for r in records) + '{"step": 7')  # torn last line
    return runs


@pytest.mark.parametrize("source", ["runs", "from"])
def test_reproduce_draws_the_curriculum_figure_from_the_logs(tmp_path, capsys, source):
    env_ids = ["PointUMaze", "TabletopManipulation"]
    argv = ["--env-ids", *env_ids, "--variants", "ibc", "--seeds", "1", "2", "--scale", "cpu"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--figures-dir", str(tmp_path / "figures")]
    runs = write_runs(tmp_path, argv, env_ids, from_dir="kept" if source == "from" else None)
    if source == "from":  # the eval files kept with the figures, beside the curriculum logs
        for run in runs:
            os.replace(tmp_path / "runs" / run.name / "eval.csv", tmp_path / "kept" / f"{run.name}.csv")
        argv += ["--from", str(tmp_path / "kept")]
    capsys.readouterr()
    reproduce.main(argv + ["--plot"])
    out = capsys.readouterr().out
    png = tmp_path / "figures" / "ablation_curriculum.png"
    assert f"wrote {png}" in out
    assert png.stat().st_size > 20_000
    assert not list((tmp_path / "figures").glob("*.tmp"))
    table = (tmp_path / "figures" / "ablation.md").read_text()
    assert "## Curriculum" in table and "`ablation_curriculum.png`" in table
    for env_id in env_ids:
        (line,) = [x for x in table.splitlines() if x.startswith(f"- {env_id}:")]
        assert "__s1" in line and "6 curriculum updates" in line and "1,000, 3,000, 5,000, 6,000" in line


def test_the_curriculum_figure_shows_one_seed_of_each_variant(tmp_path, capsys):
    argv = ["--figure", "c-study", "--variants", "ibc", "ibc-c0.3", "--seeds", "1", "2", "--scale", "cpu"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--figures-dir", str(tmp_path / "figures")]
    write_runs(tmp_path, argv, ["PointUMaze"])
    reproduce.main(argv + ["--plot"])
    table = (tmp_path / "figures" / "c-study.md").read_text()
    lines = [x for x in table.splitlines() if x.startswith("- PointUMaze")]
    assert [x.split("`")[1] for x in lines] == ["PointUMaze__ibc__cpu__s1", "PointUMaze__ibc-c0.3__cpu__s1"]
    assert lines[0].startswith("- PointUMaze, IBC: ") and lines[1].startswith("- PointUMaze, IBC, c = 0.3: ")


def test_reproduce_without_curriculum_logs_says_so_and_draws_none(tmp_path, capsys):
    argv = ["--env-ids", "PointUMaze", "--variants", "ibc", "naive", "--seeds", "1", "--scale", "cpu"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--figures-dir", str(tmp_path / "figures")]
    write_runs(tmp_path, argv, ["PointUMaze"], with_log=False)
    reproduce.main(argv + ["--plot"])
    assert "no curriculum figure: none of the 2 runs has a curriculum log" in capsys.readouterr().out
    assert sorted(os.listdir(tmp_path / "figures")) == ["ablation.md", "ablation.png"]
    assert "Curriculum" not in (tmp_path / "figures" / "ablation.md").read_text()


def test_a_curriculum_log_is_among_what_a_run_writes_before_its_first_checkpoint(tmp_path):
    (run,) = reproduce.expand(reproduce.Args(env_ids=["PointUMaze"], variants=["ibc"], seeds=[1]))
    run_dir = tmp_path / "runs" / run.name
    run_dir.mkdir(parents=True)
    for name in ("eval.csv", "attempts.csv", run_bookkeeping.CURRICULUM_LOG, run_bookkeeping.CURRICULUM_LOG + ".tmp"):
        (run_dir / name).write_text("step\n")
    assert reproduce.claim_run_dir(run, str(tmp_path / "runs")) is True
    assert not run_dir.exists()
