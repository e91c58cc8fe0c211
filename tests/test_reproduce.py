"""benchmarks/reproduce.py: the grids behind the paper's figures, and tiny sweeps end to end
through the local executor and through submitit's local executor."""

import csv
import os

import pytest

import envs_reset_free
from benchmarks import reproduce

TINY = ("--critic-hidden-dim 32 --actor-hidden-dim 32 --batch-size 32 --curriculum-pool-size 20 "
        "--num-curriculum-goals 5 --curriculum-update-frequency 2 --eval-frequency 100 --num-eval-episodes 2 "
        "--learning-starts 100 --random-steps 50 --log-frequency 100")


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


def check_sweep(tmp_path, executor_flags):
    argv = ["--env-ids", "PointUMaze", "TabletopManipulation", "--variants", "ibc", "naive", "--seeds", "1", "2",
            "--total-timesteps", "150", f"--extra-flags={TINY}", "--runs-dir", str(tmp_path / "runs"),
            "--figures-dir", str(tmp_path / "figures")]
    runs = reproduce.main(argv + executor_flags)
    assert len(runs) == 8
    for r in runs:
        with open(tmp_path / "runs" / r.name / "eval.csv") as f:
            rows = list(csv.DictReader(f))
        assert int(rows[-1]["step"]) == 150
    assert all(reproduce.is_finished(r, str(tmp_path / "runs")) for r in runs)
    reproduce.main(argv + ["--plot"])
    assert (tmp_path / "figures" / "ablation.png").stat().st_size > 10_000
    table = (tmp_path / "figures" / "ablation.md").read_text()
    assert "## PointUMaze" in table and "## TabletopManipulation" in table and "(n=2)" in table
    reproduce.main(argv + ["--plot", "--figure", "auxiliary-ratio"])  # the same runs, the other metric
    assert "Auxiliary attempt ratio" in (tmp_path / "figures" / "auxiliary-ratio.md").read_text()
    return argv


@pytest.mark.slow
def test_local_sweep_end_to_end_and_a_rerun_skips_finished_runs(tmp_path, capsys):
    argv = check_sweep(tmp_path, ["--workers", "2"])
    capsys.readouterr()
    reproduce.main(argv)
    assert "8 runs, 8 already finished, 0 to run" in capsys.readouterr().out


@pytest.mark.slow
def test_submitit_sweep_with_its_local_executor(tmp_path):
    pytest.importorskip("submitit")
    check_sweep(tmp_path, ["--executor", "slurm", "--slurm-cluster", "local", "--timeout-min", "10"])
    assert (tmp_path / "runs" / "_submitit").exists()
