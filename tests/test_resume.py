"""Exact resume: N steps straight equal N/2 steps, a stop, a resume and N/2 more, bit for bit --
losses, evaluations, replay buffers, networks, optimizers, env state and every RNG."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from helpers import ROOT, TINY, TINY_KW, read_attempts, read_events, read_scalars

import ibc_c_learning
import ibc_sac_continuous
import run_bookkeeping

TOTAL = 400
TIMING_TAGS = {"charts/SPS", "curriculum/update_seconds"}


def train(module, name, total, **kw):
    args = module.Args(run_name=name, total_timesteps=total, **({"checkpoint_frequency": 10**6} | TINY_KW | kw))
    return module.train(args)


def flatten(x, prefix=""):
    """(path, leaf) pairs of a nested checkpoint."""
    if isinstance(x, dict):
        for k, v in x.items():
            yield from flatten(v, f"{prefix}/{k}")
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            yield from flatten(v, f"{prefix}/{i}")
    else:
        yield prefix, x


def assert_same_checkpoint(a, b):
    fa, fb = dict(flatten(a)), dict(flatten(b))
    assert fa.keys() == fb.keys()
    for k in fa:
        if k.endswith("/elapsed") or "/args/" in k:
            continue
        x, y = fa[k], fb[k]
        if isinstance(x, (torch.Tensor, np.ndarray)):
            assert torch.equal(torch.as_tensor(x), torch.as_tensor(y)), k
        elif isinstance(x, float) and np.isnan(x):
            assert np.isnan(y), k
        else:
            assert x == y, k


def eval_rows(run_dir):
    with open(os.path.join(run_dir, "eval.csv")) as f:
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(f)]


def scalars(run_dir):
    return {tag: values for tag, values in read_scalars(run_dir).items() if tag not in TIMING_TAGS}


def start_long_run(tmp_path, extra_flags, until_step):
    """ibc_sac_continuous.py on PointUMaze with a budget it never reaches, run as a subprocess and
    read until its progress line passes ``until_step``: (process, command, environment)."""
    flags = (
        TINY
        + ["--env-id", "PointUMaze", "--total-timesteps", "100000", "--run-name", "job", "--log-frequency", "100"]
        + extra_flags
    )
    env = dict(os.environ, MUJOCO_GL="egl", PYTHONPATH=ROOT, PYTHONUNBUFFERED="1")
    cmd = [sys.executable, os.path.join(ROOT, "ibc_sac_continuous.py")] + flags
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    for line in proc.stdout:
        if line.startswith("step") and int(line.split()[1].split("/")[0]) >= until_step or time.time() > deadline:
            break
    return proc, cmd, env


def stop_inside(run_dir, mode):
    """A step in the middle of the first ``mode`` attempt after the learning starts."""
    start = 0
    for m, _, n in read_attempts(run_dir):
        if m == mode and n >= 3 and start > TINY_KW["learning_starts"] and start + n < TOTAL - 20:
            return start + n // 2
        start += n
    pytest.skip(f"no {mode} attempt to stop inside")


CASES = [
    (ibc_sac_continuous, "FetchReach", "auxiliary"),
    (ibc_sac_continuous, "TabletopManipulation", "forward"),
    (ibc_c_learning, "PointUMaze", "auxiliary"),
    (ibc_c_learning, "TabletopManipulation", "forward"),
]


@pytest.mark.slow
@pytest.mark.parametrize("module, env_id, mode", CASES, ids=[f"{m.__name__}-{e}-{k}" for m, e, k in CASES])
def test_resume_is_bit_identical(tmp_path, monkeypatch, module, env_id, mode):
    monkeypatch.chdir(tmp_path)
    kw = dict(env_id=env_id) | ({"curriculum": True} if module is ibc_c_learning else {})
    train(module, "straight", TOTAL, **kw)
    stop = stop_inside("runs/straight", mode)
    train(module, "split", stop, **kw)
    ckpts = sorted(os.listdir("runs/split"))
    assert f"checkpoint_{stop:012d}.pt" in ckpts
    train(module, "split", TOTAL, **kw)
    a = run_bookkeeping.load_checkpoint(f"runs/straight/checkpoint_{TOTAL:012d}.pt")
    b = run_bookkeeping.load_checkpoint(f"runs/split/checkpoint_{TOTAL:012d}.pt")
    assert_same_checkpoint(a, b)
    assert eval_rows("runs/straight") == eval_rows("runs/split")
    assert scalars("runs/straight") == scalars("runs/split")
    assert read_attempts("runs/straight") == read_attempts("runs/split")
    assert len([f for f in os.listdir("runs/split") if f.startswith("checkpoint") and f.endswith(".pt")]) == 2


def test_contradicting_flags_are_refused_and_a_run_may_be_extended(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train(ibc_sac_continuous, "r", 300, env_id="PointUMaze")
    base = ibc_sac_continuous.Args(run_name="r", env_id="PointUMaze", total_timesteps=400, **TINY_KW)
    assert ibc_sac_continuous.check_args(base) == []  # a longer budget extends the run
    other = ibc_sac_continuous.Args(run_name="r", env_id="TabletopManipulation", total_timesteps=400, **TINY_KW)
    (err,) = [e for e in ibc_sac_continuous.check_args(other) if "contradicts" in e]
    assert "--env-id TabletopManipulation contradicts PointUMaze" in err
    shorter = ibc_sac_continuous.Args(run_name="r", env_id="PointUMaze", total_timesteps=200, **TINY_KW)
    assert any("never shortened" in e for e in ibc_sac_continuous.check_args(shorter))


def test_checkpoints_load_with_weights_only_and_a_torn_write_leaves_the_last_one(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train(ibc_sac_continuous, "w", 300, env_id="PointUMaze", checkpoint_frequency=100)
    names = sorted(f for f in os.listdir("runs/w") if f.startswith("checkpoint") and f.endswith(".pt"))
    assert names == ["checkpoint_000000000200.pt", "checkpoint_000000000300.pt"]  # the last two
    torch.load("runs/w/" + names[-1], weights_only=True)
    with open("runs/w/checkpoint_000000000400.pt.tmp", "wb") as f:  # a write killed half-way
        f.write(b"\x00" * 100)
    assert run_bookkeeping.latest_checkpoint("runs/w").endswith(names[-1])


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGUSR1])  # SIGTERM: test_reliability's signal test
def test_a_scheduler_signal_checkpoints_and_the_same_command_resumes(tmp_path, sig):
    proc, cmd, env = start_long_run(tmp_path, [], 300)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err[-2000:]
    assert "run the same command to resume" in out
    (ckpt,) = [f for f in os.listdir(tmp_path / "runs" / "job") if f.startswith("checkpoint") and f.endswith(".pt")]
    step = int(ckpt[len("checkpoint_") : -3])
    res = subprocess.run(
        cmd + ["--total-timesteps", str(step + 200)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr[-2000:]
    resume_lines = [line for line in res.stdout.splitlines() if line.startswith("resuming")]
    assert resume_lines == [f"resuming runs/job from step {step} ({ckpt})"]
    sc, _, _ = read_events(tmp_path)
    steps = [s for s, _ in sc["charts/forward_attempt_success"]]
    assert steps == sorted(set(steps)), "no duplicate points after the resume"


def test_a_resumed_csv_keeps_only_complete_rows_before_the_checkpoint(tmp_path):
    """A kill can cut the last line of a csv log half-way ('48' of '4812,...'): it is dropped,
    as are the rows the killed run wrote after its checkpoint."""
    path = str(tmp_path / "attempts.csv")
    header = "step,mode,succeeded,length"
    with open(path, "w") as f:
        f.write(header + "\n10,forward,1,10\n30,auxiliary,0,20\n35,forward,1,5\n4")
    with run_bookkeeping.open_csv(path, header, 31) as f:
        f.write("36,forward,0,6\n")
    assert open(path).read() == header + "\n10,forward,1,10\n30,auxiliary,0,20\n36,forward,0,6\n"


def test_a_run_checkpointed_by_another_checkpoint_format_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    train(ibc_sac_continuous, "old", 300, env_id="PointUMaze", checkpoint_frequency=100)
    config = json.load(open("runs/old/run_config.json"))
    del config["checkpoint_format"]  # what a run started before the format was recorded holds
    json.dump(config, open("runs/old/run_config.json", "w"))
    args = ibc_sac_continuous.Args(run_name="old", env_id="PointUMaze", total_timesteps=400, **TINY_KW)
    (err,) = run_bookkeeping.check_resume(args)
    assert "checkpoint format 1" in err and "choose another --run-name" in err


@pytest.mark.slow
def test_a_killed_run_resumes_with_every_attempt_row_up_to_its_checkpoint(tmp_path):
    """SIGKILL gives no chance to close the logs: the checkpoint itself must have put the csv
    rows it counts on disk, and the resumed run continues them without a gap or a duplicate."""
    proc, cmd, env = start_long_run(tmp_path, ["--checkpoint-frequency", "100"], 350)
    proc.kill()
    proc.communicate(timeout=60)
    run_dir = tmp_path / "runs" / "job"
    step = run_bookkeeping.checkpoint_step(run_bookkeeping.latest_checkpoint(str(run_dir)))
    assert step >= 300
    ckpt = run_bookkeeping.load_checkpoint(run_bookkeeping.latest_checkpoint(str(run_dir)))
    counted = len(ckpt["run"]["log"]["recent_modes"])  # attempts the checkpoint knows of
    with open(run_dir / "attempts.csv") as f:
        header, *lines = f.read().split("\n")
    on_disk = [line for line in lines if line.count(",") == header.count(",") and int(line.split(",")[0]) <= step]
    assert len(on_disk) == counted, "rows the checkpoint counts are missing from attempts.csv"
    res = subprocess.run(
        cmd + ["--total-timesteps", str(step + 200)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr[-2000:]
    steps = [int(line.split(",")[0]) for line in open(run_dir / "attempts.csv").read().splitlines()[1:]]
    assert steps == sorted(steps) and len(read_attempts(str(run_dir))) == len(steps) > counted
