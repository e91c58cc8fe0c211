"""Reproduce the paper's figures: expand a figure into runs (env x variant x seed), run them, plot them.

    python -m benchmarks.reproduce --figure ablation --scale cpu --env-ids PointUMaze --seeds 1 2 3 --workers 2
    python -m benchmarks.reproduce --figure ablation --scale cpu --env-ids PointUMaze --seeds 1 2 3 --plot
    python -m benchmarks.reproduce --figure main --dry-run            # print the commands only

Every run has a fixed name, ``<env>__<variant>__<scale>__s<seed>`` (plus a short hash of any
``--extra-flags``), so running the same command again skips the runs that finished (their
``eval.csv`` reaches the budget) and resumes the others from their last checkpoint.  Each run writes its output to
``<runs-dir>/_logs/<run-name>.log``; a failed run is reported with the tail of its log and the
others keep going.

``--scale paper`` is the paper's Table 2 with the task budgets (1e6-2e6 steps; a GPU's work).
``--scale cpu`` is a reduced setting for a 2-core CPU: 2x256 MLPs for actor and critic, batch
256, the task table's ``cpu_total_timesteps`` (PointUMaze 1e5 steps) and an evaluation every 5000
steps; everything else stays at the paper's values.

Executors: ``local`` (a pool of ``--workers`` processes; with GPUs visible, they are handed out
round-robin through CUDA_VISIBLE_DEVICES) and ``slurm`` (through submitit, an optional
dependency: ``pip install submitit``; one array job, requeued on preemption or time-out).

``--plot`` reads the runs' ``eval.csv`` files and writes ``<figures-dir>/<figure>.png`` (success
rate against env steps, mean over seeds with a 95 % bootstrap band, one panel per env) and
``<figures-dir>/<figure>.md`` (mean and 95 % CI at fixed fractions of the budget).
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np
import tyro

import envs_reset_free
import run_bookkeeping

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# variant -> (script, flags); the names are the scripts' own variant names (their default run names)
VARIANTS = {
    "ibc": ("ibc_sac_continuous.py", []),
    "ibc-no-bidirectional": ("ibc_sac_continuous.py", ["--no-curriculum"]),
    "naive": ("ibc_sac_continuous.py", ["--no-curriculum", "--no-auxiliary"]),
    "fbrl": ("ibc_sac_continuous.py", ["--always-auxiliary", "--no-curriculum"]),
    "oracle": ("ibc_sac_continuous.py", ["--oracle"]),
    "c-learning": ("ibc_c_learning.py", []),
    "c-learning-curriculum": ("ibc_c_learning.py", ["--curriculum"]),
}
VARIANT_LABELS = {
    "ibc": "IBC", "ibc-no-bidirectional": "IBC w/o bidirectional", "naive": "w/o bidirectional & auxiliary (naive)",
    "fbrl": "FBRL", "oracle": "oracle RL", "c-learning": "IBC with C-learning",
    "c-learning-curriculum": "IBC with C-learning + curriculum",
}
# the paper's figures: (variants, env ids)
PRESETS = {
    "main": (["ibc"], list(envs_reset_free.ENV_IDS)),
    "ablation": (["ibc", "ibc-no-bidirectional", "naive", "fbrl", "oracle"], list(envs_reset_free.ENV_IDS)),
    "reward-free": (["c-learning", "c-learning-curriculum"], list(envs_reset_free.ENV_IDS)),
    "auxiliary-ratio": (["ibc"], list(envs_reset_free.ENV_IDS)),
    # not a figure of the paper: the two tasks where other groups published numbers (EARL's)
    "earl": (["ibc", "naive"], ["SawyerDoor", "TabletopManipulation"]),
}
# exit codes of a run stopped by a signal (it checkpointed and resumes): SIGINT, SIGUSR1, SIGUSR2, SIGTERM
INTERRUPTED = {130, 138, 140, 143}
CPU_FLAGS = ["--critic-hidden-dim", "256", "--critic-hidden-depth", "2", "--actor-hidden-dim", "256",
             "--actor-hidden-depth", "2", "--batch-size", "256", "--eval-frequency", "5000"]


@dataclass
class Args:
    figure: Literal["main", "ablation", "reward-free", "auxiliary-ratio", "earl"] = "ablation"
    """which figure of the paper (or 'earl': IBC and naive RL on the two EARL tasks): its preset gives the variants and env ids"""
    env_ids: Optional[list[str]] = None
    """override the preset's env ids"""
    variants: Optional[list[str]] = None
    """override the preset's variants (ibc, ibc-no-bidirectional, naive, fbrl, oracle, c-learning, c-learning-curriculum)"""
    seeds: list[int] = dataclasses.field(default_factory=lambda: [1, 2, 3, 4, 5])
    """seeds of every (env, variant)"""
    scale: Literal["paper", "cpu"] = "paper"
    """'paper': Table 2 and the task budgets; 'cpu': 2x256 networks, batch 256, the task table's CPU budgets"""
    total_timesteps: Optional[int] = None
    """override the budget of every run"""
    extra_flags: str = ""
    """flags passed through to every run, as one string, e.g. "--bf16 --num-eval-episodes 10" """
    executor: Literal["local", "slurm"] = "local"
    """'local': a pool of --workers processes here; 'slurm': one submitit array job"""
    workers: int = 1
    """local executor: runs at the same time"""
    threads_per_run: Optional[int] = None
    """local executor: torch threads of each run (default: cores / workers)"""
    allow_other_commit: bool = False
    """resume runs that were started by another git commit of this code (refused by default, so that
    a campaign's runs are made by one version of the code from their first step to their last)"""
    runs_dir: str = "runs"
    """where the runs write (the scripts' runs/ directory; the harness runs them from its parent)"""
    figures_dir: str = "figures"
    """where --plot writes the figure and its table"""
    dry_run: bool = False
    """print the commands and exit"""
    plot: bool = False
    """plot the runs that exist (no training)"""
    timeout_min: int = 24 * 60
    """slurm: time limit of one task, minutes"""
    partition: Optional[str] = None
    """slurm: partition"""
    gpus_per_task: int = 1
    """slurm: GPUs per task"""
    slurm_cluster: Optional[str] = None
    """submitit cluster override ('local' or 'debug' runs the array without slurm, for tests)"""


@dataclass(frozen=True)
class Run:
    env_id: str
    variant: str
    seed: int
    name: str
    command: tuple
    total_timesteps: int


def expand(args: Args) -> list[Run]:
    """The grid of runs behind a figure."""
    variants, env_ids = PRESETS[args.figure]
    variants, env_ids = args.variants or variants, args.env_ids or env_ids
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown variant {v!r}; valid variants: {', '.join(VARIANTS)}")
    extra = shlex.split(args.extra_flags)
    suffix = "__" + hashlib.sha1(" ".join(extra).encode()).hexdigest()[:6] if extra else ""
    runs = []
    for env_id in env_ids:
        task = envs_reset_free.get_task(env_id)
        budget = args.total_timesteps or (task.cpu_total_timesteps if args.scale == "cpu" else task.total_timesteps)
        for variant in variants:
            script, flags = VARIANTS[variant]
            for seed in args.seeds:
                name = f"{env_id}__{variant}__{args.scale}__s{seed}{suffix}"
                cmd = [sys.executable, os.path.join(ROOT, script), "--env-id", env_id, "--seed", str(seed),
                       "--run-name", name, "--total-timesteps", str(budget), *flags,
                       *(CPU_FLAGS if args.scale == "cpu" else []), *extra]
                runs.append(Run(env_id, variant, seed, name, tuple(cmd), budget))
    return runs


def read_eval_csv(path: str) -> dict:
    """Columns of an eval.csv as float arrays ({} if it does not exist)."""
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in (rows[0] if rows else [])}


def is_finished(run: Run, runs_dir: str) -> bool:
    cols = read_eval_csv(os.path.join(runs_dir, run.name, "eval.csv"))
    return bool(cols) and len(cols["step"]) > 0 and cols["step"][-1] >= run.total_timesteps


def run_one(run: Run, runs_dir: str, env_vars: dict | None = None) -> int:
    """Run one training run to its end; its output goes to its own log file (appended, so a
    resumed run keeps the earlier part).  A run cut short resumes from its last checkpoint: the
    scripts do that when the same command is run again.  Returns the exit code."""
    workdir = os.path.dirname(os.path.abspath(runs_dir))
    if os.path.basename(os.path.abspath(runs_dir)) != "runs":
        raise ValueError(f"--runs-dir must be a folder named 'runs' (the scripts write there), got {runs_dir!r}")
    if is_finished(run, runs_dir):
        return 0
    run_dir = os.path.join(runs_dir, run.name)
    if os.path.exists(run_dir) and not glob.glob(os.path.join(run_dir, "checkpoint_*.pt")):
        shutil.rmtree(run_dir)  # cut short before its first checkpoint: nothing to resume, start again
    os.makedirs(os.path.join(runs_dir, "_logs"), exist_ok=True)
    with open(os.path.join(runs_dir, "_logs", f"{run.name}.log"), "a") as log:
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env_vars or {}))
        return subprocess.run(list(run.command), cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT).returncode


def other_commit_runs(runs: list[Run], runs_dir: str) -> list[str]:
    """Runs that would resume from a checkpoint written by another git commit of this code (or by
    an unknown one), one line each."""
    current = run_bookkeeping.code_version(__file__)["git_commit"]
    lines = []
    for run in runs:
        config = os.path.join(runs_dir, run.name, "run_config.json")
        if is_finished(run, runs_dir) or not os.path.exists(config):
            continue
        with open(config) as f:
            started_by = json.load(f).get("git_commit")
        if started_by != current:
            lines.append(f"{run.name} was started by commit {started_by or 'unknown'}, this code is {current or 'unknown'}")
    return lines


def log_tail(run: Run, runs_dir: str, n: int = 8) -> str:
    path = os.path.join(runs_dir, "_logs", f"{run.name}.log")
    if not os.path.exists(path):
        return "(no log)"
    with open(path) as f:
        return "".join(f.readlines()[-n:])


def run_local(runs: list[Run], args: Args) -> list[Run]:
    """A pool of --workers processes.  Returns the failed runs."""
    todo = [r for r in runs if not is_finished(r, args.runs_dir)]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run with {args.workers} workers",
          flush=True)
    threads = args.threads_per_run or max(1, (os.cpu_count() or 1) // args.workers)
    gpus = [g for g in os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if g]
    if not gpus:
        try:
            import torch

            gpus = [str(i) for i in range(torch.cuda.device_count())]
        except ImportError:
            gpus = []
    state = {"done": 0, "running": 0, "failed": [], "interrupted": []}
    stopping = threading.Event()  # a signal reached the runs: start no new one
    start = time.time()

    def status():
        done = state["done"] + len(state["failed"])
        eta = (time.time() - start) / done * (len(todo) - done) if done else float("nan")
        eta_text = f"{eta / 60:.0f} min" if eta == eta else "?"
        print(f"[reproduce] done {state['done']} | running {state['running']} | failed {len(state['failed'])} | "
              f"left {len(todo) - done - state['running']} | ETA {eta_text}", flush=True)

    def work(i_run):
        i, run = i_run
        if stopping.is_set():
            return
        env_vars = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
        if gpus:
            env_vars["CUDA_VISIBLE_DEVICES"] = gpus[i % len(gpus)]
        state["running"] += 1
        code = run_one(run, args.runs_dir, env_vars)
        state["running"] -= 1
        if code == 0:
            state["done"] += 1
        elif code in INTERRUPTED:
            stopping.set()
            state["interrupted"].append(run)
            print(f"[reproduce] {run.name} stopped by a signal (exit {code}); it resumes when this command is run "
                  "again. No new run is started.", flush=True)
            return
        else:
            state["failed"].append(run)
            print(f"[reproduce] FAILED {run.name} (exit {code}); log tail:\n{log_tail(run, args.runs_dir)}", flush=True)
        status()

    with ThreadPoolExecutor(args.workers) as pool:
        list(pool.map(work, enumerate(todo)))
    if stopping.is_set():
        unfinished = [r.name for r in todo if not is_finished(r, args.runs_dir)]
        print(f"[reproduce] interrupted: {len(unfinished)} of {len(todo)} runs did not finish; the same command "
              "resumes them", flush=True)
        sys.exit(3)
    return state["failed"]


class _SlurmTask:
    """One array task: the run, resubmitted by submitit on preemption or time-out."""

    def __init__(self, run: Run, runs_dir: str):
        self.run, self.runs_dir = run, runs_dir

    def __call__(self) -> int:
        code = run_one(self.run, self.runs_dir)
        if code in INTERRUPTED:  # checkpointed on the scheduler's signal; the requeued task resumes it
            return code
        if code != 0:
            raise RuntimeError(f"{self.run.name} exited {code}:\n{log_tail(self.run, self.runs_dir)}")
        return code

    def checkpoint(self):  # submitit calls this on preemption / time-out: requeue the same run
        import submitit

        return submitit.helpers.DelayedSubmission(_SlurmTask(self.run, self.runs_dir))  # resumes from its checkpoint


def run_slurm(runs: list[Run], args: Args) -> list[Run]:
    try:
        import submitit
    except ImportError:
        sys.exit("error: --executor slurm needs submitit: pip install submitit")
    todo = [r for r in runs if not is_finished(r, args.runs_dir)]
    executor = submitit.AutoExecutor(folder=os.path.join(args.runs_dir, "_submitit"), cluster=args.slurm_cluster)
    params = dict(timeout_min=args.timeout_min)
    if executor.cluster == "slurm":
        params.update(slurm_partition=args.partition, gpus_per_node=args.gpus_per_task, tasks_per_node=1)
    executor.update_parameters(**{k: v for k, v in params.items() if v is not None})
    jobs = executor.submit_array([_SlurmTask(r, args.runs_dir) for r in todo])
    print(f"submitted {len(jobs)} runs as one array job ({executor.cluster})", flush=True)
    failed = []
    for run, job in zip(todo, jobs):
        try:
            job.result()
        except Exception as err:  # noqa: BLE001 -- report and keep going
            print(f"[reproduce] FAILED {run.name}: {err}", flush=True)
            failed.append(run)
    return failed


def bootstrap_ci(values: np.ndarray) -> tuple:
    """Mean and 95 % bootstrap CI over seeds (the mean itself when fewer than 2 seeds)."""
    m = float(np.mean(values))
    if len(values) < 2 or np.all(values == values[0]):
        return m, m, m
    from scipy.stats import bootstrap

    res = bootstrap((values,), np.mean, confidence_level=0.95, n_resamples=2000, random_state=0, method="percentile")
    return m, float(res.confidence_interval.low), float(res.confidence_interval.high)


def plot(runs: list[Run], args: Args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the auxiliary-ratio figure plots the share of auxiliary attempts, every other one eval success
    metric, label = (("auxiliary_ratio", "auxiliary attempt ratio") if args.figure == "auxiliary-ratio"
                     else ("success_rate", "eval success rate"))
    env_ids = list(dict.fromkeys(r.env_id for r in runs))
    variants = list(dict.fromkeys(r.variant for r in runs))
    fig, axes = plt.subplots(1, len(env_ids), figsize=(4.2 * len(env_ids), 3.4), squeeze=False)
    table = [f"# {args.figure} ({args.scale} scale)\n",
             f"{label.capitalize()}, mean over seeds [95 % bootstrap CI] (n = seeds with data at that step).\n"]
    for ax, env_id in zip(axes[0], env_ids):
        budget = next(r.total_timesteps for r in runs if r.env_id == env_id)
        marks = [int(budget * f) for f in (0.25, 0.5, 1.0)]
        table += [f"\n## {env_id}\n", "| variant | " + " | ".join(f"{m:,} steps" for m in marks) + " |",
                  "|---|" + "---|" * len(marks)]
        for variant in variants:
            curves = [read_eval_csv(os.path.join(args.runs_dir, r.name, "eval.csv"))
                      for r in runs if r.env_id == env_id and r.variant == variant]
            curves = [c for c in curves if c and metric in c]
            if not curves:
                continue
            # every step some seed reached; a run cut short contributes up to where it got
            steps = sorted(set.union(*(set(c["step"].tolist()) for c in curves)))
            stats = [bootstrap_ci(np.array([c[metric][c["step"] == s][0] for c in curves if s in c["step"]]))
                     for s in steps]
            mean, lo, hi = (np.array(x) for x in zip(*stats)) if stats else (np.array([]),) * 3
            line, = ax.plot(steps, mean, label=f"{VARIANT_LABELS[variant]} (n={len(curves)})")
            ax.fill_between(steps, lo, hi, color=line.get_color(), alpha=0.2)
            cells = []
            for m in marks:
                vals = np.array([c[metric][c["step"] <= m][-1] for c in curves if c["step"][-1] >= m])
                if len(vals):
                    mu, l, h = bootstrap_ci(vals)
                    cells.append(f"{mu:.2f} [{l:.2f}, {h:.2f}] (n={len(vals)})")
                else:
                    cells.append("—")
            table.append(f"| {VARIANT_LABELS[variant]} | " + " | ".join(cells) + " |")
        ax.set_title(env_id)
        ax.set_xlabel("environment steps")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(label)
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    os.makedirs(args.figures_dir, exist_ok=True)
    png = os.path.join(args.figures_dir, f"{args.figure}.png")
    fig.savefig(png, dpi=120)
    with open(os.path.join(args.figures_dir, f"{args.figure}.md"), "w") as f:
        f.write("\n".join(table) + "\n")
    print(f"wrote {png} and {png[:-4]}.md", flush=True)


def main(argv=None):
    args = tyro.cli(Args, args=argv)
    try:
        runs = expand(args)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    if args.workers < 1:
        print(f"error: --workers must be positive, got {args.workers}", file=sys.stderr)
        sys.exit(2)
    if args.threads_per_run is not None and args.threads_per_run < 1:
        print(f"error: --threads-per-run must be positive, got {args.threads_per_run}", file=sys.stderr)
        sys.exit(2)
    if args.dry_run:
        for r in runs:
            print(shlex.join(r.command))
        return runs
    if args.plot:
        plot(runs, args)
        return runs
    other = other_commit_runs(runs, args.runs_dir)
    if other and not args.allow_other_commit:
        for line in other:
            print(f"error: {line}", file=sys.stderr)
        print("error: run the campaign from a worktree at the commit that started it (git worktree add DIR COMMIT), "
              "or pass --allow-other-commit", file=sys.stderr)
        sys.exit(2)
    version = run_bookkeeping.code_version(__file__)
    if version["git_dirty"]:
        print(f"warning: the code has uncommitted changes (commit {version['git_commit']}): "
              "the runs cannot be traced to a commit", file=sys.stderr, flush=True)
    failed = (run_local if args.executor == "local" else run_slurm)(runs, args)
    if failed:
        print(f"{len(failed)} of {len(runs)} runs failed: {', '.join(r.name for r in failed)}", flush=True)
        sys.exit(1)
    return runs


if __name__ == "__main__":
    main()
