"""Reproduce the paper's figures: expand a figure into runs (env x variant x seed), run them, plot them.

    python -m benchmarks.reproduce --figure ablation --scale cpu --env-ids PointUMaze --seeds 1 2 3 --workers 2
    python -m benchmarks.reproduce --figure ablation --scale cpu --env-ids PointUMaze --seeds 1 2 3 --plot
    python -m benchmarks.reproduce --figure main --dry-run            # print the commands only

Every run has a fixed name, ``<env>__<variant>__<scale>__s<seed>`` (plus a short hash of any
``--extra-flags``), so running the same command again skips the runs that finished (their
``eval.csv`` reaches the budget) and resumes the others from their last checkpoint.  Each run writes its output to
``<runs-dir>/_logs/<run-name>.log``; a failed run is reported with the tail of its log and the
others keep going.

A run's directory is never deleted wholesale.  A training process holds an exclusive lock on
``<run-dir>/run.lock`` for its whole life (and writes its pid there), so a run that is alive is
refused, not started a second time.  A directory without a checkpoint (a run stopped before its
first one) is cleared only when it holds nothing but the files the scripts write before that
first checkpoint; anything else in it is refused, so no result of another kind is ever lost.

SIGINT (Ctrl-C), SIGTERM and SIGHUP reach the running runs (SIGHUP as SIGTERM): they checkpoint
and exit, no new run starts, and the same command resumes them.  A second signal reaches the runs
as their second one (a second Ctrl-C stops them at once, without waiting for a checkpoint).

``--scale paper`` is the paper's Table 2 with the task budgets (1e6-2e6 steps; a GPU's work).
``--scale cpu`` is a reduced setting for a 2-core CPU: 2x256 MLPs for actor and critic, batch
256, the task table's ``cpu_total_timesteps`` (PointUMaze 1e5 steps) and an evaluation every 5000
steps; everything else stays at the paper's values.

Executors: ``local`` (a pool of ``--workers`` processes; with GPUs visible, they are handed out
round-robin through CUDA_VISIBLE_DEVICES) and ``slurm`` (through submitit, an optional
dependency: ``pip install submitit``; one array job, requeued on preemption or time-out).

``--plot`` reads the runs' ``eval.csv`` files (or, with ``--from DIR``, the files
``DIR/<run-name>.csv`` kept with the figures) and writes ``<figures-dir>/<figure>.png`` (success
rate against env steps, mean over seeds with a 95 % bootstrap band, one panel per env) and
``<figures-dir>/<figure>.md`` (mean and 95 % CI at fixed fractions of the budget).  The 'earl'
figure also draws the success rates other groups published on its two tasks, and its table gives
the mean and range over seeds at 250k, 500k and 1M steps (the evaluation at the step, and each
run's mean over the last 50k steps of evaluations), then the published values.  Where runs
have a ``curriculum.jsonl`` (with ``--from DIR``, ``DIR/<run-name>_curriculum.jsonl``), it also
writes ``<figures-dir>/<figure>_curriculum.png``: per env, one run's curriculum goals at four moments
over the task's geometry and their distances to the targets over the run (``plot_curriculum``).
Where runs have an ``attempts.csv`` (with ``--from DIR``, ``DIR/<run-name>.attempts.csv``), the
table's "Attempts" section gives, per tenth of the budget, how often forward attempts reached
their goal and the auxiliary agent's share (``attempt_summaries``), and, for runs with a
curriculum, its goals' distances to their targets (``curriculum_distances``).

``--export DIR`` copies the runs' logs into DIR under the names ``--from`` reads, to commit a
snapshot of runs that are still going (``export``).
"""

from __future__ import annotations

import dataclasses
import fcntl
import glob
import hashlib
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from fnmatch import fnmatch
from typing import Annotated, Literal, Optional

import numpy as np
import tyro

import envs_reset_free
import run_bookkeeping

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# variant -> (script, flags); the names are the scripts' own variant names (their default run names)
VARIANTS = {
    "ibc": ("ibc_sac_continuous.py", []),
    "ibc-no-bidirectional": ("ibc_sac_continuous.py", ["--no-curriculum"]),
    # not a variant of the paper: the curriculum without the auxiliary agent (the forward agent goes
    # on from wherever its last attempt ended), to tell what the auxiliary agent costs or brings
    "ibc-no-auxiliary": ("ibc_sac_continuous.py", ["--no-auxiliary"]),
    "naive": ("ibc_sac_continuous.py", ["--no-curriculum", "--no-auxiliary"]),
    # naive RL as the EARL benchmark's baseline: forward goals from g_eval only, not from the target list
    "naive-eval-goals": ("ibc_sac_continuous.py", ["--no-curriculum", "--no-auxiliary", "--task-goals", "eval"]),
    "fbrl": ("ibc_sac_continuous.py", ["--always-auxiliary", "--no-curriculum"]),
    "oracle": ("ibc_sac_continuous.py", ["--oracle"]),
    "c-learning": ("ibc_c_learning.py", []),
    "c-learning-curriculum": ("ibc_c_learning.py", ["--curriculum"]),
    # a sensitivity study of c in Eq. (hgg_cost), not a variant of the paper (which uses c = 3)
    "ibc-c0.3": ("ibc_sac_continuous.py", ["--curriculum-c", "0.3"]),
    "ibc-c0": ("ibc_sac_continuous.py", ["--curriculum-c", "0"]),
}
VARIANT_LABELS = {
    "ibc": "IBC",
    "ibc-no-bidirectional": "IBC w/o bidirectional",
    "ibc-no-auxiliary": "IBC w/o auxiliary (not in the paper)",
    "naive": "w/o bidirectional & auxiliary (naive)",
    "naive-eval-goals": "naive, evaluation goals only (as EARL's)",
    "fbrl": "FBRL",
    "oracle": "oracle RL",
    "c-learning": "IBC with C-learning",
    "c-learning-curriculum": "IBC with C-learning + curriculum",
    "ibc-c0.3": "IBC, c = 0.3",
    "ibc-c0": "IBC, c = 0",
}
# the paper's figures: (variants, env ids)
PRESETS = {
    "main": (["ibc"], list(envs_reset_free.ENV_IDS)),
    "ablation": (["ibc", "ibc-no-bidirectional", "naive", "fbrl", "oracle"], list(envs_reset_free.ENV_IDS)),
    "reward-free": (["c-learning", "c-learning-curriculum"], list(envs_reset_free.ENV_IDS)),
    "auxiliary-ratio": (["ibc"], list(envs_reset_free.ENV_IDS)),
    # not a figure of the paper: the two tasks where other groups published numbers (PUBLISHED below),
    # with naive RL as the paper defines it (goals from the target list) and as EARL's baseline does
    "earl": (["ibc", "naive", "naive-eval-goals"], ["SawyerDoor", "TabletopManipulation"]),
    # not a figure of the paper: how the weight c of the initial-state term shapes Point-U-Maze's curriculum
    "c-study": (["ibc", "ibc-c0.3", "ibc-c0", "naive"], ["PointUMaze"]),
    # the headline command's task at CPU scale: IBC against naive RL
    "fetchpush": (["ibc", "naive"], ["FetchPush"]),
    # not a figure of the paper: what the auxiliary agent and the curriculum each bring on the door
    "door-auxiliary": (["ibc", "ibc-no-bidirectional", "ibc-no-auxiliary", "naive"], ["SawyerDoor"]),
}
# exit codes of a run stopped by a signal (it checkpointed and resumes): SIGHUP, SIGINT, SIGUSR1, SIGUSR2, SIGTERM
INTERRUPTED = {129, 130, 138, 140, 143}
CPU_FLAGS = [
    "--critic-hidden-dim",
    "256",
    "--critic-hidden-depth",
    "2",
    "--actor-hidden-dim",
    "256",
    "--actor-hidden-depth",
    "2",
    "--batch-size",
    "256",
    "--eval-frequency",
    "5000",
]
# Flags of the scripts that the sweep sets itself, so --extra-flags may not: the sweep option to
# use instead.  A second value would either be ignored or silently change what a run's name says.
SWEEP_FLAGS = {
    "seed": "--seeds",
    "env-id": "--env-ids",
    "total-timesteps": "--total-timesteps",
    "task-goals": "--variants",
    "run-name": "--runs-dir (the sweep names every run itself; another --runs-dir keeps two sweeps apart)",
    **{
        flag: "--variants"
        for name in ("curriculum", "auxiliary", "always-auxiliary", "oracle")
        for flag in (name, f"no-{name}")
    },
}
# What the scripts write into a run's directory before its first checkpoint (the csv logs, the
# flags, tensorboard's events, the lock of the live process, and the temporary names they write
# under before renaming).  A directory with no checkpoint and nothing else holds nothing to resume.
BEFORE_FIRST_CHECKPOINT = (
    "eval.csv",
    "attempts.csv",
    run_bookkeeping.CURRICULUM_LOG,
    "eval.csv.tmp",
    "attempts.csv.tmp",
    run_bookkeeping.CURRICULUM_LOG + ".tmp",
    "run_config.json",
    "run_config.json.tmp",
    "run.lock",
    "events.out.tfevents.*",
    "checkpoint_*.pt.tmp",
    "checkpoint_*.pt.sha256",
    "checkpoint_*.pt.sha256.tmp",
    "*.cleanrl_model",
    "*.cleanrl_model.tmp",
)
# Deployed-policy success rates that other groups published on the two EARL tasks, means over 5
# seeds, from the EARL benchmark's released evaluation numbers and RISC's released data.  Each
# entry is (low, high): where the two sources' means differ, the range between them.  Those
# baselines used their own network sizes and settings, not this project's, so the marks place our
# curves among published ones; they are not a comparison at equal settings.
# task -> [(method, sources, {env steps: (low, high)})]
PUBLISHED = {
    "SawyerDoor": [
        ("naive reset-free SAC", "EARL, RISC", {1_000_000: (0.08, 0.22), 2_000_000: (0.24, 0.26)}),
        ("FBRL, forward-backward", "EARL, RISC", {1_000_000: (0.10, 0.12), 2_000_000: (0.64, 0.92)}),
        ("episodic SAC with resets", "EARL, RISC", {1_000_000: (0.94, 1.00), 2_000_000: (1.00, 1.00)}),
        ("RISC, demo-free state of the art", "RISC", {1_000_000: (0.98, 0.98), 2_000_000: (0.98, 0.98)}),
    ],
    "TabletopManipulation": [
        ("naive reset-free SAC", "EARL, RISC", {1_000_000: (0.47, 0.58), 2_000_000: (0.46, 0.53)}),
        ("FBRL, forward-backward", "EARL, RISC", {1_000_000: (0.55, 0.68), 2_000_000: (0.79, 0.94)}),
        ("episodic SAC with resets", "EARL, RISC", {1_000_000: (0.78, 0.82), 2_000_000: (0.70, 0.80)}),
        ("RISC, demo-free state of the art", "RISC", {1_000_000: (0.99, 0.99), 2_000_000: (0.95, 0.95)}),
    ],
}
PUBLISHED_SOURCES = "EARL = EARL benchmark (released numbers)\nRISC = RISC (released data)"
EARL_MARKS = (250_000, 500_000, 1_000_000)  # the steps of the 'earl' table
# A deployed policy's success swings between 0 and 1 from one evaluation to the next on these
# tasks, so the 'earl' table also gives each run's mean over the evaluations in the last
# EARL_WINDOW steps up to each mark (10 evaluations at the campaign's 5000-step frequency)
EARL_WINDOW = 50_000


@dataclass
class Args:
    figure: Literal[
        "main", "ablation", "reward-free", "auxiliary-ratio", "earl", "c-study", "fetchpush", "door-auxiliary"
    ] = "ablation"
    """which figure of the paper (or 'earl': IBC and naive RL on the two EARL tasks; 'c-study': IBC with
    c = 3, 0.3 and 0 in Eq. (hgg_cost), and naive RL, on PointUMaze; 'fetchpush': IBC and naive RL on
    FetchPush; 'door-auxiliary': IBC, its two ablations and naive RL on the door): its preset gives the
    variants and env ids"""
    env_ids: Optional[list[str]] = None
    """override the preset's env ids"""
    # the help lists VARIANTS itself, so that it cannot go stale when a variant is added
    variants: Annotated[
        Optional[list[str]], tyro.conf.arg(help=f"override the preset's variants ({', '.join(VARIANTS)})")
    ] = None
    seeds: list[int] = dataclasses.field(default_factory=lambda: [1, 2, 3, 4, 5])
    """seeds of every (env, variant)"""
    scale: Literal["paper", "cpu"] = "paper"
    """'paper': Table 2 and the task budgets; 'cpu': 2x256 networks, batch 256, the task table's CPU budgets"""
    total_timesteps: Optional[int] = None
    """override the budget of every run"""
    extra_flags: str = ""
    """flags passed through to every run, as one string, e.g. "--bf16 --num-eval-episodes 10" (not the flags
    the sweep sets: seed, env id, run name, budget, variant)"""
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
    from_dir: Annotated[Optional[str], tyro.conf.arg(name="from", metavar="DIR")] = None
    """--plot: read DIR/<run-name>.csv (the eval files kept with the figures, e.g. figures/ablation_eval)
    instead of <runs-dir>/<run-name>/eval.csv"""
    export: Annotated[Optional[str], tyro.conf.arg(metavar="DIR")] = None
    """copy each run's logs into DIR under the names --from reads (<run-name>.csv, .attempts.csv,
    .run_config.json, _curriculum.jsonl, or .curriculum.csv: the curriculum distances from tensorboard's
    events, for runs of code that wrote no curriculum.jsonl), e.g. to commit a snapshot of running
    runs; a run whose eval.csv in DIR reaches further than its own is left as it is"""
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


def check_extra_flags(extra: list[str]) -> None:
    """Refuse the flags the sweep sets itself, in every spelling the scripts' parser accepts
    (``--flag value``, ``--flag=value``, underscores for dashes)."""
    for token in extra:
        if not token.startswith("--"):
            continue
        name = token[2:].split("=", 1)[0].replace("_", "-")
        if name in SWEEP_FLAGS:
            raise ValueError(
                f"--extra-flags may not set --{name}: the sweep sets it for every run; use {SWEEP_FLAGS[name]}"
            )


def expand(args: Args) -> list[Run]:
    """The grid of runs behind a figure."""
    variants, env_ids = PRESETS[args.figure]
    variants, env_ids = args.variants or variants, args.env_ids or env_ids
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown variant {v!r}; valid variants: {', '.join(VARIANTS)}")
    extra = shlex.split(args.extra_flags)
    check_extra_flags(extra)
    suffix = "__" + hashlib.sha1(" ".join(extra).encode()).hexdigest()[:6] if extra else ""
    runs = []
    for env_id in env_ids:
        task = envs_reset_free.get_task(env_id)
        budget = args.total_timesteps or (task.cpu_total_timesteps if args.scale == "cpu" else task.total_timesteps)
        for variant in variants:
            script, flags = VARIANTS[variant]
            for seed in args.seeds:
                name = f"{env_id}__{variant}__{args.scale}__s{seed}{suffix}"
                cmd = [
                    sys.executable,
                    os.path.join(ROOT, script),
                    "--env-id",
                    env_id,
                    "--seed",
                    str(seed),
                    "--run-name",
                    name,
                    "--total-timesteps",
                    str(budget),
                    *flags,
                    *(CPU_FLAGS if args.scale == "cpu" else []),
                    *extra,
                ]
                runs.append(Run(env_id, variant, seed, name, tuple(cmd), budget))
    return runs


_REPORTED_ROWS = set()  # (path, line) already reported: a command reads an eval.csv several times


def _report_row(path: str, line: int, why: str) -> None:
    if (path, line) not in _REPORTED_ROWS:
        _REPORTED_ROWS.add((path, line))
        print(f"warning: {path}:{line}: {why}; skipped", file=sys.stderr, flush=True)


TORN_ROW = "a torn last row (no newline: its run was killed while writing it, or is writing it now)"


def read_eval_csv(path: str) -> dict:
    """Columns of an eval.csv as float arrays ({} if it does not exist).  A killed run may leave
    its last line cut short (no newline yet), and a file may hold rows that are no eval row (wrong
    number of columns, not numbers): each such row is reported in one line and skipped, so one bad
    row never hides a run's other evaluations, and a torn one is never read as a number."""
    if not os.path.exists(path):
        return {}
    try:
        with open(path, errors="replace") as f:  # a foreign byte becomes a row that is no number
            text = f.read()
    except OSError as err:
        _report_row(path, 0, f"cannot be read ({err.strerror})")
        return {}
    lines = text.split("\n")
    header = lines[0].split(",")
    if "step" not in header:
        _report_row(path, 1, "not an eval.csv header (no 'step' column)")
        return {}
    rows = []
    for i, line in enumerate(lines[1:-1], start=2):  # complete lines only
        fields = line.split(",")
        try:
            values = [float(x) for x in fields]
        except ValueError:
            values = None
        if values is None or len(values) != len(header):
            _report_row(path, i, f"not an eval row (expected {len(header)} numbers: {','.join(header)})")
            continue
        rows.append(values)
    if len(lines) > 1 and lines[-1]:  # every row a script writes ends with a newline
        _report_row(path, len(lines), TORN_ROW)
    return {k: np.array([r[j] for r in rows]) for j, k in enumerate(header)} if rows else {}


def is_finished(run: Run, runs_dir: str) -> bool:
    cols = read_eval_csv(os.path.join(runs_dir, run.name, "eval.csv"))
    return bool(cols) and len(cols["step"]) > 0 and cols["step"][-1] >= run.total_timesteps


class RunRefused(Exception):
    """A run that this command will not start (it is alive, or its directory holds foreign data)."""


def claim_run_dir(run: Run, runs_dir: str) -> bool:
    """Make a run's directory ready for its command; False when the run has finished already.

    A run whose ``run.lock`` another process holds is alive: refused, never started twice.  A
    directory with a checkpoint is left as it is (the script resumes from it).  One without a
    checkpoint is cleared, file by file, only when it holds nothing but what the scripts write
    before their first checkpoint; anything else is refused, so nothing this command cannot
    recreate is ever deleted.  The lock is held while the directory is looked at and cleared, so
    a run that starts meanwhile is not cleared under its feet."""
    run_dir = os.path.join(runs_dir, run.name)
    if not os.path.isdir(run_dir):
        if os.path.lexists(run_dir):
            raise RunRefused(f"{run_dir} exists and is not a directory: move it away, or choose another --runs-dir")
        return True
    lock_path = os.path.join(run_dir, "run.lock")
    try:
        lock = open(lock_path, "r+") if os.path.exists(lock_path) else None
    except OSError as err:
        raise RunRefused(f"cannot open {lock_path} to see whether the run is alive: {err.strerror}") from None
    try:
        if lock is not None:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = lock.read().strip() or "unknown"
                raise RunRefused(f"{run.name} is running (pid {pid}); not started twice") from None
            except OSError as err:
                raise RunRefused(f"cannot lock {lock_path} to see whether the run is alive: {err.strerror}") from None
        if is_finished(run, runs_dir):
            return False
        if glob.glob(os.path.join(run_dir, "checkpoint_*.pt")):
            return True
        entries = sorted(os.listdir(run_dir))
        foreign = [
            e
            for e in entries
            if not (
                os.path.isfile(os.path.join(run_dir, e))
                and not os.path.islink(os.path.join(run_dir, e))
                and any(fnmatch(e, p) for p in BEFORE_FIRST_CHECKPOINT)
            )
        ]
        if foreign:
            raise RunRefused(
                f"{run_dir} holds no checkpoint to resume, and {', '.join(foreign)}, which no run writes "
                "before its first checkpoint: move it away, or choose another --runs-dir"
            )
        for e in entries:  # stopped before its first checkpoint: nothing to resume, start again
            os.remove(os.path.join(run_dir, e))
        os.rmdir(run_dir)
        return True
    finally:
        if lock is not None:
            lock.close()


def start_run(run: Run, runs_dir: str, env_vars: dict | None = None, new_session: bool = False):
    """Start one training run; its output goes to its own log file (appended, so a resumed run
    keeps the earlier part).  A run cut short resumes from its last checkpoint: the scripts do
    that when the same command is run again.  Returns the process, or None when the run has
    finished; raises RunRefused.  ``new_session``: the run gets signals only from this harness
    (a Ctrl-C in the terminal reaches it once, forwarded, not twice)."""
    workdir = os.path.dirname(os.path.abspath(runs_dir))
    if not claim_run_dir(run, runs_dir):
        return None
    os.makedirs(os.path.join(runs_dir, "_logs"), exist_ok=True)
    with open(os.path.join(runs_dir, "_logs", f"{run.name}.log"), "a") as log:
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env_vars or {}))
        return subprocess.Popen(
            list(run.command), cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=new_session
        )


def run_one(run: Run, runs_dir: str, env_vars: dict | None = None) -> int:
    """Run one training run to its end (see start_run).  Returns the exit code."""
    proc = start_run(run, runs_dir, env_vars)
    return 0 if proc is None else proc.wait()


def other_commit_runs(runs: list[Run], runs_dir: str) -> list[str]:
    """Runs that would resume from a checkpoint written by another git commit of this code (or by
    an unknown one), one line each."""
    current = run_bookkeeping.code_version(__file__)["git_commit"]
    lines = []
    for run in runs:
        config = os.path.join(runs_dir, run.name, "run_config.json")
        if (
            is_finished(run, runs_dir)
            or not os.path.exists(config)
            or not glob.glob(os.path.join(runs_dir, run.name, "checkpoint_*.pt"))
        ):
            continue
        try:
            with open(config) as f:
                started_by = json.load(f).get("git_commit")
        except (OSError, ValueError, AttributeError):
            started_by = None  # unreadable: an unknown commit
        if started_by != current:
            lines.append(
                f"{run.name} was started by commit {started_by or 'unknown'}, this code is {current or 'unknown'}"
            )
    return lines


def log_tail(run: Run, runs_dir: str, n: int = 8) -> str:
    path = os.path.join(runs_dir, "_logs", f"{run.name}.log")
    if not os.path.exists(path):
        return "(no log)"
    with open(path) as f:
        return "".join(f.readlines()[-n:])


def visible_gpus() -> list[str]:
    gpus = [g for g in os.environ.get("CUDA_VISIBLE_DEVICES", "").split(",") if g]
    if not gpus:
        try:
            import torch

            gpus = [str(i) for i in range(torch.cuda.device_count())]
        except ImportError:
            gpus = []
    return gpus


def run_local(runs: list[Run], args: Args) -> list[Run]:
    """A pool of --workers processes, started and watched from this (the main) thread, so that a
    signal to this command reaches every running run.  Returns the runs that failed or were
    refused; exits with code 3 when a signal stopped the sweep."""
    todo = [r for r in runs if not is_finished(r, args.runs_dir)]
    print(
        f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run with {args.workers} workers",
        flush=True,
    )
    threads = args.threads_per_run or max(1, (os.cpu_count() or 1) // args.workers)
    gpus = visible_gpus()
    pending = list(enumerate(todo))
    running = {}  # process -> [run, how many of the received signals it was sent]
    received = []  # the signals that reached this command, in order
    failed, refused, done = [], [], 0
    stopped_by_run = False  # a run was stopped by a signal from elsewhere (a scheduler): start no new one
    start = time.time()

    def status():
        ended = done + len(failed)
        eta = (time.time() - start) / ended * (len(todo) - ended - len(refused)) if ended else float("nan")
        eta_text = f"{eta / 60:.0f} min" if eta == eta else "?"
        print(
            f"[reproduce] done {done} | running {len(running)} | failed {len(failed)} | "
            f"left {len(pending)} | ETA {eta_text}",
            flush=True,
        )

    # a signal only records itself; the loop below forwards it.  A signal this command was started
    # with ignored (nohup, a background job) stays ignored, here and in the runs.
    handled = [
        s
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        if signal.getsignal(s) is not signal.SIG_IGN and threading.current_thread() is threading.main_thread()
    ]  # signals reach the main thread only
    previous = {s: signal.signal(s, lambda signum, frame: received.append(signum)) for s in handled}
    try:
        while running or (pending and not received and not stopped_by_run):
            while pending and len(running) < args.workers and not received and not stopped_by_run:
                i, run = pending.pop(0)
                env_vars = {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}
                if gpus:
                    env_vars["CUDA_VISIBLE_DEVICES"] = gpus[i % len(gpus)]
                try:
                    proc = start_run(run, args.runs_dir, env_vars, new_session=True)
                except RunRefused as err:
                    print(f"error: {err}", file=sys.stderr, flush=True)
                    refused.append(run)
                    continue
                if proc is None:
                    done += 1
                else:
                    running[proc] = [run, 0]
            for proc, entry in running.items():  # SIGHUP as SIGTERM: the runs checkpoint on SIGTERM
                for signum in received[entry[1] :]:
                    proc.send_signal(signal.SIGTERM if signum == signal.SIGHUP else signum)
                entry[1] = len(received)
            for proc in [p for p in running if p.poll() is not None]:
                run, signalled = running.pop(proc)
                code = proc.returncode
                if code == 0:
                    done += 1
                elif signalled:
                    pass  # stopped by this command's signal, whatever its code (it may not have started yet)
                elif code in INTERRUPTED:
                    stopped_by_run = True
                    print(
                        f"[reproduce] {run.name} stopped by a signal (exit {code}); it resumes when this command is "
                        "run again. No new run is started.",
                        flush=True,
                    )
                    continue
                else:
                    failed.append(run)
                    print(
                        f"[reproduce] FAILED {run.name} (exit {code}); log tail:\n{log_tail(run, args.runs_dir)}",
                        flush=True,
                    )
                if not received:
                    status()
            time.sleep(0.2)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if received or stopped_by_run:
        unfinished = [r for r in todo if not is_finished(r, args.runs_dir)]
        why = f"by {signal.Signals(received[0]).name}" if received else "(a run was stopped by a signal)"
        print(
            f"error: interrupted {why}: {len(unfinished)} of {len(todo)} runs did not finish; the same command "
            "resumes them",
            file=sys.stderr,
            flush=True,
        )
        sys.exit(3)
    return failed + refused


class _SlurmTask:
    """One array task: the run, resubmitted by submitit on preemption or time-out."""

    def __init__(self, run: Run, runs_dir: str):
        self.run, self.runs_dir = run, runs_dir

    def __call__(self):
        try:
            code = run_one(self.run, self.runs_dir)
        except RunRefused as err:  # not a failure of the run: reported as refused, and not retried
            return str(err)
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
        print("error: --executor slurm needs submitit: pip install submitit", file=sys.stderr)
        sys.exit(2)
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
            result = job.result()
        except KeyboardInterrupt:
            print(
                f"error: interrupted while waiting for array job {jobs[0].job_id.split('_')[0]}; "
                "its tasks keep running "
                "(scancel stops them), and the same command resumes what did not finish",
                file=sys.stderr,
            )
            sys.exit(3)
        except Exception as err:  # noqa: BLE001 -- report and keep going
            print(f"[reproduce] FAILED {run.name}: {err}", flush=True)
            failed.append(run)
            continue
        if isinstance(result, str):
            print(f"error: {result}", file=sys.stderr, flush=True)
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


# A run's logs, by their names in its directory, and the suffix after <run-name> of each one's copy
# under --from (what --export writes)
KEPT_NAMES = {
    "eval.csv": ".csv",
    "attempts.csv": ".attempts.csv",
    "run_config.json": ".run_config.json",
    run_bookkeeping.CURRICULUM_LOG: "_curriculum.jsonl",
}
# and, under --from, the curriculum distances that --export took from tensorboard's events (for
# runs of code that wrote no curriculum.jsonl)
TENSORBOARD_CURRICULUM = ".curriculum.csv"
CURRICULUM_SCALARS = ("cost", "forward_distance", "auxiliary_distance")


def log_path(name: str, args: Args, log: str) -> str:
    """Where one of run ``name``'s logs (a key of KEPT_NAMES) is: in its directory, or the copy kept under --from."""
    if args.from_dir:
        return os.path.join(args.from_dir, name + KEPT_NAMES[log])
    return os.path.join(args.runs_dir, name, log)


def fmt_range(low: float, high: float) -> str:
    return f"{low:.2f}" if low == high else f"{low:.2f}–{high:.2f}"


def fmt_over_seeds(vals: np.ndarray) -> str:
    """An 'earl' table cell: the mean over the seeds' values, their range and their number."""
    return f"{np.mean(vals):.2f} [{vals.min():.2f}–{vals.max():.2f}] (n={len(vals)})" if len(vals) else "—"


def draw_published(ax, env_id: str, x_max: float) -> list:
    """The published success rates of PUBLISHED as marks with bars over their range, side by side
    around 1M steps, and around 2M steps when the runs' axis reaches that far; returns the marks."""
    entries, marks = PUBLISHED.get(env_id, []), []
    x_max = max(x_max, 1_000_000)
    for k, ((method, sources, by_step), marker) in enumerate(zip(entries, "sDv^<>")):
        steps = [s for s in sorted(by_step) if s <= x_max]
        if not steps:
            continue
        xs = [s + (k - (len(entries) - 1) / 2) * 0.012 * x_max for s in steps]
        lows, highs = (np.array([by_step[s][j] for s in steps]) for j in (0, 1))
        mids = (lows + highs) / 2
        mark = ax.errorbar(
            xs,
            mids,
            yerr=[mids - lows, highs - mids],
            fmt=marker,
            color=str(0.15 + 0.17 * k),
            ms=4,
            capsize=3,
            lw=1,
            label=f"published: {method.split(',')[0]} ({sources})",
        )
        marks.append(mark)
    return marks


def plot(runs: list[Run], args: Args) -> None:
    """The figure (one panel per env) and its table.  Writes nothing when no run has an
    evaluation; both files are written under temporary names and then renamed, so an earlier
    figure is replaced only by a complete one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the auxiliary-ratio figure plots the share of auxiliary attempts, every other one eval success
    metric, label = (
        ("auxiliary_ratio", "auxiliary attempt ratio")
        if args.figure == "auxiliary-ratio"
        else ("success_rate", "eval success rate")
    )
    curves = {r: read_eval_csv(log_path(r.name, args, "eval.csv")) for r in runs}
    curves = {r: c for r, c in curves.items() if c and metric in c}
    if not curves:
        where = log_path("<run-name>", args, "eval.csv")
        print(
            f"error: no evaluations to plot: none of the {len(runs)} runs has {metric} rows in {where}; "
            "nothing written",
            file=sys.stderr,
        )
        sys.exit(1)
    earl = args.figure == "earl"
    env_ids = list(dict.fromkeys(r.env_id for r in runs))
    variants = list(dict.fromkeys(r.variant for r in runs))
    fig, axes = plt.subplots(1, len(env_ids), figsize=(4.2 * len(env_ids), 3.4), squeeze=False)
    table = [f"# {args.figure} ({args.scale} scale)\n"]
    if earl:
        table.append(
            f"{label.capitalize()}, mean over seeds [min–max over seeds] (n = seeds with data at that "
            f"step), at the step and as each run's mean over its evaluations in the last {EARL_WINDOW:,} "
            "steps up to it; then the deployed-policy success rates published at 1,000,000 steps, means over 5 "
            "seeds from the EARL benchmark's released numbers and RISC's released data (a range spans the "
            "two sources' means; those baselines used their own network sizes and settings).\n"
        )
    else:
        table.append(f"{label.capitalize()}, mean over seeds [95 % bootstrap CI] (n = seeds with data at that step).\n")
    published = {}  # the published marks of every panel, by label, for the legend beside them
    for ax, env_id in zip(axes[0], env_ids):
        budget = next(r.total_timesteps for r in runs if r.env_id == env_id)
        marks = list(EARL_MARKS) if earl else [int(budget * f) for f in (0.25, 0.5, 1.0)]
        table += [
            f"\n## {env_id}\n",
            "| variant | " + " | ".join(f"{m:,} steps" for m in marks) + " |",
            "|---|" + "---|" * len(marks),
        ]
        x_max = budget
        lines = []  # this panel's curves: its own legend, as the seeds (n) differ between panels
        for variant in variants:
            cs = [c for r, c in curves.items() if r.env_id == env_id and r.variant == variant]
            if not cs:
                continue
            # every step some seed reached; a run cut short contributes up to where it got
            steps = sorted(set.union(*(set(c["step"].tolist()) for c in cs)))
            x_max = max(x_max, steps[-1])
            stats = [
                bootstrap_ci(np.array([c[metric][c["step"] == s][0] for c in cs if s in c["step"]])) for s in steps
            ]
            mean, lo, hi = (np.array(x) for x in zip(*stats))
            # a variant keeps its colour on every panel, whichever variants a panel lacks
            color = f"C{variants.index(variant)}"
            (line,) = ax.plot(steps, mean, color=color, label=f"{VARIANT_LABELS[variant]} (n={len(cs)})")
            lines.append(line)
            ax.fill_between(steps, lo, hi, color=color, alpha=0.2)
            cells = []
            for m in marks:
                vals = np.array([c[metric][c["step"] <= m][-1] for c in cs if c["step"][-1] >= m])
                if not len(vals):
                    cells.append("—")
                elif earl:
                    cells.append(fmt_over_seeds(vals))
                else:
                    mu, low, high = bootstrap_ci(vals)
                    cells.append(f"{mu:.2f} [{low:.2f}, {high:.2f}] (n={len(vals)})")
            table.append(f"| {VARIANT_LABELS[variant]} | " + " | ".join(cells) + " |")
            if earl:
                cells = []
                for m in marks:
                    window = [c[metric][(c["step"] > m - EARL_WINDOW) & (c["step"] <= m)] for c in cs]
                    vals = np.array([w.mean() for w, c in zip(window, cs) if c["step"][-1] >= m and len(w)])
                    cells.append(fmt_over_seeds(vals))
                label_w = f"{VARIANT_LABELS[variant]}, mean of the last {EARL_WINDOW // 1000}k steps' evals"
                table.append(f"| {label_w} | " + " | ".join(cells) + " |")
        if earl:
            for mark in draw_published(ax, env_id, x_max):
                published.setdefault(mark.get_label(), mark)
            for method, sources, by_step in PUBLISHED.get(env_id, []):
                cells = [fmt_range(*by_step[m]) if m == 1_000_000 and m in by_step else "—" for m in marks]
                table.append(f"| published: {method} ({sources}) | " + " | ".join(cells) + " |")
        if lines:
            # the EARL curves fill their panels: their legend goes under each
            where = dict(loc="upper center", bbox_to_anchor=(0.5, -0.2)) if earl else dict(loc="lower right")
            ax.legend(handles=lines, fontsize=7, **where)
        ax.set_title(env_id)
        ax.set_xlabel("environment steps")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(label)
    if earl:  # beside the panels, the published marks of every panel (they sit where the curves end)
        if axes[0][-1].get_legend() is not None:  # a second legend replaces the first: keep it drawn
            axes[0][-1].add_artist(axes[0][-1].get_legend())
        axes[0][-1].legend(
            handles=list(published.values()),
            labels=list(published),
            fontsize=7,
            loc="center left",
            bbox_to_anchor=(1.02, 0.5),
            title=PUBLISHED_SOURCES,
            title_fontsize=6,
        )
    fig.tight_layout()
    os.makedirs(args.figures_dir, exist_ok=True)
    png = os.path.join(args.figures_dir, f"{args.figure}.png")
    md = png[:-4] + ".md"
    if metric == "success_rate":
        table += run_summaries(curves)
    table += attempt_summaries(runs, args)
    table += plot_attempt_starts(runs, args)
    table += plot_curriculum(runs, args)
    fig.savefig(png + ".tmp", dpi=120, format="png", bbox_inches="tight" if earl else None)
    with open(md + ".tmp", "w") as f:
        f.write("\n".join(table) + "\n")
    os.replace(png + ".tmp", png)
    os.replace(md + ".tmp", md)
    print(f"wrote {png} and {md}", flush=True)


def run_summaries(curves: dict, threshold: float = 0.9) -> list:
    """The table's lines on each run apart: how far it got; its first evaluation above 0 and its
    first at or above ``threshold``, and how many of its evaluations from then on stayed there (a
    mean over seeds hides a policy that falls back); its best evaluation; its mean evaluation over
    the second half of its budget and over its last twentieth (a policy that swings from one
    evaluation to the next is judged better by a mean than by its last value); its last
    evaluation, and the deployed-policy metric D(A) at its last step (where the eval.csv has it)."""
    lines = [
        "\n## Each run\n",
        "Means over evaluations: from half the run's budget on (— until it gets there), and over its last "
        "twentieth of the budget up to the step it reached (50k steps of a 1M budget).\n",
        f"| run | steps | first eval > 0 | first eval ≥ {threshold} | evals ≥ {threshold} from then on "
        "| best eval (step) | mean eval from half the budget | mean eval over the last twentieth | last eval "
        "| D(A) at the last step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run, c in curves.items():
        success, steps = c["success_rate"], c["step"].astype(int)
        some = np.flatnonzero(success > 0)
        first_some = f"{steps[some[0]]:,} ({success[some[0]]:.2f})" if len(some) else "never"
        above = np.flatnonzero(success >= threshold)
        first = f"{steps[above[0]]:,}" if len(above) else "never"
        held = f"{int(np.sum(success[above[0] :] >= threshold))} of {len(success) - above[0]}" if len(above) else "—"
        best = int(np.argmax(success))  # the first of the best, where several tie
        second_half = success[steps >= run.total_timesteps // 2]
        from_half = f"{second_half.mean():.2f}" if len(second_half) else "—"
        last = f"{success[steps > steps[-1] - run.total_timesteps // 20].mean():.2f}"
        metric = f"{c['deployed_policy_metric'][-1]:,.0f}" if "deployed_policy_metric" in c else "—"
        lines.append(
            f"| `{run.name}` | {steps[-1]:,} | {first_some} | {first} | {held} | {success[best]:.2f} ({steps[best]:,}) "
            f"| {from_half} | {last} | {success[-1]:.2f} | {metric} |"
        )
    return lines


ATTEMPT_BASE = ("step", "mode", "succeeded", "length")  # attempts.csv's first columns; any further ones are numbers


def read_attempts_csv(path: str) -> dict:
    """An attempts.csv (one row per attempt, at the step it ended: step, mode, succeeded, length,
    then, in runs of newer code, where the attempt started and ended: start_<i>, end_<i>,
    start_to_rho0) as arrays: ``step``, ``auxiliary`` (the auxiliary agent's attempt),
    ``succeeded``, ``length``, and one float array per further column under its own name ({} if
    the file does not exist, cannot be read or holds no attempt).  Rows that are no attempt row,
    and a torn last row, are reported in one line each and skipped, as in read_eval_csv."""
    if not os.path.exists(path):
        return {}
    try:
        with open(path, errors="replace") as f:
            lines = f.read().split("\n")
    except OSError as err:
        _report_row(path, 0, f"cannot be read ({err.strerror})")
        return {}
    header = lines[0].split(",")
    if tuple(header[:4]) != ATTEMPT_BASE:
        _report_row(path, 1, f"not an attempts.csv header ({','.join(ATTEMPT_BASE)}, ...)")
        return {}
    rows = []
    for i, line in enumerate(lines[1:-1], start=2):
        fields = line.split(",")
        if len(fields) == len(header) and fields[1] in ("forward", "auxiliary") and fields[2] in ("0", "1"):
            try:
                rows.append(
                    (int(fields[0]), fields[1] == "auxiliary", fields[2] == "1", int(fields[3]))
                    + tuple(float(x) for x in fields[4:])
                )
                continue
            except ValueError:
                pass
        _report_row(path, i, "not an attempt row (step,forward|auxiliary,0|1,length,...)")
    if len(lines) > 1 and lines[-1]:
        _report_row(path, len(lines), TORN_ROW)
    if not rows:
        return {}
    names = ("step", "auxiliary", "succeeded", "length", *header[4:])
    return dict(zip(names, (np.array(col) for col in zip(*rows))))


def tensorboard_curriculum(run_dir: str) -> dict:
    """The curriculum/* scalars of a run's tensorboard events (CURRICULUM_SCALARS) as arrays, with
    ``step`` ({} where there are none): for runs of code that wrote no curriculum.jsonl.  A resumed
    run writes a new events file and logs again what follows its checkpoint, so each file (in the
    order they were started) replaces what the earlier ones hold from its own first step on (of any
    scalar: its first curriculum update may come later), as a resumed run drops the records of its
    csv logs after the checkpoint."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def started(path):  # events.out.tfevents.<unix time>.<host>.<pid>.<n>
        parts = os.path.basename(path).split(".")
        return (int(parts[3]) if len(parts) > 3 and parts[3].isdigit() else 0, path)

    rows = {}  # step -> the CURRICULUM_SCALARS at that update
    for path in sorted(glob.glob(os.path.join(run_dir, "events.out.tfevents.*")), key=started):
        events = EventAccumulator(path, size_guidance={"scalars": 0, "images": 1, "tensors": 1, "histograms": 1})
        try:
            events.Reload()
        except Exception as err:  # a file cut short by a crash still has its earlier records
            print(f"warning: {path}: read up to an error ({err})", file=sys.stderr)
        tags = events.Tags().get("scalars", [])
        first = min((scalars[0].step for scalars in map(events.Scalars, tags) if scalars), default=None)
        if first is None:
            continue
        rows = {step: row for step, row in rows.items() if step < first}
        if all(f"curriculum/{k}" in tags for k in CURRICULUM_SCALARS):
            by_tag = [{e.step: e.value for e in events.Scalars(f"curriculum/{k}")} for k in CURRICULUM_SCALARS]
            for step in set.intersection(*(set(v) for v in by_tag)):
                rows[step] = tuple(v[step] for v in by_tag)
    if not rows:
        return {}
    steps = sorted(rows)
    return {"step": np.array(steps, dtype=float)} | {
        k: np.array([rows[s][i] for s in steps]) for i, k in enumerate(CURRICULUM_SCALARS)
    }


def curriculum_distances(run: Run, args: Args) -> dict:
    """A run's curriculum updates as arrays ``step``, ``forward_distance`` (the mean over ρ_tar's
    targets of the forward goal's distance to its target) and ``auxiliary_distance`` (the same for
    the auxiliary goals and ρ_0's states), both divided by the task's largest goal distance: from
    its curriculum.jsonl, else from its tensorboard events (under --from, from what --export took
    of them).  {} where the run has neither (a variant without a curriculum)."""
    records = run_bookkeeping.read_curriculum_log(log_path(run.name, args, run_bookkeeping.CURRICULUM_LOG))
    if records:  # an update with an empty pool records no distances: nan
        return {"step": np.array([r["step"] for r in records], dtype=float)} | {
            k: np.array([r["stats"].get(k, np.nan) for r in records], dtype=float)
            for k in ("forward_distance", "auxiliary_distance")
        }
    if args.from_dir:
        return read_eval_csv(os.path.join(args.from_dir, run.name + TENSORBOARD_CURRICULUM))
    return tensorboard_curriculum(os.path.join(args.runs_dir, run.name))


def export(runs: list[Run], args: Args) -> None:
    """--export DIR: each run's logs copied into DIR under the names --from reads (KEPT_NAMES),
    the line logs up to their last complete line (a live run's can end in a row still being written), each file
    written under a temporary name and then renamed; a copy of a log the run no longer has is
    removed.  A run whose eval.csv in DIR reaches a later step than its own (a run restarted from
    step 0 after its checkpoints were lost) is left as it is."""
    os.makedirs(args.export, exist_ok=True)
    copied = 0
    for run in runs:
        run_dir = os.path.join(args.runs_dir, run.name)
        own = read_eval_csv(os.path.join(run_dir, "eval.csv"))
        if not own:
            continue
        snapshot = os.path.join(args.export, run.name + KEPT_NAMES["eval.csv"])
        kept = read_eval_csv(snapshot)
        if kept and kept["step"][-1] > own["step"][-1]:
            print(
                f"kept {snapshot}: it reaches step {kept['step'][-1]:,.0f}, the run only {own['step'][-1]:,.0f}",
                flush=True,
            )
            continue
        texts = {}  # the copy's suffix -> its text, or None: no such log
        for log, suffix in KEPT_NAMES.items():
            texts[suffix] = None
            if os.path.exists(os.path.join(run_dir, log)):
                with open(os.path.join(run_dir, log), errors="replace") as f:
                    text = f.read()
                # the line logs lose a row still being written; run_config.json is written whole
                texts[suffix] = text if log.endswith(".json") else text[: text.rfind("\n") + 1]
        texts[TENSORBOARD_CURRICULUM] = None
        if texts[KEPT_NAMES[run_bookkeeping.CURRICULUM_LOG]] is None:
            c = tensorboard_curriculum(run_dir)
            if c:
                columns = ["step", *CURRICULUM_SCALARS]
                texts[TENSORBOARD_CURRICULUM] = (
                    ",".join(columns)
                    + "\n"
                    + "".join(
                        f"{int(row[0])}," + ",".join(f"{x:.6g}" for x in row[1:]) + "\n"
                        for row in zip(*(c[k] for k in columns))
                    )
                )
        for suffix, text in texts.items():
            path = os.path.join(args.export, run.name + suffix)
            if text is not None:
                run_bookkeeping.write_atomic(path, text)
            elif os.path.exists(path):
                os.remove(path)
        copied += 1
        print(f"exported {run.name}: {own['step'][-1]:,.0f} steps", flush=True)
    print(f"exported {copied} of {len(runs)} runs into {args.export}", flush=True)


# An attempt's rows, per tenth of the budget.  A forward attempt "met at its first step" succeeded
# after one step: its goal was met already, or all but (draw_goal's fallback goal can be met at
# the start; the released code does the same).  Such attempts cost a step each but can be half
# of all forward attempts (the door at its open start, given the open target), so the success
# share counts only the attempts that ran, and the auxiliary agent's share is given both of the
# attempts that ran and of the env steps.
ATTEMPT_ROWS = (
    ("forward: reached the goal", "the share of the forward attempts that ran (not met at their first step)"),
    ("forward: met at the first step", "the share of all forward attempts"),
    ("auxiliary: share of attempts", "the auxiliary agent's share of the attempts that ran"),
    ("auxiliary: share of steps", "the auxiliary agent's share of the env steps"),
)
# and, for runs with a curriculum, its goals' distances (curriculum_distances), mean over the
# curriculum updates in the tenth
CURRICULUM_ROWS = (
    (
        "curriculum: forward goals to targets",
        "forward_distance",
        "the forward goals' mean distance to their targets (ρ_tar's points), divided by the task's largest goal "
        "distance, mean over the tenth's curriculum updates (runs with a curriculum only)",
    ),
    (
        "curriculum: auxiliary goals to ρ_0",
        "auxiliary_distance",
        "the same for the auxiliary goals and theirs (the goals of ρ_0's states)",
    ),
)


def attempt_cells(a: dict, inside: np.ndarray) -> list:
    """The four ATTEMPT_ROWS values of the attempts ``inside`` (a mask over the arrays of ``a``)."""
    once = a["succeeded"] & (a["length"] == 1) & ~a["auxiliary"]
    ran = inside & ~once
    forward = inside & ~a["auxiliary"]

    def share(part, whole):
        return f"{part.sum() / whole.sum():.2f}" if whole.sum() else "—"

    return [
        share(ran & ~a["auxiliary"] & a["succeeded"], ran & ~a["auxiliary"]),
        share(forward & once, forward),
        share(ran & a["auxiliary"], ran),
        share(np.where(inside & a["auxiliary"], a["length"], 0), np.where(inside, a["length"], 0)),
    ]


def ends_inside(low: int, high: int, reach: int, margin: int) -> str:
    """' (to N)' where a log that reaches step ``reach`` ends inside the tenth (low, high], more than
    ``margin`` before the tenth's end (an attempt log: its longest attempt; a curriculum log: its
    longest gap between updates); else ''."""
    return f" (to {fmt_steps(reach)})" if low < reach < high - margin else ""


def attempt_summaries(runs: list[Run], args: Args, bins: int = 10) -> list:
    """The table's lines on the runs' attempts, from their attempts.csv, per tenth of the budget
    (ATTEMPT_ROWS), and on their curriculum goals' distances where they have a curriculum
    (CURRICULUM_ROWS).  The switching rule runs the auxiliary agent only after a failed forward
    attempt, so its share falls towards 0 as forward attempts succeed: the paper's claim that the
    auxiliary agent fades out (Fig. fb-ratio).  [] when no run has an attempt log."""
    logs = {r: read_attempts_csv(log_path(r.name, args, "attempts.csv")) for r in runs}
    logs = {r: a for r, a in logs.items() if a}
    if not logs:
        return []
    distances = {r: curriculum_distances(r, args) for r in logs}
    lines = ["\n## Attempts\n", "Per tenth of the budget, attempts by the step they ended:\n"]
    lines += [f"- {label}: {meaning}" for label, meaning in ATTEMPT_ROWS]
    if any(distances.values()):
        lines += [f"- {label}: {meaning}" for label, _, meaning in CURRICULUM_ROWS]
    lines.append(
        "\nA cell is — where the run has no attempt (or curriculum update) in that tenth; '(to N)' marks the tenth "
        "in which a run's log ends, more than one attempt's length (or the longest gap between its curriculum "
        "updates) before the tenth's end.\n"
    )
    for env_id in dict.fromkeys(r.env_id for r in logs):
        budget = next(r.total_timesteps for r in logs if r.env_id == env_id)
        edges = [k * budget // bins for k in range(bins + 1)]
        lines += [
            f"\n### {env_id}\n",
            "| run | | " + " | ".join(f"{fmt_steps(a)}–{fmt_steps(b)}" for a, b in zip(edges, edges[1:])) + " |",
            "|---|---|" + "---|" * bins,
        ]
        for run, a in logs.items():
            if run.env_id != env_id:
                continue
            reach, longest = int(a["step"].max()), int(a["length"].max())
            columns = []
            for low, high in zip(edges, edges[1:]):
                inside = (a["step"] > low) & (a["step"] <= high)
                if not inside.any():
                    columns.append(["—"] * len(ATTEMPT_ROWS))
                    continue
                until = ends_inside(low, high, reach, longest)
                columns.append([cell + until for cell in attempt_cells(a, inside)])
            rows = [(label, [column[i] for column in columns]) for i, (label, _) in enumerate(ATTEMPT_ROWS)]
            c = distances[run]
            if c:  # as for the attempts: a log that stops short of a tenth's end by more than its longest gap
                reach, gap = int(c["step"].max()), int(np.diff(c["step"]).max(initial=0))
                for label, key, _ in CURRICULUM_ROWS:
                    cells = []
                    for low, high in zip(edges, edges[1:]):
                        inside = (c["step"] > low) & (c["step"] <= high)
                        values = c[key][inside & np.isfinite(c[key])]
                        cells.append(f"{values.mean():.2f}{ends_inside(low, high, reach, gap)}" if len(values) else "—")
                    rows.append((label, cells))
            for i, (label, cells) in enumerate(rows):
                name = f"`{run.name}`" if i == 0 else ""
                lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return lines


def fmt_steps(n: int) -> str:
    """A step count to three digits: 0, 500, 12.5k, 681k, 1M, 1.5M."""
    if n >= 999_500:
        return f"{n / 1e6:.3g}M"
    return f"{n / 1e3:.3g}k" if n >= 1000 else str(n)


def curriculum_moments(n: int) -> list:
    """The updates a curriculum figure shows of n: the first, a third, two thirds and the last."""
    return sorted({0, n // 3, (2 * n) // 3, n - 1}) if n else []


def plot_curriculum(runs: list[Run], args: Args) -> list:
    """The paper-style curriculum figure ``<figures-dir>/<figure>_curriculum.png``: for each env
    and variant, the first of its runs (in the grid's order) that has a curriculum log, its goals at four
    moments side by side over the task's geometry (run_bookkeeping.draw_curriculum, the panels
    of tensorboard's curriculum/goals), and the normalised distances of its goals to their
    targets over the run.  Returns the lines it adds to the figure's table ([] and a note when no
    run has a curriculum log: nothing is drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    chosen = {}  # (env id, variant) -> (run, records): one seed of each variant, so that they compare
    for run in runs:
        if (run.env_id, run.variant) not in chosen:
            records = run_bookkeeping.read_curriculum_log(log_path(run.name, args, run_bookkeeping.CURRICULUM_LOG))
            if records:
                chosen[run.env_id, run.variant] = (run, records)
    if not chosen:
        where = log_path("<run-name>", args, run_bookkeeping.CURRICULUM_LOG)
        print(f"no curriculum figure: none of the {len(runs)} runs has a curriculum log in {where}", flush=True)
        return []
    columns = 4
    rows = [(env_id, panel) for env_id, _ in chosen for panel in envs_reset_free.get_task(env_id).curriculum_panels]
    several = len({env_id for env_id, _ in chosen}) < len(chosen)  # some env shows more than one variant
    legend_rows = 3  # the figure's legend: every label of the geometry and the goals, 6 a row
    height = 2.45 * len(rows) + 0.3 + 0.16 * legend_rows
    fig = Figure(figsize=(2.3 * columns + 3.4, height), dpi=120)
    canvas = FigureCanvasAgg(fig)
    grid = fig.add_gridspec(len(rows), columns + 1, width_ratios=[1] * columns + [1.5], hspace=0.45, wspace=0.3)
    pairs, lines, row = [], ["\n## Curriculum\n"], 0
    for (env_id, variant), (run, records) in chosen.items():
        task = envs_reset_free.get_task(env_id)
        name = f"{env_id}, {VARIANT_LABELS[variant]}" if several else env_id
        moments = curriculum_moments(len(records))
        for p, panel in enumerate(task.curriculum_panels):
            for c, i in enumerate(moments):
                ax = fig.add_subplot(grid[row + p, c])
                step = records[i]["step"]
                title = f"{name}, step {step:,}\n{panel.title}" if p == 0 else panel.title
                pairs += run_bookkeeping.draw_curriculum(ax, panel, records[i], marker_size=9.0, title=title)
                if c:
                    ax.set_ylabel("")
        ax = fig.add_subplot(grid[row : row + len(task.curriculum_panels), columns])
        steps = np.array([r["step"] for r in records])
        fwd = [np.array(r["forward_distances"], dtype=float) for r in records]  # null (non-finite) -> nan
        aux = [np.array(r["auxiliary_distances"], dtype=float) for r in records]
        for values, label, style in (
            ([np.nanmean(d) for d in fwd], "forward, mean", dict(color="red")),
            ([np.nanpercentile(d, 90) for d in fwd], "forward, p90", dict(color="red", ls="--")),
            ([np.nanmax(d) for d in fwd], "forward, max", dict(color="red", ls=":")),
            ([np.nanmean(d) for d in aux], "auxiliary, mean", dict(color="blue")),
        ):
            ax.plot(steps, values, label=label, lw=1.0, **style)
        for i in moments:
            ax.axvline(records[i]["step"], color="0.7", lw=0.6, zorder=0)
        ax.set_title(f"{run.name}: goal-to-target distance", fontsize=6)
        ax.set_xlabel("environment steps", fontsize=6)
        ax.set_ylabel("distance / max goal distance", fontsize=6)
        ax.set_ylim(bottom=0)
        ax.tick_params(labelsize=5)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=5, loc="upper right")
        row += len(task.curriculum_panels)
        shown = ", ".join(f"{records[i]['step']:,}" for i in moments)
        lines.append(
            f"- {name}: `{run.name}`, {len(records)} curriculum updates; goals at steps {shown}; "
            f"mean normalised forward distance {np.nanmean(fwd[0]):.3f} at the first update, "
            f"{np.nanmean(fwd[-1]):.3f} at the last"
        )
    labels = len({label for _, label in pairs})
    run_bookkeeping.curriculum_legend(fig, pairs, ncol=max(6, -(-labels // legend_rows)), fontsize=6)
    fig.subplots_adjust(left=0.05, right=0.98, top=1 - 0.3 / height, bottom=(0.3 + 0.16 * legend_rows) / height)
    png = os.path.join(args.figures_dir, f"{args.figure}_curriculum.png")
    canvas.print_png(png + ".tmp")
    os.replace(png + ".tmp", png)
    print(f"wrote {png}", flush=True)
    lines.insert(1, f"Curriculum figure: `{os.path.basename(png)}` (forward goals red, auxiliary goals blue).\n")
    return lines


def plot_attempt_starts(runs: list[Run], args: Args, bins: int = 10) -> list:
    """Where forward attempts start over training: ``<figures-dir>/<figure>_starts.png``, one panel per run
    whose attempts.csv has the ``start_to_rho0`` column, a box per tenth of the budget of the distance
    of each forward attempt's start, phi_f(s_0), to the nearest rho_0 goal (on the door: how far the
    handle is from closed when a forward attempt begins).  Returns the table's lines: per tenth, the
    share of forward attempts that start at rho_0 (within the forward threshold), the median
    distance, and how often forward attempts reached their goal from rho_0 and from elsewhere
    ([] when no run has the column: nothing is drawn)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    logs = {r: read_attempts_csv(log_path(r.name, args, "attempts.csv")) for r in runs}
    logs = {r: a for r, a in logs.items() if "start_to_rho0" in a}
    if not logs:
        return []
    columns = min(len(logs), 3)
    n_rows = -(-len(logs) // columns)
    fig = Figure(figsize=(4.2 * columns, 3.0 * n_rows), dpi=120)
    canvas = FigureCanvasAgg(fig)
    lines = [
        "\n## Where forward attempts start\n",
        "Per tenth of the budget, forward attempts by the step they ended: the share that started at ρ_0 "
        "(their start within the task's forward threshold of a ρ_0 goal), the median distance of their start "
        "to the nearest ρ_0 goal (the task's goal units), and the share that reached their goal, of those that "
        "started at ρ_0 and of the others (— where there is none).  Figure: "
        f"`{args.figure}_starts.png`.\n",
    ]
    for k, (run, a) in enumerate(logs.items()):
        task = envs_reset_free.get_task(run.env_id)
        edges = [i * run.total_timesteps // bins for i in range(bins + 1)]
        forward = ~a["auxiliary"]
        at_rho0 = a["start_to_rho0"] <= task.threshold_f
        boxes, cells = [], {key: [] for key in ("at", "median", "ok_at", "ok_away")}
        for low, high in zip(edges, edges[1:]):
            inside = forward & (a["step"] > low) & (a["step"] <= high)
            boxes.append(a["start_to_rho0"][inside])
            if not inside.any():
                for key in cells:
                    cells[key].append("—")
                continue
            cells["at"].append(f"{(at_rho0 & inside).sum() / inside.sum():.2f}")
            cells["median"].append(f"{np.median(a['start_to_rho0'][inside]):.3f}")
            for key, where in (("ok_at", inside & at_rho0), ("ok_away", inside & ~at_rho0)):
                cells[key].append(f"{a['succeeded'][where].mean():.2f} (n={where.sum()})" if where.any() else "—")
        ax = fig.add_subplot(n_rows, columns, k + 1)
        ax.boxplot(
            [b if len(b) else [np.nan] for b in boxes],
            positions=range(bins),
            widths=0.6,
            showfliers=False,
            medianprops=dict(color="C0"),
        )
        ax.axhline(task.threshold_f, color="0.5", lw=0.8, ls=":", label="forward threshold")
        ax.set_xticks(range(bins), [fmt_steps(e) for e in edges[1:]], fontsize=6, rotation=45)
        ax.set_title(f"{run.env_id}, {VARIANT_LABELS[run.variant]}, seed {run.seed}", fontsize=7)
        ax.set_xlabel("tenth of the budget, ending at step", fontsize=6)
        ax.set_ylabel(r"forward start: distance to $\rho_0$", fontsize=6)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=6, loc="upper right")
        ax.grid(alpha=0.3)
        lines += [
            f"\n### `{run.name}`\n",
            "| | " + " | ".join(f"{fmt_steps(lo)}–{fmt_steps(hi)}" for lo, hi in zip(edges, edges[1:])) + " |",
            "|---|" + "---|" * bins,
        ]
        for key, label in (
            ("at", "forward starts at ρ_0"),
            ("median", "median distance to ρ_0"),
            ("ok_at", "reached the goal, from ρ_0"),
            ("ok_away", "reached the goal, from elsewhere"),
        ):
            lines.append(f"| {label} | " + " | ".join(cells[key]) + " |")
    fig.tight_layout()
    png = os.path.join(args.figures_dir, f"{args.figure}_starts.png")
    canvas.print_png(png + ".tmp")
    os.replace(png + ".tmp", png)
    print(f"wrote {png}", flush=True)
    return lines


def main(argv=None):
    try:
        return sweep(tyro.cli(Args, args=argv))
    except KeyboardInterrupt:  # Ctrl-C outside the runs' loop (which forwards it to the runs)
        print("error: interrupted (Ctrl-C)", file=sys.stderr)
        sys.exit(3)


def sweep(args: Args):
    """Check the options, then print, plot or run the grid."""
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
    if args.from_dir is not None and not args.plot:
        print("error: --from is for --plot (the runs themselves always write under --runs-dir)", file=sys.stderr)
        sys.exit(2)
    if args.from_dir is not None and not os.path.isdir(args.from_dir):
        print(f"error: --from {args.from_dir}: no such directory", file=sys.stderr)
        sys.exit(2)
    if args.export is not None and args.plot:
        print("error: --export copies the runs' logs and --plot draws them: one at a time", file=sys.stderr)
        sys.exit(2)
    if args.dry_run:
        for r in runs:
            print(shlex.join(r.command))
        return runs
    if args.plot:
        plot(runs, args)
        return runs
    if args.export is not None:
        export(runs, args)
        return runs
    if os.path.basename(os.path.abspath(args.runs_dir)) != "runs":
        print(
            f"error: --runs-dir must be a folder named 'runs' (the scripts write there), got {args.runs_dir!r}",
            file=sys.stderr,
        )
        sys.exit(2)
    other = other_commit_runs(runs, args.runs_dir)
    if other and not args.allow_other_commit:
        for line in other:
            print(f"error: {line}", file=sys.stderr)
        print(
            "error: run the campaign from a worktree at the commit that started it (git worktree add DIR COMMIT), "
            "or pass --allow-other-commit",
            file=sys.stderr,
        )
        sys.exit(2)
    version = run_bookkeeping.code_version(__file__)
    if version["git_dirty"]:
        print(
            f"warning: the code has uncommitted changes (commit {version['git_commit']}): "
            "the runs cannot be traced to a commit",
            file=sys.stderr,
            flush=True,
        )
    unfinished = (run_local if args.executor == "local" else run_slurm)(runs, args)
    if unfinished:
        print(
            f"{len(unfinished)} of {len(runs)} runs did not finish: {', '.join(r.name for r in unfinished)}", flush=True
        )
        sys.exit(1)
    return runs


if __name__ == "__main__":
    main()
