"""benchmarks/probe_attempts.py: a run continued from a checkpoint in a scratch copy repeats what
the run did, and each recorded start belongs to the attempt that began there."""

import csv
import json

import numpy as np
import pytest
from helpers import TINY_KW

import envs_reset_free
import ibc_sac_continuous
from benchmarks import probe_attempts


def rows(path, after=0):
    with open(path) as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) > after]


def test_the_probe_repeats_the_run_and_records_where_each_attempt_started(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    flags = dict(env_id="PointUMaze", total_timesteps=600, checkpoint_frequency=300, run_name="probed", seed=3)
    ibc_sac_continuous.train(ibc_sac_continuous.Args(**TINY_KW | flags))
    run_dir = tmp_path / "runs" / "probed"
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    path = probe_attempts.main([str(run_dir), "--checkpoint", "300", "--steps", "300", "--out", str(tmp_path / "p")])
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == before  # the run itself is only read
    copy = tmp_path / "p" / "runs" / "probed"
    # the continuation repeats the run: the same evaluations (but the wall clock) and attempts
    evals = [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows(run_dir / "eval.csv", 300)]
    assert evals and evals == [
        {k: v for k, v in r.items() if k != "wall_seconds"} for r in rows(copy / "eval.csv", 300)
    ]
    attempts = rows(run_dir / "attempts.csv", 300)
    assert attempts == rows(copy / "attempts.csv", 300)
    with open(path) as f:
        records = [json.loads(line) for line in f]
    # every attempt that started after the checkpoint, joined with its row (the one in progress at
    # the checkpoint started before it: no start of its own)
    started_after = [r for r in attempts if int(r["step"]) - int(r["length"]) >= 300]
    assert len(started_after) >= 3
    assert sorted((r["step"], r["mode"], r["succeeded"], r["length"]) for r in records) == [
        (int(r["step"]), r["mode"], r["succeeded"] == "1", int(r["length"])) for r in started_after
    ]
    task = envs_reset_free.get_task("PointUMaze")
    for r in records:
        assert r["start"] == r["step"] - r["length"]
        assert len(r["goal"]) == len(r["phi_f"]) == len(r["phi_a"]) == task.goal_dim
        assert np.all(np.abs(r["phi_f"]) < 10)  # a point in the maze
    out = capsys.readouterr().out
    assert f"{len(records)} attempts from step 300 to 600" in out and "forward: " in out


def test_the_probe_names_the_checkpoints_it_has(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    flags = dict(env_id="PointUMaze", total_timesteps=300, checkpoint_frequency=300, run_name="probed")
    ibc_sac_continuous.train(ibc_sac_continuous.Args(**TINY_KW | flags))
    with pytest.raises(
        SystemExit, match="has no checkpoint_000000000200.pt; its checkpoints: checkpoint_000000000300.pt"
    ):
        probe_attempts.main([str(tmp_path / "runs" / "probed"), "--checkpoint", "200"])
