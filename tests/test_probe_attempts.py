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
    # each attempt ended where the next began (no hard reset in these steps)
    by_start = sorted(records, key=lambda r: r["start"])
    for r, after in zip(by_start, by_start[1:]):
        assert r["step"] == after["start"]
        assert (r["phi_f_end"], r["phi_a_end"]) == (after["phi_f"], after["phi_a"])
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


def test_the_summary_says_how_far_apart_phi_f_and_phi_a_were_where_forward_attempts_started():
    """Where both goal maps name points of one space (Fetch: block and gripper), the summary gives
    their distance at each forward start; where they do not (Tabletop: 4 and 2 coordinates), none."""
    record = dict(mode="forward", succeeded=False, length=50, goal=[1.3, 0.75, 0.425])
    gaps = (0.05, 0.3, 0.6)  # the gripper this far above the block
    records = [record | dict(phi_f=[1.3, 0.75, 0.425], phi_a=[1.3, 0.75, 0.425 + g]) for g in gaps]
    lines = probe_attempts.summary(records, envs_reset_free.get_task("FetchPush"))
    assert "phi_a to phi_f at the start median 0.300, 10-90th percentile 0.100-0.540; 1 of 3 within 0.1" in "\n".join(
        lines
    )
    ended = [r | dict(phi_f_end=r["phi_f"], phi_a_end=np.add(r["phi_a"], [0, 0, 0.5]).tolist()) for r in records]
    assert "phi_a to phi_f at the end" not in "\n".join(lines)  # a probe that did not record ends says nothing
    assert "phi_a, median of each coordinate, at the start [1.3, 0.75, 0.725]\n" in "\n".join(lines) + "\n"
    assert (
        "phi_a to phi_f at the end median 0.800, 10-90th percentile 0.600-1.040; 0 of 3 within 0.1; "
        "phi_a moved a median 0.500 from where it started"
    ) in "\n".join(probe_attempts.summary(ended, envs_reset_free.get_task("FetchPush")))
    assert (  # where the gripper was: the median of each coordinate (here, 0.5 m higher at the end)
        "phi_a, median of each coordinate, at the start [1.3, 0.75, 0.725], at the end [1.3, 0.75, 1.225]"
    ) in "\n".join(probe_attempts.summary(ended, envs_reset_free.get_task("FetchPush")))
    tabletop = [record | dict(phi_f=[0.0, 0.0, 1.0, 1.0], phi_a=[0.0, 0.0, 0.0, 0.0], goal=[1.0, 1.0, 1.0, 1.0])]
    assert not any(
        "phi_a to phi_f" in line
        for line in probe_attempts.summary(tabletop, envs_reset_free.get_task("TabletopManipulation"))
    )
