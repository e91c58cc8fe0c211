"""benchmarks/earl_campaign.sh and benchmarks/c_study.sh: the order of their sweeps, the torch
threads per run (THREADS), and that reproduce accepts every call they make (run through a stand-in
for the venv's python that logs each call and, where asked, hands it to reproduce with --dry-run,
so nothing trains)."""

import os
import subprocess
import sys

import pytest
from helpers import ROOT


def run_script(tmp_path, *args, threads=None, dry_run=False):
    """Run a campaign script with PYTHON pointing at a wrapper that logs each call's arguments and,
    with dry_run, hands them to this interpreter with --dry-run; returns (the calls, the process)."""
    calls = tmp_path / "calls.log"
    wrapper = tmp_path / "python"
    run = f'exec {sys.executable} "$@" --dry-run' if dry_run else "true"
    wrapper.write_text(f'#!/usr/bin/env bash\necho "$*" >> {calls}\n{run}\n')
    wrapper.chmod(0o755)
    env = dict(os.environ, PYTHON=str(wrapper))
    env.pop("THREADS", None)
    if threads is not None:
        env["THREADS"] = threads
    proc = subprocess.run(["bash", *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    lines = calls.read_text().splitlines() if calls.exists() else []
    return lines, proc


@pytest.mark.parametrize("threads", [None, pytest.param("2", marks=pytest.mark.slow)])
def test_earl_campaign_runs_its_sweeps_in_order_with_threads_per_run(threads, tmp_path):
    script = os.path.join(ROOT, "benchmarks", "earl_campaign.sh")
    calls, proc = run_script(tmp_path, script, "SawyerDoor", threads=threads, dry_run=threads is not None)
    assert proc.returncode == 0, proc.stderr
    assert [c.split("--variants ")[1] for c in calls] == [
        "ibc naive --seeds 1",
        "ibc --seeds 2",
        "naive-eval-goals --seeds 1",
        "ibc --seeds 3",
        "naive --seeds 2",
    ]
    for call in calls:
        assert call.startswith("-m benchmarks.reproduce --figure earl --scale cpu --env-ids SawyerDoor --workers 1 ")
        assert f"--threads-per-run {threads or 1} " in call
    if threads is not None:  # reproduce took every call: the dry runs printed their grids
        assert "SawyerDoor__naive-eval-goals__cpu__s1" in proc.stdout


def test_earl_campaign_without_a_task_names_its_usage(tmp_path):
    calls, proc = run_script(tmp_path, os.path.join(ROOT, "benchmarks", "earl_campaign.sh"))
    assert proc.returncode != 0 and calls == []
    assert "usage: bash benchmarks/earl_campaign.sh SawyerDoor|TabletopManipulation" in proc.stderr


def test_c_study_runs_seed_by_seed_with_threads_per_run(tmp_path):
    calls, proc = run_script(tmp_path, os.path.join(ROOT, "benchmarks", "c_study.sh"), threads="2")
    assert proc.returncode == 0, proc.stderr
    assert calls == [
        f"-m benchmarks.reproduce --figure c-study --scale cpu --workers 1 --threads-per-run 2 --seeds {seed}"
        for seed in (1, 2, 3)
    ]
