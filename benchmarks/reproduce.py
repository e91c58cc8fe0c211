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

``--plot`` draws the runs that exist (benchmarks/figures.py): it reads the runs' logs (or, with
``--from DIR [DIR ...]``, the copies kept with the figures) and writes ``<figures-dir>/<figure>.png``, its
table ``<figure>.md`` and, where the logs allow, ``<figure>_curriculum.png`` and
``<figure>_starts.png``.  ``<figures-dir>`` is ``<runs-dir>/_figures`` unless given, so a plot of
one's own runs never rewrites the project's committed ``figures/``; ``--figures-dir figures``
redraws those.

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

import tyro

import envs_reset_free
import run_bookkeeping
from benchmarks.figures import plot
from benchmarks.logs import (
    CURRICULUM_SCALARS,
    KEPT_NAMES,
    LOSS_SCALARS,
    TENSORBOARD_CURRICULUM,
    TENSORBOARD_LOSSES,
    read_eval_csv,
    scalars_csv,
    tensorboard_curriculum,
    tensorboard_scalars,
)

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
CPU_FLAGS = run_bookkeeping.SCALE_CPU_FLAGS  # --scale cpu: the scripts' own --scale cpu stands for the same flags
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
    figures_dir: Optional[str] = None
    """where --plot writes the figure and its table (default: <runs-dir>/_figures, so that plotting never
    touches the project's committed figures; '--figures-dir figures' redraws those)"""
    dry_run: bool = False
    """print the commands and exit"""
    plot: bool = False
    """plot the runs that exist (no training)"""
    from_dir: Annotated[Optional[tuple[str, ...]], tyro.conf.arg(name="from", metavar="DIR [DIR ...]")] = None
    """--plot: read DIR/<run-name>.csv (the eval files kept with the figures, e.g. figures/ablation_eval)
    instead of <runs-dir>/<run-name>/eval.csv; with several folders, each run's logs come from the first
    one that holds its <run-name>.csv (e.g. one figure drawn from two campaigns' committed logs)"""
    export: Annotated[Optional[str], tyro.conf.arg(metavar="DIR")] = None
    """copy each run's logs into DIR under the names --from reads (<run-name>.csv, .attempts.csv,
    .run_config.json, _curriculum.jsonl, or .curriculum.csv: the curriculum distances from tensorboard's
    events, for runs of code that wrote no curriculum.jsonl; .losses.csv: each agent's temperature,
    entropy and mean Q from tensorboard's events), e.g. to commit a snapshot of running runs; a run
    whose eval.csv in DIR reaches further than its own is left as it is"""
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


def flag_name(token: str) -> str:
    """The flag a token sets, in the parser's spelling: --no-curriculum and --curriculum_c=2 set
    ``curriculum`` and ``curriculum-c``."""
    name = token[2:].split("=", 1)[0].replace("_", "-")
    return name[3:] if name.startswith("no-") else name


def check_extra_flags(extra: list[str], variants: list[str] = ()) -> None:
    """Refuse the flags the sweep sets itself, and those a chosen variant sets (its run would be
    labelled by the variant while it ran another setting), in every spelling the scripts' parser
    accepts (``--flag value``, ``--flag=value``, underscores for dashes, ``--no-flag``)."""
    for token in extra:
        if not token.startswith("--"):
            continue
        name = token[2:].split("=", 1)[0].replace("_", "-")
        if name in SWEEP_FLAGS:
            raise ValueError(
                f"--extra-flags may not set --{name}: the sweep sets it for every run; use {SWEEP_FLAGS[name]}"
            )
        for variant in variants:
            if flag_name(token) in {flag_name(t) for t in VARIANTS[variant][1] if t.startswith("--")}:
                raise ValueError(
                    f"--extra-flags may not set --{flag_name(token)}: the variant {variant} sets it; "
                    "choose another variant or leave the flag out"
                )


def expand(args: Args) -> list[Run]:
    """The grid of runs behind a figure."""
    variants, env_ids = PRESETS[args.figure]
    variants, env_ids = args.variants or variants, args.env_ids or env_ids
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"unknown variant {v!r}; valid variants: {', '.join(VARIANTS)}")
    extra = shlex.split(args.extra_flags)
    check_extra_flags(extra, variants)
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
        texts[TENSORBOARD_CURRICULUM] = None  # the curriculum's distances, from tensorboard where no jsonl has them
        if texts[KEPT_NAMES[run_bookkeeping.CURRICULUM_LOG]] is None:
            texts[TENSORBOARD_CURRICULUM] = scalars_csv(tensorboard_curriculum(run_dir), CURRICULUM_SCALARS)
        losses = tensorboard_scalars(run_dir, "losses", LOSS_SCALARS, together=False)
        texts[TENSORBOARD_LOSSES] = scalars_csv(losses, LOSS_SCALARS)
        for suffix, text in texts.items():
            path = os.path.join(args.export, run.name + suffix)
            if text is not None:
                run_bookkeeping.write_atomic(path, text)
            elif os.path.exists(path):
                os.remove(path)
        copied += 1
        print(f"exported {run.name}: {own['step'][-1]:,.0f} steps", flush=True)
    print(f"exported {copied} of {len(runs)} runs into {args.export}", flush=True)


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
    for folder in args.from_dir or ():
        if not os.path.isdir(folder):
            print(f"error: --from {folder}: no such directory", file=sys.stderr)
            sys.exit(2)
    if args.export is not None and args.plot:
        print("error: --export copies the runs' logs and --plot draws them: one at a time", file=sys.stderr)
        sys.exit(2)
    if args.dry_run:
        for r in runs:
            print(shlex.join(r.command))
        return runs
    if args.plot:
        args.figures_dir = args.figures_dir or os.path.join(args.runs_dir, "_figures")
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
