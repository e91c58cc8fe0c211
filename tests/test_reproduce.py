"""benchmarks/reproduce.py: the grids behind the paper's figures, tiny sweeps end to end through
the local executor and through submitit's local executor, run directories that are never taken
from a live run or emptied of foreign data, the flags the sweep keeps to itself, signals, and
plots (robust to torn rows, never an empty one over a figure, from the committed eval files, and
the 'earl' figure with the published numbers)."""

import csv
import fcntl
import glob
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import ROOT

import envs_reset_free
from benchmarks import figures, logs, reproduce

TINY = (
    "--critic-hidden-dim 32 --actor-hidden-dim 32 --batch-size 32 --curriculum-pool-size 20 "
    "--num-curriculum-goals 5 --curriculum-update-frequency 2 --eval-frequency 100 --num-eval-episodes 2 "
    "--learning-starts 100 --random-steps 50 --log-frequency 100"
)


@pytest.mark.parametrize("figure", list(reproduce.PRESETS))
@pytest.mark.parametrize("scale", ["paper", "cpu"])
def test_dry_run_prints_the_grid_of_every_preset(figure, scale, capsys):
    runs = reproduce.main(["--figure", figure, "--scale", scale, "--seeds", "1", "2", "--dry-run"])
    variants, env_ids = reproduce.PRESETS[figure]
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == len(runs) == len(variants) * len(env_ids) * 2
    names = [r.name for r in runs]
    assert len(set(names)) == len(names)
    for r, line in zip(runs, lines):
        script, flags = reproduce.VARIANTS[r.variant]
        assert script in line and f"--run-name {r.name}" in line and f"--seed {r.seed}" in line
        assert all(f in line for f in flags)
        task = envs_reset_free.TASKS[r.env_id]
        budget = task.cpu_total_timesteps if scale == "cpu" else task.total_timesteps
        assert f"--total-timesteps {budget}" in line
        assert ("--critic-hidden-dim 256" in line) == (scale == "cpu")
    assert {(r.env_id, r.variant) for r in runs} == {(e, v) for e in env_ids for v in variants}


def test_bad_variant_is_refused(capsys):
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--variants", "ibc", "bogus", "--dry-run"])
    assert e.value.code == 2 and "unknown variant 'bogus'" in capsys.readouterr().err


def check_sweep(tmp_path, executor_flags, env_ids=("PointUMaze", "TabletopManipulation"), variants=("ibc", "naive")):
    argv = [
        "--env-ids",
        *env_ids,
        "--variants",
        *variants,
        "--seeds",
        "1",
        "2",
        "--total-timesteps",
        "150",
        f"--extra-flags={TINY}",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--figures-dir",
        str(tmp_path / "figures"),
    ]
    runs = reproduce.main(argv + executor_flags)
    assert len(runs) == len(env_ids) * len(variants) * 2
    for r in runs:
        with open(tmp_path / "runs" / r.name / "eval.csv") as f:
            rows = list(csv.DictReader(f))
        assert int(rows[-1]["step"]) == 150
    assert all(reproduce.is_finished(r, str(tmp_path / "runs")) for r in runs)
    return argv


@pytest.mark.slow
def test_local_sweep_end_to_end_and_a_rerun_skips_finished_runs(tmp_path, capsys):
    argv = check_sweep(tmp_path, ["--workers", "2"])
    reproduce.main(argv + ["--plot"])
    assert (tmp_path / "figures" / "ablation.png").stat().st_size > 10_000
    table = (tmp_path / "figures" / "ablation.md").read_text()
    assert "## PointUMaze" in table and "## TabletopManipulation" in table and "(n=2)" in table
    reproduce.main(argv + ["--plot", "--figure", "auxiliary-ratio"])  # the same runs, the other metric
    assert "Auxiliary attempt ratio" in (tmp_path / "figures" / "auxiliary-ratio.md").read_text()
    capsys.readouterr()
    reproduce.main(argv)
    assert "8 runs, 8 already finished, 0 to run" in capsys.readouterr().out


@pytest.mark.slow
def test_submitit_sweep_with_its_local_executor(tmp_path):
    pytest.importorskip("submitit")
    # two runs are enough to see submitit's executor start, run and finish them (the grid and the
    # plots are the local sweep's test)
    flags = ["--executor", "slurm", "--slurm-cluster", "local", "--timeout-min", "10"]
    check_sweep(tmp_path, flags, env_ids=("PointUMaze",), variants=("ibc",))
    assert (tmp_path / "runs" / "_submitit").exists()


# ---- run directories: a live run is never started twice, foreign data never deleted ----------
def tiny_argv(tmp_path, total=150):
    return [
        "--env-ids",
        "PointUMaze",
        "--variants",
        "ibc",
        "--seeds",
        "1",
        "--total-timesteps",
        str(total),
        f"--extra-flags={TINY}",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--figures-dir",
        str(tmp_path / "figures"),
    ]


def error_lines(err):
    return [line for line in err.splitlines() if line.startswith("error:")]


def test_a_live_run_is_refused_and_its_directory_left_alone(tmp_path, capsys):
    argv = tiny_argv(tmp_path)
    (run,) = reproduce.main(argv + ["--dry-run"])
    run_dir = tmp_path / "runs" / run.name
    run_dir.mkdir(parents=True)
    (run_dir / "eval.csv").write_text("step,wall_seconds,success_rate\n0,0.1,0\n")  # no checkpoint yet
    with open(run_dir / "run.lock", "w") as lock:  # what a live training process holds for its whole life
        lock.write("4242\n")
        lock.flush()
        fcntl.flock(lock, fcntl.LOCK_EX)
        capsys.readouterr()
        with pytest.raises(SystemExit) as e:
            reproduce.main(argv)
    assert e.value.code != 0
    out, err = capsys.readouterr()
    assert error_lines(err) == [f"error: {run.name} is running (pid 4242); not started twice"]
    assert f"1 of 1 runs did not finish: {run.name}" in out
    assert sorted(os.listdir(run_dir)) == ["eval.csv", "run.lock"]
    assert not (tmp_path / "runs" / "_logs").exists()  # no second process was started


def test_a_run_dir_without_checkpoint_but_with_other_data_is_never_deleted(tmp_path, capsys):
    argv = tiny_argv(tmp_path)
    (run,) = reproduce.main(argv + ["--dry-run"])
    run_dir = tmp_path / "runs" / run.name
    (run_dir / "videos").mkdir(parents=True)
    (run_dir / "eval.csv").write_text("step,wall_seconds,success_rate\n0,0.1,0\n")
    (run_dir / "run_config.json").write_text("{}")
    (run_dir / "results.npz").write_text("kept\n")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        reproduce.main(argv)
    assert e.value.code != 0
    (line,) = error_lines(capsys.readouterr().err)
    assert "results.npz" in line and "videos" in line and "holds no checkpoint" in line
    assert sorted(os.listdir(run_dir)) == ["eval.csv", "results.npz", "run_config.json", "videos"]


def test_a_run_dir_stopped_before_its_first_checkpoint_is_cleared_file_by_file(tmp_path):
    runs_dir = tmp_path / "runs"
    (run,) = reproduce.expand(reproduce.Args(env_ids=["PointUMaze"], variants=["ibc"], seeds=[1]))
    run_dir = runs_dir / run.name
    run_dir.mkdir(parents=True)
    for name in (
        "eval.csv",
        "attempts.csv",
        "run_config.json",
        "events.out.tfevents.1.host.1.0",
        "run.lock",
        "checkpoint_000000005000.pt.tmp",
    ):  # what the scripts write before their first checkpoint
        (run_dir / name).write_text("step\n")
    assert reproduce.claim_run_dir(run, str(runs_dir)) is True
    assert not run_dir.exists()
    run_dir.mkdir()
    (run_dir / "checkpoint_000000005000.pt").write_text("")  # a checkpoint: left for the script to resume
    (run_dir / "results.npz").write_text("")
    assert reproduce.claim_run_dir(run, str(runs_dir)) is True
    assert sorted(os.listdir(run_dir)) == ["checkpoint_000000005000.pt", "results.npz"]


# ---- --extra-flags may not set what the sweep sets -------------------------------------------
@pytest.mark.parametrize(
    "extra, flag, option",
    [
        ("--seed 3", "--seed", "--seeds"),
        ("--bf16 --seed=3", "--seed", "--seeds"),
        ("--env_id PointUMaze", "--env-id", "--env-ids"),
        ("--env-id=FetchReach", "--env-id", "--env-ids"),
        ("--run-name mine", "--run-name", "--runs-dir"),
        ("--total_timesteps=500", "--total-timesteps", "--total-timesteps"),
        ("--no-curriculum", "--no-curriculum", "--variants"),
        ("--curriculum", "--curriculum", "--variants"),
        ("--no_auxiliary", "--no-auxiliary", "--variants"),
        ("--always-auxiliary", "--always-auxiliary", "--variants"),
        ("--num-eval-episodes 4 --oracle", "--oracle", "--variants"),
    ],
)
def test_extra_flags_may_not_set_what_the_sweep_sets(extra, flag, option, capsys):
    with pytest.raises(SystemExit) as e:
        reproduce.main(["--env-ids", "PointUMaze", "--seeds", "1", f"--extra-flags={extra}", "--dry-run"])
    assert e.value.code == 2
    (line,) = error_lines(capsys.readouterr().err)
    assert f"may not set {flag}:" in line and f"use {option}" in line
    # flags that merely start like one of them pass (the tiny sizes hold --curriculum-pool-size)
    assert len(reproduce.main(["--env-ids", "PointUMaze", "--seeds", "1", f"--extra-flags={TINY}", "--dry-run"])) == 5


@pytest.mark.parametrize(
    "variants, extra, flag",
    [
        (["ibc-c0.3"], "--curriculum-c 3", "--curriculum-c"),
        (["ibc", "ibc-c0"], "--curriculum_c=3", "--curriculum-c"),
        (["ibc-c0"], "--curriculum-c=1", "--curriculum-c"),
    ],
)
def test_extra_flags_may_not_set_what_a_chosen_variant_sets(variants, extra, flag, capsys):
    argv = ["--figure", "c-study", "--env-ids", "PointUMaze", "--seeds", "1", "--dry-run", "--variants", *variants]
    with pytest.raises(SystemExit) as e:
        reproduce.main(argv + [f"--extra-flags={extra}"])
    assert e.value.code == 2
    (line,) = error_lines(capsys.readouterr().err)
    assert f"may not set {flag}: the variant {variants[-1]} sets it" in line
    assert len(reproduce.main(argv[: -len(variants)] + ["ibc", f"--extra-flags={extra}"])) == 1  # ibc sets no c


# ---- plotting ------------------------------------------------------------------------------
def test_torn_and_foreign_eval_rows_are_reported_and_skipped(tmp_path, capsys):
    argv = tiny_argv(tmp_path)
    (run,) = reproduce.main(argv + ["--dry-run"])
    path = tmp_path / "runs" / run.name / "eval.csv"
    path.parent.mkdir(parents=True)
    # a foreign row, a row with a column missing, and the torn last row of a killed run (no newline)
    path.write_text("step,wall_seconds,success_rate\n0,0.1,0.25\n75,0.2,0.5\nfoo,bar,baz\n120,0.3\n150,0.4,1")
    capsys.readouterr()
    assert logs.read_eval_csv(str(path))["step"].tolist() == [0, 75]
    assert not reproduce.is_finished(run, str(tmp_path / "runs"))  # the torn row at the budget is not read
    reproduce.main(argv + ["--plot"])
    warnings = capsys.readouterr().err.splitlines()
    assert [w.split(": ")[1] for w in warnings if w.startswith("warning:")] == [f"{path}:{i}" for i in (4, 5, 6)]
    table = (tmp_path / "figures" / "ablation.md").read_text()
    assert "| IBC | 0.25 [0.25, 0.25] (n=1) | 0.50 [0.50, 0.50] (n=1) | — |" in table  # good rows only


def test_each_run_row_counts_the_evaluations_that_held_after_the_first_success():
    runs = reproduce.main(
        ["--figure", "ablation", "--scale", "cpu", "--env-ids", "PointUMaze", "--seeds", "1", "2", "--dry-run"]
    )
    steps = np.arange(0, 60, 10, dtype=float)
    curves = {
        runs[0]: {
            "step": steps,
            "success_rate": np.array([0, 0.5, 0.95, 0.1, 1.0, 0.35]),
            "deployed_policy_metric": steps,
        },
        runs[1]: {"step": steps[:3], "success_rate": np.array([0, 0.2, 0.85])},  # never there, no D(A) column
    }
    lines = figures.run_summaries(curves)
    # the runs are far from half their budget: no mean from there, and the last twentieth is all of it
    assert lines[-2] == f"| `{runs[0].name}` | 50 | 10 (0.50) | 20 | 2 of 4 | 1.00 (40) | — | 0.48 | 0.35 | 50 |"
    assert lines[-1] == f"| `{runs[1].name}` | 20 | 10 (0.20) | never | — | 0.85 (20) | — | 0.35 | 0.85 | — |"


def test_each_run_row_means_the_evals_from_half_the_budget_and_over_the_last_twentieth():
    (run,) = reproduce.main(
        [
            "--figure",
            "earl",
            "--scale",
            "cpu",
            "--env-ids",
            "SawyerDoor",
            "--variants",
            "ibc",
            "--seeds",
            "1",
            "--dry-run",
        ]
    )
    budget = run.total_timesteps
    steps = np.array([0, budget // 4, budget // 2, budget // 2 + 1, budget - budget // 20, budget - 1, budget])
    success = np.array([0, 0, 0.2, 0.4, 0.6, 0.8, 1.0])  # above 0 first at half the budget, best at the end
    (row,) = figures.run_summaries({run: {"step": steps, "success_rate": success}})[-1:]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == f"{budget // 2:,} (0.20)"  # the first above 0
    assert cells[5] == f"1.00 ({budget:,})"
    assert cells[6] == "0.60"  # from half the budget on: 0.2, 0.4, 0.6, 0.8, 1.0
    assert cells[7] == "0.90"  # the last twentieth, its left edge left out: 0.8, 1.0


def test_the_attempts_table_gives_forward_success_and_the_auxiliary_share_per_tenth_of_the_budget(tmp_path, capsys):
    runs = reproduce.main(
        ["--figure", "earl", "--scale", "cpu", "--env-ids", "SawyerDoor", "--seeds", "1", "2", "3", "--dry-run"]
    )
    tenth = runs[0].total_timesteps // 10
    args = reproduce.Args(from_dir=(str(tmp_path),))

    def write(run, rows, tail=""):
        text = "step,mode,succeeded,length\n" + "".join(f"{s},{m},{ok},{n}\n" for s, m, ok, n in rows) + tail
        (tmp_path / f"{run.name}.attempts.csv").write_text(text)

    # run 1, first tenth: forward attempts that ran (1 of 3 reached its goal, the one that ended on
    # the tenth's edge included), one met at its first step, one auxiliary attempt of 100 steps;
    # second tenth: forward only, both reached; then it stopped a third of the way into the third
    # tenth, and its file has a foreign row and a torn last one
    write(
        runs[0],
        [(200, "forward", 0, 200), (300, "auxiliary", 1, 100), (500, "forward", 1, 200), (501, "forward", 1, 1)]
        + [(tenth, "forward", 0, 200), (tenth + 200, "forward", 1, 200), (2 * tenth, "forward", 1, 200)]
        + [(2 * tenth + tenth // 3, "forward", 0, 200), (2 * tenth + tenth // 3 + 1, "sideways", 1, 1)],
        tail=f"{2 * tenth + tenth // 2},forw",
    )
    write(runs[1], [(tenth + 1, "auxiliary", 1, 200)])  # only the auxiliary agent: no forward share to give
    capsys.readouterr()
    lines = figures.attempt_summaries(runs, args)  # run 3 has no attempt log: no rows
    warnings = [w for w in capsys.readouterr().err.splitlines() if w.startswith("warning:")]
    path = tmp_path / f"{runs[0].name}.attempts.csv"
    assert [w.split(": ")[1] for w in warnings] == [f"{path}:10", f"{path}:11"]
    header = lines[lines.index("\n### SawyerDoor\n") + 1]
    assert header.startswith("| run | | 0–100k | 100k–200k | 200k–300k |") and header.endswith("| 900k–1M |")
    rest, cut = " — |" * 7, " (to 233k)"
    assert lines[-8:] == [
        f"| `{runs[0].name}` | forward: reached the goal | 0.33 | 1.00 | 0.00{cut} |" + rest,
        f"|  | forward: met at the first step | 0.25 | 0.00 | 0.00{cut} |" + rest,
        f"|  | auxiliary: share of attempts | 0.25 | 0.00 | 0.00{cut} |" + rest,
        f"|  | auxiliary: share of steps | 0.14 | 0.00 | 0.00{cut} |" + rest,  # 100 of 701 steps
        f"| `{runs[1].name}` | forward: reached the goal | — | — (to 100k) |" + " — |" * 8,
        "|  | forward: met at the first step | — | — (to 100k) |" + " — |" * 8,
        "|  | auxiliary: share of attempts | — | 1.00 (to 100k) |" + " — |" * 8,
        "|  | auxiliary: share of steps | — | 1.00 (to 100k) |" + " — |" * 8,
    ]
    assert figures.attempt_summaries(runs[2:], args) == []
    (tmp_path / f"{runs[2].name}.attempts.csv").mkdir()  # unreadable: reported, no rows, no crash
    assert figures.attempt_summaries(runs[2:], args) == []
    assert "cannot be read" in capsys.readouterr().err


def write_curriculum_events(run_dir, started, rows):
    """A tensorboard events file in run_dir named as started at unix time ``started``, with the
    curriculum scalars of ``rows`` ((step, forward distance), the cost and the auxiliary distance
    derived from it; a forward distance of None: none) and an SPS scalar at each step."""
    from torch.utils.tensorboard import SummaryWriter

    scratch = run_dir / f"scratch{started}"
    writer = SummaryWriter(str(scratch))
    for step, forward in rows:
        writer.add_scalar("charts/SPS", 99.0, step)
        if forward is not None:
            writer.add_scalar("curriculum/cost", 10 * forward, step)
            writer.add_scalar("curriculum/forward_distance", forward, step)
            writer.add_scalar("curriculum/auxiliary_distance", forward / 2, step)
    writer.close()
    (path,) = scratch.glob("events.out.tfevents.*")
    path.rename(run_dir / f"events.out.tfevents.{started}.host.{started}.0")
    scratch.rmdir()


def test_tensorboard_curriculum_lets_each_resumed_file_replace_the_earlier_from_its_first_step(tmp_path):
    # the first start logged to step 400; the run resumed from a checkpoint at 250 and logged 300
    # and 500 again (a file started later at unix time 1000, which sorts before 999 as text)
    write_curriculum_events(tmp_path, 999, [(100, 0.1), (200, 0.2), (300, 0.3), (400, 0.4)])
    write_curriculum_events(tmp_path, 1000, [(300, 0.33), (500, 0.55), (600, 0.66)])
    c = logs.tensorboard_curriculum(str(tmp_path))
    assert c["step"].tolist() == [100, 200, 300, 500, 600]
    assert np.allclose(c["forward_distance"], [0.1, 0.2, 0.33, 0.55, 0.66])
    assert np.allclose(c["auxiliary_distance"], [0.05, 0.1, 0.165, 0.275, 0.33])
    assert np.allclose(c["cost"], [1, 2, 3.3, 5.5, 6.6])
    # resumed again from 500, killed before its first curriculum update: its SPS at 550 still
    # tells that what followed 500 was dropped (as the csv logs drop it)
    write_curriculum_events(tmp_path, 1001, [(550, None)])
    assert logs.tensorboard_curriculum(str(tmp_path))["step"].tolist() == [100, 200, 300, 500]
    assert logs.tensorboard_curriculum(str(tmp_path / "nowhere")) == {}


def test_export_copies_each_runs_logs_under_the_names_plot_from_reads(tmp_path, capsys):
    grid = ["--figure", "earl", "--scale", "cpu", "--env-ids", "SawyerDoor", "--seeds", "1", "2"]
    runs = reproduce.main(grid + ["--variants", "ibc", "--dry-run"])
    header = "step,wall_seconds,success_rate,return,deployed_policy_metric,auxiliary_ratio\n"
    for run, last in zip(runs, (20_000, 10_000)):
        d = tmp_path / "runs" / run.name
        d.mkdir(parents=True)
        (d / "eval.csv").write_text(header + "".join(f"{s},1.0,0.5,-1,{s},0.5\n" for s in range(0, last + 1, 5000)))
        # a live run's attempt log: its last row still being written
        (d / "attempts.csv").write_text("step,mode,succeeded,length\n200,forward,0,200\n250,auxiliary,1,50\n300,for")
        (d / "run_config.json").write_text('{"seed": %d}' % run.seed)
    distances = [(10_000, 0.1), (30_000, 0.2), (50_000, 0.3), (70_000, 0.4), (90_000, 0.5), (110_000, 0.6)]
    write_curriculum_events(tmp_path / "runs" / runs[0].name, 999, distances + [(130_000, 0.7), (150_000, 0.8)])
    snapshot = tmp_path / "snapshot"
    snapshot.mkdir()
    # seed 2's snapshot reaches further than its run (a run restarted after its checkpoints were lost)
    (snapshot / f"{runs[1].name}.csv").write_text(header + "0,1.0,0,-1,0,0.5\n30000,1.0,1,-1,0,0.5\n")
    reproduce.main(grid + ["--variants", "ibc", "--runs-dir", str(tmp_path / "runs"), "--export", str(snapshot)])
    out = capsys.readouterr().out
    assert f"kept {snapshot}/{runs[1].name}.csv: it reaches step 30,000, the run only 10,000" in out
    assert sorted(os.listdir(snapshot)) == sorted(
        [f"{runs[0].name}{suffix}" for suffix in (".csv", ".attempts.csv", ".run_config.json", ".curriculum.csv")]
        + [f"{runs[1].name}.csv"]
    )
    source = tmp_path / "runs" / runs[0].name
    assert (snapshot / f"{runs[0].name}.csv").read_text() == (source / "eval.csv").read_text()
    assert (snapshot / f"{runs[0].name}.run_config.json").read_text() == '{"seed": 1}'  # no newline, all of it
    attempts = (snapshot / f"{runs[0].name}.attempts.csv").read_text()
    assert attempts == "step,mode,succeeded,length\n200,forward,0,200\n250,auxiliary,1,50\n"
    assert (snapshot / f"{runs[0].name}.curriculum.csv").read_text().splitlines()[:2] == [
        "step,cost,forward_distance,auxiliary_distance",
        "10000,1,0.1,0.05",
    ]
    assert (snapshot / f"{runs[1].name}.csv").read_text().endswith("30000,1.0,1,-1,0,0.5\n")
    # the snapshot draws as the runs do, its curriculum distances in the attempts table
    reproduce.main(grid + ["--variants", "ibc", "--plot", "--from", str(snapshot), "--figures-dir", str(tmp_path)])
    table = (tmp_path / "earl.md").read_text().splitlines()
    rest = " — |" * 8
    assert "|  | curriculum: forward goals to targets | 0.30 | 0.70 (to 150k) |" + rest in table
    assert "|  | curriculum: auxiliary goals to ρ_0 | 0.15 | 0.35 (to 150k) |" + rest in table
    with pytest.raises(SystemExit) as e:
        reproduce.main(grid + ["--plot", "--export", str(snapshot)])
    assert e.value.code == 2
    assert "one at a time" in capsys.readouterr().err


def test_export_takes_a_curriculum_log_over_tensorboard_and_drops_copies_of_logs_gone(tmp_path, capsys):
    grid = ["--figure", "earl", "--scale", "cpu", "--env-ids", "SawyerDoor", "--variants", "ibc", "--seeds", "1"]
    (run,) = reproduce.main(grid + ["--dry-run"])
    d = tmp_path / "runs" / run.name
    d.mkdir(parents=True)
    header = "step,wall_seconds,success_rate,return,deployed_policy_metric,auxiliary_ratio\n"
    (d / "eval.csv").write_text(header + "0,1.0,0.5,-1,0,0.5\n")
    (d / "attempts.csv").write_text("step,mode,succeeded,length\n200,forward,0,200\n")
    write_curriculum_events(d, 999, [(100, 0.9)])  # ignored: the curriculum log has it all
    records = [
        {"step": 100, "stats": {"forward_distance": 0.4, "auxiliary_distance": 0.2}},
        {"step": 200, "stats": {"update_seconds": 0.1}},  # an update with an empty pool: no distances
    ]
    (d / "curriculum.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    snapshot = tmp_path / "snapshot"
    snapshot.mkdir()
    stale = snapshot / f"{run.name}.curriculum.csv"  # from an export before the run had its log
    stale.write_text("step,cost,forward_distance,auxiliary_distance\n100,1,0.9,0.9\n")
    (snapshot / f"{run.name}.run_config.json").write_text("{}")  # a log the run no longer has
    reproduce.main(grid + ["--runs-dir", str(tmp_path / "runs"), "--export", str(snapshot)])
    assert sorted(os.listdir(snapshot)) == [f"{run.name}{x}" for x in (".attempts.csv", ".csv", "_curriculum.jsonl")]
    args = reproduce.Args(from_dir=(str(snapshot),))
    c = logs.curriculum_distances(run, args)
    assert c["step"].tolist() == [100, 200]
    assert c["forward_distance"][0] == 0.4 and np.isnan(c["forward_distance"][1])
    lines = figures.attempt_summaries([run], args)
    # the update without distances counts for nothing; the log ends with the attempts' at 200
    assert "|  | curriculum: forward goals to targets | 0.40 (to 200) |" + " — |" * 9 in lines


def test_export_takes_each_agents_losses_from_tensorboard_logged_at_steps_of_their_own(tmp_path):
    """The forward and auxiliary agents log their temperature, entropy and mean Q at steps of their
    own: the losses copy has every step either logged, nan where one did not; a resumed run's file
    replaces what the earlier one holds from its first step on."""
    from torch.utils.tensorboard import SummaryWriter

    grid = ["--figure", "earl", "--scale", "cpu", "--env-ids", "SawyerDoor", "--variants", "ibc", "--seeds", "1"]
    (run,) = reproduce.main(grid + ["--dry-run"])
    d = tmp_path / "runs" / run.name
    d.mkdir(parents=True)
    (d / "eval.csv").write_text(
        "step,wall_seconds,success_rate,return,deployed_policy_metric,auxiliary_ratio\n0,1,0,-1,0,0\n"
    )
    for started, logged in (
        (999, [(1000, "forward", 0.5), (2000, "auxiliary", 0.4), (3000, "forward", 0.3)]),
        (1000, [(2500, "forward", 0.2)]),
    ):  # resumed from a checkpoint at 2500
        scratch = d / f"scratch{started}"
        writer = SummaryWriter(str(scratch))
        for step, agent, alpha in logged:
            for k, v in (("alpha", alpha), ("entropy", -4.0), ("q_mean", -10 * alpha)):
                writer.add_scalar(f"losses/{agent}_{k}", v, step)
        writer.close()
        (path,) = scratch.glob("events.out.tfevents.*")
        path.rename(d / f"events.out.tfevents.{started}.host.{started}.0")
        scratch.rmdir()
    snapshot = tmp_path / "snapshot"
    reproduce.main(grid + ["--runs-dir", str(tmp_path / "runs"), "--export", str(snapshot)])
    assert (snapshot / f"{run.name}.losses.csv").read_text().splitlines() == [
        "step,forward_alpha,forward_entropy,forward_q_mean,auxiliary_alpha,auxiliary_entropy,auxiliary_q_mean",
        "1000,0.5,-4,-5,nan,nan,nan",
        "2000,nan,nan,nan,0.4,-4,-4",
        "2500,0.2,-4,-2,nan,nan,nan",
    ]
    assert logs.read_eval_csv(str(snapshot / f"{run.name}.losses.csv"))["forward_alpha"][0] == 0.5  # reads back


def test_step_counts_in_column_headers():
    assert [figures.fmt_steps(n) for n in (0, 500, 12_500, 680_914, 999_600, 1_000_000, 1_500_000)] == [
        "0",
        "500",
        "12.5k",
        "681k",
        "1M",
        "1M",
        "1.5M",
    ]


@pytest.mark.parametrize("source", ["runs", "from"])
def test_plot_without_evaluations_refuses_and_keeps_the_figure(source, tmp_path, capsys):
    figures = tmp_path / "figures"
    figures.mkdir()
    (figures / "ablation.png").write_bytes(b"the committed figure")
    (figures / "ablation.md").write_text("the committed table\n")
    (tmp_path / "empty").mkdir()
    argv = [
        "--env-ids",
        "PointUMaze",
        "--seeds",
        "1",
        "2",
        "--plot",
        "--runs-dir",
        str(tmp_path / "runs"),
        "--figures-dir",
        str(figures),
    ] + (["--from", str(tmp_path / "empty")] if source == "from" else [])
    with pytest.raises(SystemExit) as e:
        reproduce.main(argv)
    assert e.value.code != 0
    (line,) = error_lines(capsys.readouterr().err)
    assert "no evaluations to plot" in line and "nothing written" in line
    assert sorted(os.listdir(figures)) == ["ablation.md", "ablation.png"]
    assert (figures / "ablation.png").read_bytes() == b"the committed figure"
    assert (figures / "ablation.md").read_text() == "the committed table\n"


def test_plot_from_the_committed_eval_files_redraws_the_committed_table(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    reproduce.main(
        [
            "--figure",
            "ablation",
            "--scale",
            "cpu",
            "--env-ids",
            "PointUMaze",
            "--variants",
            "ibc",
            "naive",
            "ibc-no-bidirectional",
            "--seeds",
            "1",
            "2",
            "3",
            "--plot",
            "--from",
            "figures/ablation_eval",
            "--figures-dir",
            str(tmp_path),
        ]
    )
    with open(os.path.join(ROOT, "figures", "ablation.md")) as f:
        assert (tmp_path / "ablation.md").read_text() == f.read()
    assert (tmp_path / "ablation.png").stat().st_size > 10_000


def test_plot_writes_under_the_runs_dir_unless_told_and_never_into_the_committed_figures(tmp_path, monkeypatch):
    """A user who plots the README's first sweep, or redraws a committed table, gets the figure under
    <runs-dir>/_figures; only --figures-dir figures writes into figures/."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "ablation.md").write_text("the committed table\n")
    argv = ["--figure", "ablation", "--scale", "cpu", "--env-ids", "PointUMaze", "--variants", "ibc", "naive"]
    argv += ["--seeds", "1", "--plot", "--from", os.path.join(ROOT, "figures", "ablation_eval")]
    reproduce.main(argv)
    assert os.listdir(tmp_path / "figures") == ["ablation.md"]
    assert (tmp_path / "figures" / "ablation.md").read_text() == "the committed table\n"
    assert {"ablation.md", "ablation.png"} <= set(os.listdir(tmp_path / "runs" / "_figures"))
    reproduce.main(argv + ["--runs-dir", "elsewhere/runs"])
    assert (tmp_path / "elsewhere" / "runs" / "_figures" / "ablation.md").exists()
    reproduce.main(argv + ["--figures-dir", "figures"])
    assert (tmp_path / "figures" / "ablation.md").read_text().startswith("# ablation (cpu scale)")


@pytest.fixture
def saved_figures(monkeypatch):
    """The figures reproduce saves, kept for a look at their artists (they are still written)."""
    import matplotlib.figure

    saved, savefig = [], matplotlib.figure.Figure.savefig
    monkeypatch.setattr(
        matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: (saved.append(fig), savefig(fig, *a, **k))
    )
    return saved


def curve_legends(ax) -> list:
    """A panel's legends of its own curves: all but the one titled with the published sources."""
    return [leg for leg in ax.artists + [ax.get_legend()] if not leg.get_title().get_text()]


@pytest.mark.parametrize("scale, published_steps", [("cpu", [1_000_000]), ("paper", [1_000_000, 2_000_000])])
def test_earl_figure_draws_and_lists_the_published_numbers(scale, published_steps, tmp_path, saved_figures):
    import matplotlib.container

    evals = tmp_path / "eval"
    evals.mkdir()
    # seeds 1 and 2: the 50k window up to 500k holds 480k and 500k, not 450k (its lower edge)
    steps = (0, 250_000, 450_000, 480_000, 500_000, 1_000_000)
    success = {1: (0, 0.2, 1.0, 0.0, 0.4, 0.6), 2: (0, 0.4, 1.0, 0.0, 0.6, 1.0)}

    def write(name, steps, rates):
        rows = "".join(f"{s},1.0,{r},-10,{s}\n" for s, r in zip(steps, rates))
        (evals / f"{name}.csv").write_text("step,wall_seconds,success_rate,return,deployed_policy_metric\n" + rows)

    for env_id in ("SawyerDoor", "TabletopManipulation"):
        for variant in ("ibc", "naive"):
            for seed, rates in success.items():
                write(f"{env_id}__{variant}__{scale}__s{seed}", steps, rates)
    # naive seed 3 counts in no 500k window: the door's stopped at 480k, Tabletop's has no
    # evaluation between 250k and 1M
    write(f"SawyerDoor__naive__{scale}__s3", (0, 250_000, 480_000), (0, 1.0, 1.0))
    write(f"TabletopManipulation__naive__{scale}__s3", (0, 250_000, 1_000_000), (0, 1.0, 1.0))
    reproduce.main(
        [
            "--figure",
            "earl",
            "--scale",
            scale,
            "--seeds",
            "1",
            "2",
            "3",
            "--plot",
            "--from",
            str(evals),
            "--figures-dir",
            str(tmp_path / "figures"),
        ]
    )
    assert (tmp_path / "figures" / "earl.png").stat().st_size > 10_000
    table = (tmp_path / "figures" / "earl.png").with_suffix(".md").read_text()
    assert "| variant | 250,000 steps | 500,000 steps | 1,000,000 steps |" in table
    assert table.count("| IBC | 0.30 [0.20–0.40] (n=2) | 0.50 [0.40–0.60] (n=2) | 0.80 [0.60–1.00] (n=2) |") == 2
    # each run's mean over its evaluations in the last 50k steps: (0 + 0.4) / 2 and (0 + 0.6) / 2 at 500k
    windowed = "| IBC, mean of the last 50k steps' evals | 0.30 [0.20–0.40] (n=2) | 0.25 [0.20–0.30] (n=2) |"
    assert table.count(windowed + " 0.80 [0.60–1.00] (n=2) |") == 2
    for env_id in ("SawyerDoor", "TabletopManipulation"):
        section = table.split(f"## {env_id}\n")[1].split("## ")[0]
        (row,) = [
            line for line in section.splitlines() if line.startswith("| w/o bidirectional & auxiliary (naive), mean")
        ]
        assert row.split(" | ")[1:3] == ["0.53 [0.20–1.00] (n=3)", "0.25 [0.20–0.30] (n=2)"], row
    for env_id, published in figures.PUBLISHED.items():
        section = table.split(f"## {env_id}\n")[1].split("## ")[0]
        assert section.index("| IBC |") < section.index("| published:")  # ours first, then the published rows
        for method, sources, by_step in published:
            low, high = by_step[1_000_000]
            value = f"{low:.2f}" if low == high else f"{low:.2f}–{high:.2f}"
            assert f"| published: {method} ({sources}) | — | — | {value} |" in section
    assert "| published: naive reset-free SAC (EARL, RISC) | — | — | 0.08–0.22 |" in table
    assert "| published: RISC, demo-free state of the art (RISC) | — | — | 0.99 |" in table
    (fig,) = saved_figures
    legend = fig.axes[-1].get_legend()
    texts = [t.get_text() for t in legend.get_texts()]
    assert "published: naive reset-free SAC (EARL, RISC)" in texts and "published: RISC (RISC)" in texts
    assert "EARL benchmark (released numbers)" in legend.get_title().get_text()
    assert "RISC (released data)" in legend.get_title().get_text()
    for ax, env_id in zip(fig.axes, ("SawyerDoor", "TabletopManipulation")):
        marks = [c for c in ax.containers if isinstance(c, matplotlib.container.ErrorbarContainer)]
        assert len(marks) == len(figures.PUBLISHED[env_id])
        for mark, (method, sources, by_step) in zip(marks, figures.PUBLISHED[env_id]):
            xs, ys = mark.lines[0].get_data()
            assert [round(x, -5) for x in xs] == published_steps  # side by side around each step
            assert list(ys) == pytest.approx([sum(by_step[s]) / 2 for s in published_steps])

    for ax in fig.axes:  # each panel's own curves, with their seeds, in a legend of their own
        (curves,) = curve_legends(ax)
        naive = "w/o bidirectional & auxiliary (naive) (n=3)"
        assert [t.get_text() for t in curves.get_texts()] == ["IBC (n=2)", naive]


def test_earl_figure_legends_each_panel_and_keeps_each_variants_colour(tmp_path, saved_figures):
    """A variant that only one panel has (naive on the door here) is in that panel's legend, the
    seeds (n) are each panel's own, and a variant has the same colour on every panel."""
    evals = tmp_path / "eval"
    evals.mkdir()
    runs = (
        "SawyerDoor__ibc__cpu__s1",
        "SawyerDoor__ibc__cpu__s2",
        "SawyerDoor__naive__cpu__s1",
        "TabletopManipulation__naive__cpu__s1",
    )
    for name in runs:
        (evals / f"{name}.csv").write_text(
            "step,wall_seconds,success_rate,return,deployed_policy_metric\n0,1,0,-10,0\n500000,2,0.5,-5,250000\n"
        )
    reproduce.main(
        ["--figure", "earl", "--scale", "cpu", "--seeds", "1", "2", "--plot", "--from", str(evals)]
        + ["--figures-dir", str(tmp_path / "figures")]
    )
    (fig,) = saved_figures
    door, tabletop = fig.axes
    legends = [
        {t.get_text(): h.get_color() for t, h in zip(leg.get_texts(), leg.legend_handles)}
        for ax in (door, tabletop)
        for leg in curve_legends(ax)
    ]
    naive = "w/o bidirectional & auxiliary (naive) (n=1)"
    assert list(legends[0]) == ["IBC (n=2)", naive] and list(legends[1]) == [naive]
    assert legends[0][naive] == legends[1][naive] != legends[0]["IBC (n=2)"]
    published = tabletop.get_legend()  # beside the panels: the published marks of both tasks
    assert [t.get_text() for t in published.get_texts()][0] == "published: naive reset-free SAC (EARL, RISC)"


# ---- signals: the runs checkpoint, none is left running, none is reported as failed -----------
def default_signals():
    """In the child before it runs: a Ctrl-C and a hangup reach reproduce as from a terminal, even
    when these tests run as a background job (which starts with SIGINT ignored)."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)


def processes_in(workdir):
    """The live processes whose working directory is ``workdir`` (the runs of a sweep there)."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            if os.readlink(f"/proc/{pid}/cwd") == os.path.realpath(workdir):
                pids.append(int(pid))
        except OSError:  # gone, or a zombie
            pass
    return pids


def interrupt_sweep(tmp_path, signum, ready):
    """Start a one-run sweep as its own process, wait until ``ready(log text)``, send it ``signum``,
    and return (exit code, stdout, stderr).  Any run left alive is killed (and the test fails)."""
    argv = [sys.executable, "-m", "benchmarks.reproduce"] + tiny_argv(tmp_path, total=100_000)
    proc = subprocess.Popen(
        argv,
        cwd=ROOT,
        env=dict(os.environ, MUJOCO_GL="egl"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_signals,
    )
    try:
        deadline = time.time() + 90
        logs = tmp_path / "runs" / "_logs"
        while not (logs.exists() and any(ready(p.read_text()) for p in logs.iterdir())):
            assert proc.poll() is None and time.time() < deadline, proc.communicate()
            time.sleep(0.05)
        proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)
        left = processes_in(tmp_path)
        assert not left, f"runs left alive: {left}"
        return proc.returncode, out, err
    finally:
        for pid in processes_in(tmp_path):
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def check_interrupted(code, out, err):
    assert code == 3, (out, err)
    (line,) = error_lines(err)
    assert line.startswith("error: interrupted by ") and line.endswith(
        "1 of 1 runs did not finish; the same command resumes them"
    )
    assert "Traceback" not in out + err and "FAILED" not in out + err


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_reaches_the_runs_which_checkpoint_and_exit(signum, tmp_path):
    progress = re.compile(r"^step +\d+/100000", re.MULTILINE)  # the run's first progress line
    code, out, err = interrupt_sweep(tmp_path, signum, lambda log: progress.search(log) is not None)
    check_interrupted(code, out, err)
    assert f"by {signal.Signals(signum).name}:" in err
    (run_dir,) = [p for p in (tmp_path / "runs").iterdir() if p.name != "_logs"]
    assert glob.glob(str(run_dir / "checkpoint_*.pt"))


@pytest.mark.slow
def test_a_hangup_while_the_run_is_still_starting_is_no_failure(tmp_path):
    code, out, err = interrupt_sweep(tmp_path, signal.SIGHUP, lambda log: True)  # its log exists: it was started
    check_interrupted(code, out, err)
    assert "by SIGHUP:" in err


def test_the_start_figure_gives_where_forward_attempts_start_per_tenth_of_the_budget(tmp_path):
    runs = reproduce.main(
        ["--figure", "door-auxiliary", "--scale", "cpu", "--variants", "ibc", "naive", "--seeds", "1", "--dry-run"]
    )
    tenth = runs[0].total_timesteps // 10
    threshold = envs_reset_free.get_task("SawyerDoor").threshold_f
    args = reproduce.Args(figure="door-auxiliary", from_dir=(str(tmp_path),), figures_dir=str(tmp_path / "out"))
    os.makedirs(args.figures_dir)
    header = "step,mode,succeeded,length," + ",".join(f"{e}_{i}" for e in ("start", "end") for i in range(3))
    # first tenth: two forward attempts from the shut door (one reached its goal), one from 0.2 away
    # (reached), one from 0.25 away met at its first step (a start, but not among those that ran), and an
    # auxiliary attempt, which is no forward start; second tenth: one from 0.1 away
    rows = [
        (300, "forward", 0, 300, 0.0),
        (400, "auxiliary", 1, 100, 0.3),
        (700, "forward", 1, 300, threshold / 2),
        (900, "forward", 1, 200, 0.2),
        (901, "forward", 1, 1, 0.25),
        (tenth + 5, "forward", 0, 300, 0.1),
    ]
    text = header + ",start_to_rho0\n" + "".join(f"{s},{m},{ok},{n}" + ",0" * 6 + f",{d}\n" for s, m, ok, n, d in rows)
    (tmp_path / f"{runs[0].name}.attempts.csv").write_text(text)
    (tmp_path / f"{runs[1].name}.attempts.csv").write_text("step,mode,succeeded,length\n300,forward,0,300\n")
    lines = figures.plot_attempt_starts(runs, args)
    assert os.path.exists(tmp_path / "out" / "door-auxiliary_starts.png")
    assert f"\n### `{runs[1].name}`\n" not in lines  # an attempts.csv without the start columns: no panel
    table = lines[lines.index(f"\n### `{runs[0].name}`\n") + 1 :]
    rest = " — |" * 8
    assert table[2:] == [
        "| forward starts at ρ_0 | 0.50 | 0.00 |" + rest,
        f"| median distance to ρ_0 | {(threshold / 2 + 0.2) / 2:.3f} | 0.100 |"
        + rest,  # of 0, threshold / 2, 0.2, 0.25
        "| reached the goal, from ρ_0 | 0.50 (n=2) | — |" + rest,
        "| reached the goal, from elsewhere | 1.00 (n=1) | 0.00 (n=1) |" + rest,
    ]
    assert figures.plot_attempt_starts(runs[1:], args) == []


def test_several_from_folders_give_each_run_the_logs_of_the_first_that_holds_its_eval_csv(tmp_path, capsys):
    grid = "--figure earl --scale cpu --env-ids SawyerDoor --variants ibc naive --seeds 1".split()
    ibc, naive = reproduce.main(grid + ["--dry-run"])
    first, second = tmp_path / "first", tmp_path / "second"
    for folder in (first, second):
        folder.mkdir()
    (second / f"{ibc.name}.csv").write_text("step,success_rate\n0,0.25\n")
    (first / f"{naive.name}.csv").write_text("step,success_rate\n0,0.5\n")
    (second / f"{naive.name}.csv").write_text("step,success_rate\n0,0.75\n")  # the first folder's copy wins
    args = reproduce.Args(from_dir=(str(first), str(second)))
    assert logs.log_path(ibc.name, args, "attempts.csv") == str(second / f"{ibc.name}.attempts.csv")
    assert logs.log_path(naive.name, args, "eval.csv") == str(first / f"{naive.name}.csv")
    capsys.readouterr()
    reproduce.main(grid + ["--plot", "--from", str(first), str(second), "--figures-dir", str(tmp_path)])
    table = (tmp_path / "earl.md").read_text()
    assert f"| `{ibc.name}` | 0 |" in table and f"| `{naive.name}` | 0 |" in table
    assert "0.50 (0)" in table and "0.25 (0)" in table and "0.75" not in table
    capsys.readouterr()
    with pytest.raises(SystemExit):  # no run of this variant in either folder: the message names both
        reproduce.main(
            ["--figure", "earl", "--variants", "ibc-no-auxiliary", "--plot", "--from", str(first), str(second)]
        )
    assert f"in {first}/<run-name>.csv or {second}/<run-name>.csv;" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        reproduce.main(["--figure", "earl", "--plot", "--from", str(first), str(tmp_path / "absent")])
    assert f"--from {tmp_path / 'absent'}: no such directory" in capsys.readouterr().err
