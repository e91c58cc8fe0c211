"""Run bookkeeping that both training scripts share: what a long run needs and the algorithm
does not -- the run directory and its lock, tensorboard and the csv logs, the progress line,
checkpoints (written atomically, checked by a digest, with a fallback), exact resume, signals,
run names, and the flag checks and one-line errors of the scripts' entry points.

Nothing here is an equation of the paper or a hyperparameter: the scripts hold all of those, so
every line of the algorithm stays readable in one file.  This module never imports a training
script and never calls one back: it offers services, and each script's train() and main() use
them.  A script's train() drives a ``Run``::

    with Run(args, total_timesteps, eval_columns, env, eval_env, rho0_goals) as run:  # directory, lock, signals
        start = run.start(loop, agents=agents, buffers=buffers, ...)  # restores all of them on a resume
        for global_step in range(start, total_timesteps):
            if run.between_steps(global_step):  # the progress line and checkpoints; True after a stop signal
                break
            ...
            run.record_losses(mode, losses); run.attempt(...); run.evaluation(...)
        if run.finish():  # the last checkpoint
            ...  # the final evaluation
    return run.result()
"""

import collections
import contextlib
import csv
import fcntl
import glob
import hashlib
import importlib.util
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, fields
from typing import Callable, Literal, Optional

import numpy as np
import torch

import envs_reset_free

RUNS = "runs"  # every run lives in runs/<run name>/ under the working directory
# What a checkpoint holds changes with the scripts; run_config.json records the layout a run's
# checkpoints have, so a run checkpointed by another layout is refused up front, not half-loaded.
# Format 5: attempts.csv gained the start/end columns (an older run's rows would not fit its header);
# 6: the loop's state is kept by field name; 7: without the curriculum, the auxiliary goals are
# rho_0 states' phi_a without T*'s noise (that goal source keeps no state).
CHECKPOINT_FORMAT = 7


@dataclass
class RunFlags:
    """The flags of a run's bookkeeping, which both scripts' Args inherit: where and what a run
    logs and saves, never what it learns, so a resumed run may change them."""

    run_name: Optional[str] = None
    """the run's directory under runs/ (default: env id, experiment, variant, seed, start time and process id)"""
    track: bool = False
    """if toggled, also log to Weights and Biases (needs `pip install wandb`)"""
    wandb_project_name: str = "ibc"
    """the wandb project name"""
    wandb_entity: Optional[str] = None
    """the entity (team) of the wandb project"""
    capture_video: bool = False
    """if toggled, record the first episode of every evaluation, and 1 s past its end, to `videos/<run-name>/`"""
    save_model: bool = False
    """if toggled, save both agents to `runs/<run-name>/<exp-name>.cleanrl_model` (also on a crash)"""
    evaluate: Optional[str] = None
    """instead of training, evaluate a trained run's forward policy for --num-eval-episodes episodes: a run
    directory (its newest checkpoint, else its --save-model file), a checkpoint or a model file"""
    checkpoint_frequency: int = 50_000
    """write a resumable checkpoint to runs/<run-name>/ every this many env steps, at the end and when a signal
    stops the run (0: never); the same command with the same --run-name resumes"""
    log_frequency: int = 1000
    """print a progress line and log losses every this many environment steps"""
    scale: Literal["paper", "cpu"] = "paper"
    """'paper': the sizes of the flags' defaults; 'cpu': shorthand for the reduced setting of a laptop CPU
    (2x256 actor and critic, batch 256, an evaluation every 5000 steps; the budget stays), the one
    `benchmarks/reproduce.py --scale cpu` runs; flags given on the command line win"""
    threads: Optional[int] = None
    """torch's CPU threads (default: torch's own choice, one per core)"""


# --scale cpu on the command line stands for these flags (benchmarks/reproduce.py --scale cpu passes them)
SCALE_CPU_FLAGS = ["--critic-hidden-dim", "256", "--critic-hidden-depth", "2", "--actor-hidden-dim", "256"]
SCALE_CPU_FLAGS += ["--actor-hidden-depth", "2", "--batch-size", "256", "--eval-frequency", "5000"]
# Flags that may differ when a run is resumed: the run flags, and --total-timesteps, which may
# grow (the run is extended).
RESUMABLE_CHANGES = {f.name for f in fields(RunFlags)} | {"total_timesteps"}
PROGRESS_SECONDS = 30.0  # a progress line at least this often, whatever --log-frequency says
ETA_WINDOW = 20  # progress lines the ETA's recent speed is measured over
MAX_NAME = 200  # characters of a run or experiment name (file names end at 255)


class Diverged(RuntimeError):
    """A loss or a network output became non-finite: the run stops rather than act on it."""


class RunError(RuntimeError):
    """A run that cannot start or go on, for a reason the user can fix: main prints it as one line."""


def check_finite(values: dict, what: str) -> None:
    bad = [k for k, v in values.items() if not torch.isfinite(torch.as_tensor(v)).all()]
    if bad:
        raise Diverged(f"{what} {', '.join(bad)}")


def code_version(path: str = __file__) -> dict:
    """The git commit of the code at ``path`` and whether its tracked files differ from that
    commit (``git_dirty``).  A run records this in its run_config.json, so that every result can
    be traced to the code that produced it.  Both are None outside a git checkout."""
    here = os.path.dirname(os.path.abspath(path))
    command = ["git", "-C", here, "status", "--porcelain=v2", "--branch", "--untracked-files=no"]
    try:
        status = subprocess.run(command, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        status = None
    lines = status.stdout.splitlines() if status is not None and status.returncode == 0 else []
    head = next((line.split()[2] for line in lines if line.startswith("# branch.oid ")), None)
    if head is None or head == "(initial)":
        return {"git_commit": None, "git_dirty": None}
    return {"git_commit": head, "git_dirty": any(not line.startswith("#") for line in lines)}


# =============================================================================================
# The run a training script drives
# =============================================================================================
class Run:
    """One training run: its directory ``runs/<run name>``, held by one process at a time; the
    logs; the checkpoints of everything handed to ``start``; the stop signals."""

    def __init__(self, args, total_timesteps: int, eval_columns: list, env, eval_env, rho0_goals):
        """``env`` and ``eval_env`` are the run's environments: checkpointed with the rest, and
        closed when the run ends.  ``rho0_goals`` (K, goal_dim) are phi_f of initial states: each
        attempt's row in attempts.csv gives its start's distance to the nearest one."""
        self.args, self.total_timesteps, self.eval_columns = args, total_timesteps, list(eval_columns)
        self.rho0_goals = rho0_goals
        self.name = args.run_name or default_run_name(args)
        self.dir = os.path.join(RUNS, self.name)
        try:
            os.makedirs(self.dir, exist_ok=True)
        except OSError as err:
            raise RunError(f"cannot create the run directory {self.dir}: {err.strerror or err}") from err
        self.lock = RunLock(self.dir)
        self.stop = StopSignals()
        self.parts, self.loop, self.log = {"env": env, "eval_env": eval_env}, None, None
        self.resume_step, self.last_checkpoint, self.last_checkpoint_step, self.losses = 0, None, None, {}
        self.step, self.diverged, self.started, self.stopped_at, self.last_print = 0, None, False, None, 0.0
        self.on_cuda = bool(args.cuda) and torch.cuda.is_available()
        if args.threads:
            torch.set_num_threads(args.threads)

    # ---- start: resume from the newest checkpoint that verifies, else begin -----------------
    def start(self, loop, **parts) -> int:
        """Hand over what a checkpoint holds, once: ``loop`` is the loop's own state (a dataclass),
        ``parts`` are objects with state()/load_state() (or get_state()/set_state(), or numpy
        Generators), or dicts of them.  If the run has a checkpoint, every part (the envs included)
        and every field of ``loop`` is restored in place.  Returns the step the loop goes on from
        (0 for a new run).  The csv logs are rewritten only after a restore succeeded."""
        self.parts, self.loop = parts | self.parts, loop
        saved, path = None, None
        status = dir_status(self.dir, self.total_timesteps)
        if status != "new":  # checked again under the lock: nobody changed it since
            errors = check_resume(self.args, check_lock=False) if self.args.run_name else [FOREIGN.format(self.dir)]
            if errors:
                raise RunError(errors[0])
        if status == "finished":  # nothing to do: the closing line says where everything is
            self.resume_step = self.total_timesteps
            return self.resume_step
        if status == "reusable":  # stopped before its first checkpoint and evaluation: begin again
            for name in os.listdir(self.dir):
                if name != "run.lock":
                    os.remove(os.path.join(self.dir, name))
        for path in reversed(list_checkpoints(self.dir)):
            problem = verify_checkpoint(path)
            if problem is None:
                try:
                    saved = self._restore(load_checkpoint(path))
                    break
                except Exception as err:  # noqa: BLE001 -- a checkpoint that verifies but does not fit
                    raise RunError(
                        f"{path} verifies but does not restore ({type(err).__name__}: {err}): choose another --run-name"
                    ) from err
            print(
                f"warning: {path} is damaged ({problem}); kept as {os.path.basename(path)}.damaged, "
                "trying the one before it",
                file=sys.stderr,
                flush=True,
            )
            os.replace(path, path + ".damaged")
        if (
            saved is None
            and glob.glob(os.path.join(self.dir, "checkpoint_*.pt.damaged"))
            and not list_checkpoints(self.dir)
        ):
            raise RunError(f"no checkpoint of {self.dir} verifies: nothing to resume from; choose another --run-name")
        if saved is not None:
            self.resume_step = self.last_checkpoint_step = checkpoint_step(path)
            self.last_checkpoint = path
            if not os.path.exists(os.path.join(self.dir, "run_config.json")):
                write_run_config(self.dir, saved["args"])
                print(f"warning: {self.dir}/run_config.json was missing: rewritten from {path}'s flags", flush=True)
        self.log = RunLog(
            self.args, self.dir, self.resume_step, self.total_timesteps, self.eval_columns, self.rho0_goals
        )
        if saved is not None:
            self.log.load_state(saved["run"]["log"])
        self._banner(path if saved is not None else None)
        self.started, self.last_print = True, time.time()
        for name, value in (saved["loop"] if saved is not None else {}).items():
            setattr(loop, name, value)
        return self.resume_step

    def _restore(self, ckpt: dict) -> dict:
        for name, part in self.parts.items():
            load_state_of(part, ckpt["parts"][name])
        rng = ckpt["rng"]
        random.setstate(rng["python"])
        np.random.set_state(rng["numpy"])
        torch.set_rng_state(rng["torch"])
        if self.on_cuda and rng["cuda"]:
            torch.cuda.set_rng_state_all(rng["cuda"])
        self.losses = ckpt["run"]["losses"]
        return ckpt

    def _banner(self, resumed_from):
        threads = torch.get_num_threads()
        device = "cuda" if torch.cuda.is_available() and self.args.cuda else "cpu"
        how = f"resuming from step {self.resume_step} ({os.path.basename(resumed_from)})" if resumed_from else "new run"
        print(
            f"run {self.dir}: {how} | {self.args.env_id}, {self.total_timesteps} steps | device {device}, "
            f"{threads} torch thread{'s' * (threads != 1)} | watch it: tensorboard --logdir {RUNS}",
            flush=True,
        )
        if resumed_from:  # the line a resumed run's log and the tests look for
            print(f"resuming {self.dir} from step {self.resume_step} ({os.path.basename(resumed_from)})", flush=True)
        if self.args.bf16 and device == "cpu" and cpu_lacks_bf16():
            print(BF16_WITHOUT_HARDWARE, flush=True)

    # ---- the loop ---------------------------------------------------------------------------
    def between_steps(self, step: int) -> bool:
        """What runs before step ``step`` of the loop: the progress line (every --log-frequency
        steps, and at least every 30 s on the terminal), then a checkpoint where one is due (every
        --checkpoint-frequency steps, and on a stop signal).  True once a stop signal came: the
        loop ends there, and the same command resumes from that checkpoint."""
        args = self.args
        if step % args.log_frequency == 0 and (step > 0 or self.resume_step):
            self.log.progress(step, self.losses)  # also at the resume step: the purged point comes back
            self.last_print = time.time()
        elif time.time() - self.last_print > PROGRESS_SECONDS:
            self.log.progress(step, self.losses, terminal_only=True)
            self.last_print = time.time()
        due = step > self.resume_step and step % max(args.checkpoint_frequency, 1) == 0
        final = step == self.total_timesteps
        if (
            args.checkpoint_frequency
            and (due or final or self.stop.received is not None)
            and self.last_checkpoint_step != step
        ):
            self.save_checkpoint(step)
        self.step = step
        if self.stop.received is not None:
            self.stopped_at = step
        return self.stopped_at is not None

    def finish(self) -> bool:
        """The budget is reached: its progress line and the last checkpoint.  False when a stop
        signal ended the loop before (then there is no final evaluation)."""
        if not self.started:  # found finished: its final evaluation is in eval.csv already
            return False
        return self.stopped_at is None and not self.between_steps(self.total_timesteps)

    def record_losses(self, mode: str, losses: dict) -> None:
        check_finite(losses, f"{mode} agent's")
        self.losses.setdefault(mode, {}).update(losses)

    def attempt(self, step, mode, succeeded, length, first_obs, last_obs):
        """One finished attempt: it ended at ``step``; ``first_obs``/``last_obs`` are its s_0 and s_T."""
        self.log.attempt(step, mode, succeeded, length, first_obs, last_obs)

    def evaluation(self, step, metrics: dict, frames):
        """One evaluation: ``metrics`` holds a value for each of the run's eval columns (the
        auxiliary ratio is the log's own), ``frames`` the video of its first episode, if any."""
        self.log.evaluation(step, metrics, frames)

    def curriculum(self, step, stats: dict, curriculum):
        """One curriculum update: its statistics and the picture of ``curriculum``'s goals."""
        self.log.curriculum(step, stats, curriculum)

    # ---- checkpoints ------------------------------------------------------------------------
    def save_checkpoint(self, step: int) -> str:
        """Everything the loop needs to continue at ``step`` as if nothing happened."""
        for name, agent in self.parts.get("agents", {}).items():  # a checkpoint is always a good one to go back to
            check_finite(
                {
                    net: torch.cat([t.detach().flatten().float() for t in weights.values()])
                    for net, weights in agent.state_dict().items()
                    if isinstance(weights, dict)
                },
                f"{name} agent's weights",
            )
        self.log.flush()  # the csv rows up to this step are on disk before the checkpoint that counts them
        ckpt = {
            "step": step,
            "args": asdict(self.args),
            "parts": to_plain(state_of(self.parts)),
            "loop": to_plain({f.name: getattr(self.loop, f.name) for f in fields(self.loop)}),
            "run": {"losses": self.losses, "log": to_plain(self.log.state())},
            "rng": {
                "python": to_plain(random.getstate()),
                "numpy": to_plain(np.random.get_state()),
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if self.on_cuda else [],
            },
        }
        try:
            with self.stop.held_back():  # a second signal waits until the checkpoint is whole
                self.last_checkpoint = write_checkpoint(self.dir, step, ckpt)
        except OSError as err:
            good = latest_good_checkpoint(self.dir)
            raise RunError(
                f"cannot write a checkpoint to {self.dir}: {err.strerror or err}"
                + (f"; the last good one, {good}, is untouched" if good else "")
            ) from err
        self.last_checkpoint_step = step
        return self.last_checkpoint

    # ---- the end ----------------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, kind, err, tb):
        if isinstance(err, Diverged):
            self.diverged = f"diverged at step {self.step} ({err} not finite)"
        try:
            if self.args.save_model and self.diverged is None and self.started:
                try:
                    save_model(self.dir, self.args, self.parts["agents"])  # also on a crash: the weights are finite
                except (OSError, RuntimeError) as save_err:  # never hides the error that stopped the run
                    print(f"error: the model could not be saved in {self.dir}: {save_err}", file=sys.stderr, flush=True)
            self.stop.restore()
            closing = [self.log.close] if self.log is not None else []
            closing += [self.parts[name].close for name in ("env", "eval_env") if name in self.parts]
            for close in closing:
                try:
                    close()
                except Exception:  # noqa: BLE001 -- e.g. a full disk while flushing: the first error is reported
                    pass
        finally:
            self.lock.release()
        if self.diverged is not None:
            good = latest_good_checkpoint(self.dir)
            raise Diverged(
                f"{self.diverged}; "
                + (f"last good checkpoint: {good}" if good else f"no checkpoint to go back to in {self.dir}")
            ) from err
        if isinstance(err, OSError):
            raise RunError(f"{getattr(err, 'filename', None) or self.dir}: {err.strerror or err}") from err
        return False

    def result(self) -> dict:
        if self.stop.received is not None:
            self.stop.report(self.step, self.last_checkpoint, self.args, self.name)
        else:
            print(self.closing_line(), flush=True)
        return {"run_dir": self.dir, "stopped_by": self.stop.received and int(self.stop.received)}

    def closing_line(self) -> str:
        """Where the run's logs, last checkpoint and model are, its final evaluation, and the
        command that evaluates it."""
        row = last_eval_row(self.dir) or {}
        shown = [f"{k.replace('_', ' ')} {float(v):.3f}" for k, v in row.items() if k in ("success_rate", "return")]
        model = glob.glob(os.path.join(self.dir, "*.cleanrl_model"))
        checkpoint = latest_checkpoint(self.dir)
        script = type(self.args)().exp_name + ".py"  # the default experiment name is the script's
        return (
            ("done: " if self.started else "finished already, nothing to do: ")
            + f"{self.dir}, {self.total_timesteps} steps"
            + (f" | final evaluation (step {row['step']}): {', '.join(shown)}" if row else "")
            + f" | logs: {self.dir}/eval.csv, attempts.csv, tensorboard --logdir {RUNS}"
            + (f" | last checkpoint: {checkpoint}" if checkpoint else "")
            + (f" | model: {model[0]}" if model else "")
            + f" | evaluate it: python {script} --evaluate {self.dir}"
        )


def state_of(part):
    """The checkpointable state of one part handed to Run.start (recursively for dicts)."""
    if isinstance(part, dict):
        return {k: state_of(v) for k, v in part.items()}
    if isinstance(part, np.random.Generator):
        return part.bit_generator.state
    if hasattr(part, "get_state"):  # the environments
        return part.get_state()
    return part.state()


def load_state_of(part, state) -> None:
    if isinstance(part, dict):
        for k, v in part.items():
            load_state_of(v, state[k])
    elif isinstance(part, np.random.Generator):
        part.bit_generator.state = state
    elif hasattr(part, "set_state"):
        part.set_state(state)
    else:
        part.load_state(state)


# =============================================================================================
# Logs: tensorboard, eval.csv, attempts.csv, videos, the progress line
# =============================================================================================
class RunLog:
    """What a run writes for its user: tensorboard (and wandb with --track), ``eval.csv`` (one
    row per evaluation), ``attempts.csv`` (one row per attempt, at the step it ended: its mode,
    success and length, where it started and ended in the forward goal space, phi_f(s_0) as
    ``start_<i>`` and phi_f(s_T) as ``end_<i>`` per coordinate, and ``start_to_rho0``, the
    distance of phi_f(s_0) to the nearest of the run's rho_0 goals),
    ``curriculum.jsonl`` (one record per curriculum update, at its step), videos, and the
    progress line with SPS and ETA.  It also keeps the statistics those report over the
    recent attempts.  A resumed run drops whatever the killed one logged after its checkpoint."""

    def __init__(self, args, run_dir, resume_step, total_timesteps, eval_columns, rho0_goals):
        from torch.utils.tensorboard import SummaryWriter

        self.args, self.task, self.rho0_goals = args, envs_reset_free.get_task(args.env_id), rho0_goals
        run_name = os.path.basename(run_dir)
        if args.track:
            import wandb

            wandb.init(
                project=args.wandb_project_name,
                entity=args.wandb_entity,
                sync_tensorboard=True,
                config=vars(args),
                name=run_name,
                save_code=True,
            )
        # tensorboard writes from a thread of its own: a full disk or a file-size limit there would
        # print a traceback and leave the run going without its events; it stops at the next log instead
        self.writer_failure, self.thread_hook = None, threading.excepthook
        threading.excepthook = self.thread_failed
        try:
            self.writer = SummaryWriter(run_dir, purge_step=resume_step or None)
        except BaseException:
            threading.excepthook = self.thread_hook
            raise
        if not resume_step:
            table = "\n".join(f"|{k}|{v}|" for k, v in asdict(args).items())
            self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)
            write_run_config(run_dir, asdict(args))  # what a resume is checked against
        self.video_dir = f"videos/{run_name}" if args.capture_video else None
        if self.video_dir:
            os.makedirs(self.video_dir, exist_ok=True)
        self.eval_columns = ["step", "wall_seconds"] + list(eval_columns)
        self.eval_csv = open_csv(os.path.join(run_dir, "eval.csv"), ",".join(self.eval_columns), resume_step)
        self.attempts_csv = open_csv(
            os.path.join(run_dir, "attempts.csv"), attempts_header(len(self.task.phi_f)), resume_step + 1
        )
        # curriculum updates are logged at the step they run in, before the step's end: a checkpoint
        # at step S holds those of the steps before S, as eval.csv's rows.  The file is created by the
        # first update (runs without a curriculum have none).
        self.curriculum_path = os.path.join(run_dir, CURRICULUM_LOG)
        prune_curriculum_log(self.curriculum_path, resume_step)
        self.curriculum_file = None
        self.total_timesteps = total_timesteps
        self.start_time = time.time()
        # the last 20 progress lines (step, time), for the ETA from recent speed: a window of several
        # log intervals spans evaluations and curriculum updates, so the ETA does not jump after each
        self.recent_logs = collections.deque([(resume_step, self.start_time)], maxlen=ETA_WINDOW)
        self.recent_modes = collections.deque(maxlen=1000)  # 1 = auxiliary attempt (Fig. fb-ratio)
        self.recent_forward_success = collections.deque(maxlen=100)
        self.eval_success = float("nan")
        self.picture_interval = None  # the eval interval of the last curriculum picture

    def state(self) -> dict:
        return {
            "recent_modes": list(self.recent_modes),
            "recent_forward_success": list(self.recent_forward_success),
            "eval_success": self.eval_success,
            "picture_interval": self.picture_interval,
            "elapsed": time.time() - self.start_time,
        }

    def load_state(self, state: dict) -> None:
        self.recent_modes.extend(state["recent_modes"])
        self.recent_forward_success.extend(state["recent_forward_success"])
        self.eval_success = state["eval_success"]
        self.picture_interval = state["picture_interval"]
        self.start_time = time.time() - state["elapsed"]
        self.recent_logs = collections.deque([(self.recent_logs[0][0], time.time())], maxlen=ETA_WINDOW)

    def auxiliary_ratio(self) -> float:
        return float(np.mean(self.recent_modes)) if self.recent_modes else 0.0

    def attempt(self, step, mode, succeeded, length, first_obs, last_obs):
        self.recent_modes.append(mode == "auxiliary")
        if mode == "forward":
            self.recent_forward_success.append(succeeded)
        goals = self.task.phi_f_of(np.stack([first_obs, last_obs]))
        start, end = goals[:, : len(self.task.phi_f)]
        to_rho0 = self.task.goal_distance(goals[0], self.rho0_goals).min()
        where = ",".join(f"{x:.4f}" for x in [*start, *end, to_rho0])
        self.attempts_csv.write(f"{step},{mode},{int(succeeded)},{length},{where}\n")

    def evaluation(self, step, metrics: dict, frames):
        """One eval.csv row (plus the auxiliary ratio over the last 1000 attempts), eval/* in
        tensorboard, the video of the first episode, and an [eval] line."""
        self.check_writer()
        values = dict(metrics, auxiliary_ratio=self.auxiliary_ratio())
        self.eval_success = metrics["success_rate"]
        self.eval_csv.write(
            ",".join(
                [str(step), f"{time.time() - self.start_time:.1f}"]
                + [f"{values[c]:.6g}" for c in self.eval_columns[2:]]
            )
            + "\n"
        )
        self.eval_csv.flush()
        self.attempts_csv.flush()  # a reader of a live run sees its attempts up to this evaluation
        for key, value in metrics.items():
            self.writer.add_scalar(f"eval/{key}", value, step)
        if frames:
            import imageio

            path = f"{self.video_dir}/eval_step{step}.mp4"
            imageio.mimsave(path, frames, fps=25)
            if self.args.track:
                import wandb

                wandb.log({"videos/eval": wandb.Video(path, format="mp4")}, commit=False)
        shown = {
            "success_rate": ("success", ".2f"),
            "return": ("return", "7.2f"),
            "normalized_distance": ("normalized distance", ".3f"),
            "deployed_policy_metric": ("D(A)", ".0f"),
        }
        print(
            f"[eval] step {step:>9d} | " + " | ".join(f"{shown[k][0]} {v:{shown[k][1]}}" for k, v in metrics.items()),
            flush=True,
        )

    def curriculum(self, step, stats: dict, curriculum):
        """One curriculum update: curriculum/* scalars and the picture ``curriculum/goals`` in
        tensorboard, and one record in curriculum.jsonl."""
        for key, value in stats.items():
            self.writer.add_scalar(f"curriculum/{key}", value, step)
        interval = step // max(self.args.eval_frequency, 1)
        if interval != self.picture_interval:  # a picture costs ~0.2 s: one per evaluation interval
            self.picture_interval = interval
            from benchmarks.figures import curriculum_picture  # matplotlib: only where a run draws

            picture = curriculum_picture(curriculum.task, curriculum, step=step)
            self.writer.add_image("curriculum/goals", picture, step, dataformats="HWC")
        if self.curriculum_file is None:
            self.curriculum_file = open(self.curriculum_path, "a")
        self.curriculum_file.write(json.dumps(curriculum_record(step, stats, curriculum), separators=(",", ":")) + "\n")
        self.curriculum_file.flush()  # whole records for a reader while the run goes on

    def progress(self, step, losses: dict, terminal_only=False):
        """The progress line; with ``terminal_only`` (the 30-second lines between two log steps)
        nothing goes to tensorboard, so the logged points never depend on the machine's speed."""
        self.check_writer()
        elapsed = max(time.time() - self.start_time, 1e-9)
        sps = int(step / elapsed)
        fwd_success = float(np.mean(self.recent_forward_success)) if self.recent_forward_success else 0.0
        if not terminal_only:
            self.writer.add_scalar("charts/SPS", sps, step)
            self.writer.add_scalar("charts/auxiliary_episode_ratio", self.auxiliary_ratio(), step)
            self.writer.add_scalar("charts/forward_attempt_success", fwd_success, step)
            for m, ls in losses.items():
                for key, value in ls.items():
                    self.writer.add_scalar(f"losses/{m}_{key}", float(value), step)
        now = time.time()
        if self.recent_logs[0][0] < self.args.learning_starts <= step:  # the window starts with the updates
            self.recent_logs.clear()
        first_step, first_time = self.recent_logs[0] if self.recent_logs else (step, now)
        recent_sps = (step - first_step) / max(now - first_time, 1e-9)
        self.recent_logs.append((step, now))
        eta = format_duration((self.total_timesteps - step) / recent_sps) if recent_sps > 0 else "?"
        if step < self.args.learning_starts:  # random-action steps without updates say nothing of the speed to come
            eta = f"? (gradient updates start at step {self.args.learning_starts})"
        print(
            f"step {step:>9d}/{self.total_timesteps} | SPS {sps:5d} | ETA {eta} | "
            f"eval success {self.eval_success:.2f} | "
            f"forward attempt success {fwd_success:.2f} | auxiliary ratio {self.auxiliary_ratio():.2f}",
            flush=True,
        )

    def thread_failed(self, hook_args):
        if isinstance(hook_args.exc_value, OSError):
            self.writer_failure = hook_args.exc_value
        else:
            self.thread_hook(hook_args)

    def check_writer(self):
        if self.writer_failure is not None:
            err = self.writer_failure
            raise RunError(f"tensorboard cannot write its events file: {err.strerror or err}")

    def flush(self):
        self.check_writer()
        for f in (self.eval_csv, self.attempts_csv, self.curriculum_file):
            if f is not None:
                f.flush()
                os.fsync(f.fileno())

    def close(self):
        try:
            self.writer.close()
        finally:
            threading.excepthook = self.thread_hook
        self.eval_csv.close()
        self.attempts_csv.close()
        if self.curriculum_file is not None:
            self.curriculum_file.close()


def attempts_header(n_coordinates: int) -> str:
    """attempts.csv's header for a forward goal space of ``n_coordinates`` coordinates."""
    where = [f"{end}_{i}" for end in ("start", "end") for i in range(n_coordinates)] + ["start_to_rho0"]
    return ",".join(["step", "mode", "succeeded", "length", *where])


def open_csv(path: str, header: str, keep_before: int):
    """One of the run's csv logs, for appending.  A resumed run keeps the rows whose step is before
    ``keep_before`` (what the checkpoint had logged) and drops those the killed run wrote after
    it, so no row is duplicated or missing.  Lines that are not complete rows (a kill may have cut
    the last one; a foreign line) are dropped too."""
    rows = []
    if keep_before and os.path.exists(path):
        with open(path) as f:
            lines = f.read().split("\n")[1:-1]  # complete lines only: a kill may have cut the last one
        for line in lines:
            first = line.split(",")[0]
            if line.count(",") == header.count(",") and first.isdigit() and int(first) < keep_before:
                rows.append(line)
    write_atomic(path, "\n".join([header] + rows) + "\n")  # a kill while rewriting never loses the rows
    return open(path, "a")


def write_run_config(run_dir: str, args: dict) -> None:
    """run_config.json: the run's flags, its checkpoints' format and the code's git commit."""
    config = args | {"checkpoint_format": CHECKPOINT_FORMAT} | code_version()
    write_atomic(os.path.join(run_dir, "run_config.json"), json.dumps(config, indent=1))


def last_eval_row(run_dir: str) -> Optional[dict]:
    """eval.csv's last whole row as {column: text}, or None when there is none."""
    try:
        with open(os.path.join(run_dir, "eval.csv"), newline="") as f:
            rows = [row for row in csv.DictReader(f) if row.get("step", "").isdigit() and None not in row.values()]
    except OSError:
        return None
    return rows[-1] if rows else None


def write_atomic(path: str, text: str) -> None:
    with open(path + ".tmp", "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(path + ".tmp", path)


# On a CPU without bf16 matmul instructions torch emulates bfloat16, and --bf16 costs instead of
# paying: on a 2-core AMD EPYC without them, IBC at the paper's sizes did 0.3 env steps/s with
# --bf16 against 7-8 in fp32 (benchmarks/bench_speed.py, one torch thread).
BF16_WITHOUT_HARDWARE = (
    "warning: --bf16 on a CPU without bf16 instructions (no avx512_bf16, amx_bf16 or Arm bf16 in "
    "/proc/cpuinfo): torch emulates bfloat16 there, and training runs many times slower than in fp32; drop --bf16"
)


def cpu_lacks_bf16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """True where ``cpuinfo`` lists the CPU's flags and none is a bf16 matmul instruction (x86's
    avx512_bf16 or amx_bf16, Arm's bf16); False where the flags cannot be read (macOS, Windows)."""
    try:
        with open(cpuinfo) as f:
            lines = f.read().splitlines()
    except OSError:
        return False
    flags = set()
    for line in lines:
        if line.startswith(("flags", "Features")) and ":" in line:  # x86, Arm
            flags.update(line.split(":", 1)[1].split())
    return bool(flags) and not flags & {"avx512_bf16", "amx_bf16", "bf16"}


def format_duration(seconds: float) -> str:
    seconds = int(seconds)
    return (
        f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"
    )


# =============================================================================================
# One process per run; stop signals
# =============================================================================================
class RunLock:
    """An exclusive lock on ``<run_dir>/run.lock`` for the life of the run (the file holds the
    pid), so that a second process on the same run is refused instead of mixing its logs in."""

    def __init__(self, run_dir: str):
        self.path = os.path.join(run_dir, "run.lock")
        try:
            self.file = open(self.path, "a+")
        except OSError as err:
            raise RunError(f"cannot create {self.path}: {err.strerror or err}") from err
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.close()
            raise RunError(
                f"{run_dir} is in use by process {lock_holder(run_dir) or '?'}: "
                "one process per run (wait for it, or choose another --run-name)"
            ) from None
        except OSError as err:
            self.file.close()
            raise RunError(f"cannot lock {self.path}: {err.strerror or err}") from err
        try:
            self.file.seek(0)
            self.file.truncate()
            self.file.write(f"{os.getpid()}\n")
            self.file.flush()
        except OSError as err:
            self.release()
            raise RunError(f"cannot write {self.path}: {err.strerror or err}") from err

    def release(self):
        if not self.file.closed:
            fcntl.flock(self.file, fcntl.LOCK_UN)
            self.file.close()


def lock_holder(run_dir: str) -> Optional[int]:
    """The pid of the process that holds the run's lock now, or None if nobody does."""
    path = os.path.join(run_dir, "run.lock")
    if not os.path.isfile(path):  # none yet, or not a file: RunLock says what is wrong
        return None
    with open(path) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            text = f.read().strip()
            return int(text) if text.isdigit() else -1
        fcntl.flock(f, fcntl.LOCK_UN)
    return None


class StopSignals:
    """SIGINT, SIGTERM (timeouts, docker stop, schedulers), SIGHUP (a closed terminal or ssh
    session) and SIGUSR1/SIGUSR2 (schedulers' warnings) end the run after the current step: a
    checkpoint is written, the model saved and the logs closed, then main exits with 128 + the
    signal number.  A second SIGINT or SIGTERM stops at once, even inside an evaluation.
    ``received`` is the first signal's number (None: none yet)."""

    def __init__(self):
        self.received, self.previous, self.holding, self.held = None, {}, False, False
        names = ("SIGINT", "SIGTERM", "SIGHUP", "SIGUSR1", "SIGUSR2")
        handled = [getattr(signal, n) for n in names if hasattr(signal, n)]
        if threading.current_thread() is threading.main_thread():  # signals reach the main thread only
            # a signal started ignored stays ignored: `nohup python ... &` survives a closed terminal
            self.previous = {
                sig: signal.signal(sig, self._handle) for sig in handled if signal.getsignal(sig) is not signal.SIG_IGN
            }

    def _handle(self, signum, frame):
        urgent = (signal.SIGINT, signal.SIGTERM)
        if self.received is None:
            self.received = signum
            again = "; send it again to stop at once" if signum in urgent else ""
            os.write(
                2,
                f"{signal.Signals(signum).name}: stopping after the current step or evaluation, "
                f"with a checkpoint{again}\n".encode(),
            )  # os.write: safe inside a handler
        elif self.received in urgent and signum in urgent:  # a scheduler's warning then its SIGTERM is no second stop
            if self.holding:
                self.held = True
            else:
                raise KeyboardInterrupt

    @contextlib.contextmanager
    def held_back(self):
        """While a checkpoint is written, a second stop signal waits, then stops at once."""
        self.holding = True
        try:
            yield
        finally:
            self.holding = False
        if self.held:
            raise KeyboardInterrupt

    def restore(self):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)

    def report(self, step, last_checkpoint, args, run_name):
        resume = "run the same command to resume)" if args.run_name else f"resume with --run-name {run_name})"
        print(
            f"stopped by {signal.Signals(self.received).name} at step {step}: logs closed"
            + (", model saved" if args.save_model else "")
            + (f", checkpoint {last_checkpoint} (" + resume if last_checkpoint else ""),
            flush=True,
        )


def save_model(run_dir, args, agents):
    path = os.path.join(run_dir, f"{args.exp_name}.cleanrl_model")
    try:
        torch.save({m: a.state_dict() for m, a in agents.items()} | {"args": asdict(args)}, path + ".tmp")
        os.replace(path + ".tmp", path)  # a second signal during the save never tears the model
    finally:
        if os.path.exists(path + ".tmp"):
            os.remove(path + ".tmp")
    print(f"model saved to {path}", flush=True)


def load_trained(path: str, args_class) -> dict:
    """What ``--evaluate PATH`` and ``load_agent`` need of a trained run: the run's flags (also as
    ``run_args``, an ``args_class``), each agent's weights, and the evaluation env's state where there
    is one.  PATH is a run directory (its newest checkpoint that verifies, else its saved model), a
    checkpoint file, or a ``--save-model`` file; a run of the other script is refused.  With a
    checkpoint the evaluation env continues where the run's own evaluations were, so the same
    number of episodes repeats the run's last evaluation exactly."""
    if os.path.isdir(path):
        found = latest_good_checkpoint(path) or next(
            iter(sorted(glob.glob(os.path.join(path, "*.cleanrl_model")))), None
        )
        if found is None:
            raise RunError(
                f"{path} holds no checkpoint that verifies and no saved model (--save-model): nothing to evaluate"
            )
        path = found
    if not os.path.isfile(path):
        raise RunError(f"--evaluate {path}: no such run directory, checkpoint or model file")
    if path.endswith(".pt"):
        problem = verify_checkpoint(path)
        if problem is not None:
            raise RunError(f"{path} is damaged ({problem})")
        ckpt = load_checkpoint(path)
        parts, step = ckpt["parts"], ckpt["step"]
        trained = {"args": ckpt["args"], "agents": parts["agents"], "eval_env": parts["eval_env"], "step": step}
    else:
        try:
            model = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 -- whatever torch says, the file is not a model of ours
            raise RunError(f"{path} is not a model saved by --save-model ({type(err).__name__})") from err
        trained = {"args": model.pop("args"), "agents": model, "eval_env": None, "step": None}
    foreign = sorted(set(trained["args"]) - {f.name for f in fields(args_class)})
    if foreign:  # the default experiment name is the script's
        raise RunError(
            f"{path} was trained by {trained['args'].get('exp_name', 'another script')}.py, not by this "
            f"script (its flags {', '.join(foreign[:3])} are not this script's): evaluate it with that script"
        )
    return trained | {"source": path, "run_args": args_class(**trained["args"])}


# =============================================================================================
# Checkpoint files: atomic, with a sha256 digest beside each, the last two kept
# =============================================================================================
def checkpoint_step(path: str) -> int:
    return int(os.path.basename(path)[len("checkpoint_") : -len(".pt")])


def list_checkpoints(run_dir: str) -> list:
    """The run's checkpoints, oldest first."""
    return sorted(glob.glob(os.path.join(run_dir, "checkpoint_*.pt")), key=checkpoint_step)


def latest_checkpoint(run_dir: str) -> Optional[str]:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def file_digest(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def verify_checkpoint(path: str) -> Optional[str]:
    """None if the checkpoint's bytes match the digest written beside it, else what is wrong."""
    try:
        with open(path + ".sha256") as f:
            expected = f.read().strip()
    except FileNotFoundError:
        return "no digest beside it"
    except OSError as err:  # cannot tell: never shelve a checkpoint that may be good
        raise RunError(f"cannot read {path}.sha256: {err.strerror or err}") from err
    try:
        actual = file_digest(path)
    except OSError as err:
        raise RunError(f"cannot read {path}: {err.strerror or err}") from err
    return None if actual == expected else "its bytes do not match its sha256 digest"


def latest_good_checkpoint(run_dir: str) -> Optional[str]:
    return next((p for p in reversed(list_checkpoints(run_dir)) if verify_checkpoint(p) is None), None)


def write_checkpoint(run_dir: str, step: int, ckpt: dict, keep: int = 2) -> str:
    """Atomic: written under a temporary name, its digest written beside it, then renamed, so a
    kill or a full disk during the write leaves the previous checkpoint usable.  Keeps the last
    ``keep``."""
    path = os.path.join(run_dir, f"checkpoint_{step:012d}.pt")
    try:
        with open(path + ".tmp", "wb") as f:
            try:
                torch.save(ckpt, f)
            except RuntimeError as err:  # torch's writer wraps a full disk (or an interrupt) in a RuntimeError
                if isinstance(err.__context__, (OSError, KeyboardInterrupt)):
                    raise err.__context__ from None
                raise
            f.flush()
            os.fsync(f.fileno())  # on disk before the rename, so a crash cannot leave a torn latest file
        write_atomic(path + ".sha256", file_digest(path + ".tmp") + "\n")
        os.replace(path + ".tmp", path)
    except BaseException:
        for leftover in (path + ".tmp",):
            if os.path.exists(leftover):
                os.remove(leftover)
        raise
    for stale in glob.glob(os.path.join(run_dir, "checkpoint_*.pt.tmp")):
        os.remove(stale)
    for old in list_checkpoints(run_dir)[:-keep]:
        os.remove(old)
        if os.path.exists(old + ".sha256"):
            os.remove(old + ".sha256")
    return path


def load_checkpoint(path: str) -> dict:
    ckpt = torch.load(path, map_location="cpu", weights_only=True)  # tensors and plain python only
    return from_plain(ckpt)


def to_plain(x):
    """numpy -> tagged torch tensors and python scalars, so that a checkpoint loads with
    weights_only=True and every numpy array comes back as one (torch tensors stay tensors)."""
    if isinstance(x, np.ndarray):
        return {
            "__ndarray__": torch.from_numpy(np.ascontiguousarray(x.astype(np.int64) if x.dtype == np.uint32 else x)),
            "dtype": str(x.dtype),
        }
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, dict):
        return {k: to_plain(v) for k, v in x.items()}
    if isinstance(x, (list, collections.deque)):
        return [to_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(to_plain(v) for v in x)
    return x


def from_plain(x):
    if isinstance(x, dict):
        if "__ndarray__" in x:
            return x["__ndarray__"].numpy().astype(x["dtype"], copy=False)
        return {k: from_plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [from_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(from_plain(v) for v in x)
    return x


# =============================================================================================
# Run names and resume checks
# =============================================================================================
def variant_name(args) -> str:
    """A short name for the variant a run trains (part of the default run name)."""
    if args.oracle:
        return "oracle"
    if not args.auxiliary and not args.curriculum:
        return "naive-eval-goals" if args.task_goals == "eval" else "naive"
    if not args.auxiliary:
        return "ibc-no-auxiliary"
    if args.always_auxiliary:
        return "fbrl" if not args.curriculum else "ibc-always-auxiliary"
    return "ibc" if args.curriculum else "ibc-no-bidirectional"


def default_run_name(args) -> str:
    """env id, experiment, variant, seed, start time and process id: unique even for two
    starts in the same second."""
    name = f"{args.env_id}__{args.exp_name}__{variant_name(args)}__{args.seed}__{int(time.time())}_{os.getpid()}"
    suffix = 1
    while os.path.exists(os.path.join(RUNS, name + (f"_{suffix}" if suffix > 1 else ""))):
        suffix += 1  # a second run of this process within the same second
    return name + (f"_{suffix}" if suffix > 1 else "")


FOREIGN = (
    "{} already exists, holds no checkpoint to resume from and has logs past step 0: choose another "
    "--run-name, or delete that directory to start the run again (a finished or foreign run is never mixed into)"
)


def dir_status(run_dir: str, total_timesteps: int) -> str:
    """What an existing run directory is to a command: "new" (no directory, or empty);
    "finished" (its final evaluation at ``total_timesteps`` is in eval.csv, after its last
    checkpoint); "resume" (it has checkpoints); "reusable" (stopped before its first checkpoint and
    evaluated at most at step 0: nothing to lose, only the files a run writes); "foreign" (anything
    else)."""
    names = set(os.listdir(run_dir)) - {"run.lock"} if os.path.isdir(run_dir) else set()
    if not names:
        return "new"
    row, latest = last_eval_row(run_dir), latest_checkpoint(run_dir)
    if (
        row is not None
        and int(row["step"]) >= total_timesteps
        and (latest is None or checkpoint_step(latest) >= total_timesteps)
    ):
        return "finished"
    if any(n.startswith("checkpoint_") for n in names):
        return "resume"
    own = {"eval.csv", "attempts.csv", "run_config.json", CURRICULUM_LOG}
    if (row is None or int(row["step"]) == 0) and all(n in own or n.startswith("events.out.tfevents.") for n in names):
        return "reusable"
    return "foreign"


def check_resume(args, check_lock=True) -> list:
    """An existing run directory is resumed only from its own checkpoint, by one process, and
    with the same flags (``check_lock=False``: the caller holds the lock itself).  Its flags are
    its run_config.json, or where that file is missing, its newest checkpoint's own copy."""
    run_dir = os.path.join(RUNS, args.run_name)
    if not os.path.isdir(run_dir):
        return [f"{run_dir} exists and is not a directory: choose another --run-name"]
    holder = lock_holder(run_dir) if check_lock else None
    if holder is not None:
        return [f"{run_dir} is in use by process {holder}: one process per run"]
    total = args.total_timesteps or envs_reset_free.get_task(args.env_id).total_timesteps
    status = dir_status(run_dir, total)
    if status in ("new", "reusable"):
        return []
    latest, config = latest_good_checkpoint(run_dir), os.path.join(run_dir, "run_config.json")
    if status == "foreign" or (latest is None and not os.path.exists(config)):
        return [FOREIGN.format(run_dir)]
    if os.path.exists(config):
        try:
            with open(config) as f:
                saved = json.load(f)
            if not isinstance(saved, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as err:
            recover = f"; its checkpoint {latest} verifies: delete {config} to resume from the checkpoint's flags"
            return [f"{config} is damaged ({err})" + (recover if latest else ": choose another --run-name")]
    else:  # the checkpoint's own copy of the flags, and this version's layout (a misfit is refused on restore)
        saved = load_checkpoint(latest)["args"] | {"checkpoint_format": CHECKPOINT_FORMAT}
    layout = saved.pop("checkpoint_format", 1)
    if layout != CHECKPOINT_FORMAT:
        return [
            f"{run_dir} was checkpointed by another version of this script (checkpoint format {layout}, "
            f"this one reads {CHECKPOINT_FORMAT}): choose another --run-name"
        ]
    for key in ("git_commit", "git_dirty"):  # the code that ran; benchmarks/reproduce.py checks it
        saved.pop(key, None)
    new = json.loads(json.dumps(asdict(args)))
    defaults = json.loads(json.dumps(asdict(type(args)())))  # a flag added since the run started had its default
    saved = defaults | saved
    errors = [
        f"--{k.replace('_', '-')} {new.get(k)} contradicts {saved.get(k)} of the checkpointed run {run_dir}: "
        "resume with the same flags, or choose another --run-name"
        for k in sorted(set(saved) | set(new))
        if k not in RESUMABLE_CHANGES and saved.get(k) != new.get(k)
    ]
    if latest is not None and total < checkpoint_step(latest):
        errors.append(
            f"--total-timesteps {total} is below the checkpoint's step {checkpoint_step(latest)}: "
            "a run is never shortened"
        )
    return errors


# =============================================================================================
# Flag checks shared by both scripts
# =============================================================================================
# integer flags that may be zero; every other integer flag must be positive
MAY_BE_ZERO = {"seed", "checkpoint_frequency", "random_steps", "learning_starts", "her_future_k", "goal_draws"}
DEFAULT_UPPER_BOUND = 2**62  # of an integer flag without a bound of its own in UPPER_BOUNDS
UPPER_BOUNDS = {
    "num_eval_episodes": 100_000,
    "critic_hidden_depth": 64,
    "actor_hidden_depth": 64,
    "trunk_dim": 100_000,
    "curriculum_value_samples": 10_000,
    "threads": 1024,
}  # network widths, buffer and pool sizes: bounded by memory
# every float flag of both scripts: (low, high, low allowed, high allowed).  Fractions are stated as
# intervals; the others as a sign and a limit far above any useful value (past it a run only diverges).
FLOAT_RANGES = {
    "gamma": (0.0, 1.0, False, False),
    "critic_target_tau": (0.0, 1.0, False, True),
    "relabel_next_prob": (0.0, 1.0, False, False),
    "learning_rate": (0.0, 1e6, False, True),
    "temperature_lr": (0.0, 1.0, True, True),
    "init_temperature": (0.0, 1e3, False, True),
    "min_temperature": (0.0, 1e3, False, True),
    "curriculum_c": (0.0, 1e6, True, True),
    "lipschitz_l": (0.0, 1e6, False, True),
    "w_clipping": (0.0, 1e6, False, True),
}


def number_error(name: str, value) -> Optional[str]:
    """What is wrong with the value of a numeric flag (None: nothing): not finite, below its
    lowest value or above its limit (UPPER_BOUNDS, FLOAT_RANGES)."""
    flag = f"--{name.replace('_', '-')}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return f"{flag} must be finite, got {value}"
        low, high, low_ok, high_ok = FLOAT_RANGES[name]
        if low < value < high or (value == low and low_ok) or (value == high and high_ok):
            return None
        if high == 1.0:
            interval = ("[" if low_ok else "(") + f"{low:g}, {high:g}" + ("]" if high_ok else ")")
            return f"{flag} must be in {interval}, got {value}"
        if value <= low:
            return f"{flag} must be {'>= 0' if low_ok else 'positive'}, got {value}"
        return f"{flag} {value} is above its limit {high:g}"
    if value < 0 or (value == 0 and name not in MAY_BE_ZERO):
        return f"{flag} must be {'>= 0' if name in MAY_BE_ZERO else 'positive'}, got {value}"
    limit = UPPER_BOUNDS.get(name, DEFAULT_UPPER_BOUND)
    return f"{flag} {value} is above its limit {limit}" if value > limit else None


def available_memory_bytes() -> int:
    """MemAvailable (free memory plus reclaimable cache) where the system reports it."""
    try:
        with open("/proc/meminfo") as f:
            return next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable:"))
    except (OSError, StopIteration, ValueError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 2**62


def check_memory(args, bytes_per_transition: Callable) -> list:
    """Refuse sizes whose buffers would not fit in memory (they are filled lazily, so numpy would
    only fail hours in), whose networks would not (weights, Adam's moments and the target
    critic: about 6 copies), or whose curriculum cost tensor (pool x attempt length x K) would not."""
    task = envs_reset_free.get_task(args.env_id)
    agents = 1 if (args.oracle or not args.auxiliary) else 2
    buffers = agents * args.buffer_size * bytes_per_transition(task)
    curriculum = (
        0
        if not args.curriculum
        else 4
        * 8
        * args.curriculum_pool_size
        * (task.attempt_length + 1)
        * (args.num_curriculum_goals + task.observation_dim)
    )
    width = max(args.critic_hidden_dim, args.actor_hidden_dim)
    depth = max(args.critic_hidden_depth, args.actor_hidden_depth)
    # actor, two Q heads, two target heads; 4-byte weights, each with Adam's two moments
    networks = agents * 5 * 12 * (depth * width * width + width * (task.observation_dim + 2 * task.goal_dim + 64))
    available = available_memory_bytes()
    errors = []
    if buffers > available:
        errors.append(
            f"--buffer-size {args.buffer_size} needs {buffers / 2**30:.1f} GiB for {agents} replay buffer(s), "
            f"more than the {available / 2**30:.1f} GiB available"
        )
    if networks > available:
        errors.append(
            f"--critic-hidden-dim {args.critic_hidden_dim} / --actor-hidden-dim {args.actor_hidden_dim} need "
            f"{networks / 2**30:.1f} GiB of networks, more than the {available / 2**30:.1f} GiB available"
        )
    if curriculum > available:
        errors.append(
            f"--curriculum-pool-size {args.curriculum_pool_size} with --num-curriculum-goals "
            f"{args.num_curriculum_goals} needs {curriculum / 2**30:.1f} GiB per curriculum update, "
            f"more than the {available / 2**30:.1f} GiB available"
        )
    return errors


def numeric_flags(args_class) -> dict:
    """--flag -> int or float, for every numeric flag of ``args_class``."""
    kinds = {int: int, Optional[int]: int, "int": int, float: float, "float": float}
    return {f"--{f.name.replace('_', '-')}": kinds[f.type] for f in fields(args_class) if f.type in kinds}


def number_token_errors(argv: list, args_class) -> list:
    """A numeric flag given something that is not a number, as one line (tyro would draw a box)."""
    numeric, errors = numeric_flags(args_class), []
    for i, token in enumerate(argv):
        name, eq, value = token.partition("=")
        if name in numeric and (eq or i + 1 < len(argv)):
            text = value if eq else argv[i + 1]
            try:
                numeric[name](text)
            except ValueError:
                if text != "None":  # tyro's own spelling of an optional flag's default
                    kind = "an integer" if numeric[name] is int else "a number"
                    errors.append(f"{name} takes {kind}, got {text[:60]!r}")
    return errors


def parse_step_counts(argv: list, args_class) -> list:
    """Accept integer-valued scientific notation for integer flags: --total-timesteps 2e6."""
    int_flags = {flag for flag, kind in numeric_flags(args_class).items() if kind is int}
    out, expect = [], False
    for token in argv:
        name, eq, value = token.partition("=")
        if expect or (eq and name in int_flags):
            text = token if expect else value
            try:
                number = float(text)
                if "e" in text.lower() and number.is_integer():
                    text = str(int(number))
            except ValueError:
                pass
            token = text if expect else f"{name}={text}"
        expect = (not eq) and token in int_flags
        out.append(token)
    return out


def check_args(args, bytes_per_transition: Callable) -> list:
    """The flag checks both scripts share, one message each: finite numbers, positive sizes with
    sane upper bounds, plain names, a resumable run directory, memory, and the variant flags."""
    try:
        envs_reset_free.get_task(args.env_id)
    except ValueError as err:
        return [str(err)]
    errors = [] if not args.track or importlib.util.find_spec("wandb") else ["--track needs wandb: pip install wandb"]
    for f in fields(args):
        value = getattr(args, f.name)
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        if numeric and f.name not in ("total_timesteps", "seed") and (problem := number_error(f.name, value)):
            errors.append(problem)
    if not 0 <= args.seed < 2**32:
        errors.append(f"--seed must be in [0, 2**32 - 1] (numpy's seed range), got {args.seed}")
    if args.total_timesteps is not None and not 0 < args.total_timesteps <= DEFAULT_UPPER_BOUND:
        errors.append(f"--total-timesteps must be in [1, {DEFAULT_UPPER_BOUND}], got {args.total_timesteps}")
    if errors:  # a value out of its range: the checks of how flags fit together would only repeat it
        return errors
    for flag, name in (("--exp-name", args.exp_name), ("--run-name", args.run_name)):
        if name is not None and (
            not name or "/" in name or os.sep in name or ".." in name or name.startswith(".") or len(name) > MAX_NAME
        ):
            errors.append(
                f"{flag} {name[:60]!r} must be a plain name of at most {MAX_NAME} characters: "
                "no path separators, no leading '.', no '..'"
            )
    if not errors and args.run_name and os.path.lexists(os.path.join(RUNS, args.run_name)):
        errors += check_resume(args)
    if os.path.exists(RUNS) and not os.path.isdir(RUNS):
        errors.append(f"{RUNS} exists and is not a directory: the runs are written there")
    elif os.path.isdir(RUNS) and not os.access(RUNS, os.W_OK | os.X_OK):
        errors.append(f"{RUNS} is not writable: the runs are written there")
    total = args.total_timesteps or envs_reset_free.get_task(args.env_id).total_timesteps
    if total <= args.learning_starts:
        errors.append(
            f"--total-timesteps {total} is not above --learning-starts {args.learning_starts}: "
            "no gradient step would ever run"
        )
    if not errors:
        errors += check_memory(args, bytes_per_transition)
    if args.batch_size > args.buffer_size:
        errors.append(f"--batch-size {args.batch_size} is larger than --buffer-size {args.buffer_size}")
    if args.curriculum and args.num_curriculum_goals > args.curriculum_pool_size:
        errors.append(
            f"--num-curriculum-goals {args.num_curriculum_goals} exceeds --curriculum-pool-size "
            f"{args.curriculum_pool_size}: the matching needs at least K candidate trajectories"
        )
    if args.always_auxiliary and not args.auxiliary:
        errors.append("--always-auxiliary contradicts --no-auxiliary")
    if args.task_goals == "eval" and args.curriculum and not args.oracle:
        errors.append("--task-goals eval applies only without the curriculum (--no-curriculum): it has its own goals")
    if args.oracle and (args.always_auxiliary or not args.auxiliary):
        errors.append("--oracle trains one agent episodically: it takes neither --always-auxiliary nor --no-auxiliary")
    return errors


# =============================================================================================
# The entry point
# =============================================================================================
def open_trained(args, args_class):
    """--evaluate PATH: the trained run (``load_trained``), the device, and its evaluation env,
    seeded as the run seeded it and, from a checkpoint, where the run's own evaluations were, so
    the run's last evaluation repeats exactly."""
    trained = load_trained(args.evaluate, args_class)
    run_args = trained["run_args"]  # the trained run's sizes and env
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    render_mode = "rgb_array" if args.capture_video else None
    eval_env = envs_reset_free.make_eval_env(run_args.env_id, seed=run_args.seed + 10_000, render_mode=render_mode)
    if trained["eval_env"] is not None:
        eval_env.set_state(trained["eval_env"])
    return trained, device, eval_env


def report_evaluation(trained: dict, metrics: dict, frames) -> dict:
    """The one line --evaluate prints, then the video of its first episode (--capture-video): a
    video that cannot be written is one error after the metrics, never instead of them."""
    at = f" (step {trained['step']})" if trained["step"] is not None else ""
    shown = " | ".join(f"{k.replace('_', ' ')} {v:.3f}" for k, v in metrics.items())
    print(f"[evaluate] {trained['source']}{at} | {trained['args']['env_id']} | {shown}", flush=True)
    if frames:
        import imageio

        name = os.path.basename(os.path.dirname(os.path.abspath(trained["source"])))
        path = f"videos/{name}/evaluate_{os.path.basename(trained['source'])}.mp4"
        try:
            os.makedirs(f"videos/{name}", exist_ok=True)
            imageio.mimsave(path, frames, fps=25)
        except OSError as err:
            raise RunError(
                f"the evaluation ran, but its video cannot be written to {path}: {err.strerror or err}"
            ) from err
        print(f"video of the first episode: {path}", flush=True)
    return dict(metrics, source=trained["source"], step=trained["step"])


def parse_args(args_class, argv=None):
    """The flags of ``args_class`` (tyro), where integer flags also take step counts such as 1e6."""
    import tyro

    argv = parse_step_counts(sys.argv[1:] if argv is None else list(argv), args_class)
    refuse(number_token_errors(argv, args_class))
    tokens = [part for t in argv for part in (t.split("=", 1) if t.startswith("--scale=") else [t])]
    if [tokens[i + 1] for i, t in enumerate(tokens[:-1]) if t == "--scale"][-1:] == ["cpu"]:
        argv = SCALE_CPU_FLAGS + argv  # first, so that the flags given on the command line win
    return tyro.cli(args_class, args=argv)


def check_evaluate_args(args) -> list:
    """The checks of --evaluate, which trains nothing and takes the trained run's own flags."""
    if not 0 < args.num_eval_episodes <= UPPER_BOUNDS["num_eval_episodes"]:
        return [
            f"--num-eval-episodes must be in [1, {UPPER_BOUNDS['num_eval_episodes']}], got {args.num_eval_episodes}"
        ]
    return []


def refuse(errors: list) -> None:
    """Bad flags: one ``error:`` line each, then exit 2 (nothing when there is none)."""
    for e in errors:
        print(f"error: {e}", file=sys.stderr)
    if errors:
        sys.exit(2)


@contextlib.contextmanager
def one_line_errors():
    """What a user can act on, as one ``error:`` line and an exit code instead of a traceback: 1 for
    a run that cannot start or go on, 3 when it diverged, 130 when a second signal stopped it at once."""
    try:
        yield
    except Diverged as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(3)
    except RunError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print(
            "error: stopped at once by a second signal (the last checkpoint written is the one to resume from)",
            file=sys.stderr,
        )
        sys.exit(130)


# =============================================================================================
# The curriculum: its picture (tensorboard's curriculum/goals) and its log, curriculum.jsonl
# =============================================================================================
CURRICULUM_LOG = "curriculum.jsonl"  # one JSON record per curriculum update, in the run directory
CURRICULUM_DIGITS = 5  # significant digits of the floats in curriculum.jsonl


def curriculum_goals(curriculum) -> dict:
    """The four goal sets of a curriculum object, (K, goal_dim) arrays each: its forward and
    auxiliary goals, rho_tar and phi_a(rho_0,tar) -- what a picture draws and a record keeps."""
    return {
        "forward_goals": np.asarray(curriculum.forward_goals, dtype=np.float64),
        "auxiliary_goals": np.asarray(curriculum.auxiliary_goals, dtype=np.float64),
        "target_goals": np.asarray(curriculum.target_goals, dtype=np.float64),
        "target_auxiliary_goals": curriculum.task.phi_a_of(curriculum.target_inits),
    }


def rounded(x, digits: int = CURRICULUM_DIGITS):
    """``x`` (a number, an array, or lists / dicts of them) as plain JSON values, floats to
    ``digits`` significant digits, and non-finite floats as None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: rounded(v, digits) for k, v in x.items()}
    if isinstance(x, (np.ndarray, list, tuple)):
        return [rounded(v, digits) for v in (x.tolist() if isinstance(x, np.ndarray) else x)]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    return float(f"{x:.{digits}g}") if math.isfinite(x) else None


def curriculum_record(step: int, stats: dict, curriculum) -> dict:
    """One line of curriculum.jsonl: the update's step, its goals (curriculum_goals), each
    target's distance to its goal divided by the run's max_goal_distance (forward: ||g_f,j - g*_j||,
    auxiliary: ||g_a,j - phi_a(s0*_j)||), and the update's statistics.  Only ``stats``'s
    update_seconds depends on the machine."""
    task, goals = curriculum.task, curriculum_goals(curriculum)
    scale = float(curriculum.max_goal_distance)
    forward = task.goal_distance(goals["forward_goals"], goals["target_goals"]) / scale
    auxiliary = task.goal_distance(goals["auxiliary_goals"], goals["target_auxiliary_goals"]) / scale
    return rounded(
        {"step": int(step), "max_goal_distance": scale}
        | goals
        | {"forward_distances": forward, "auxiliary_distances": auxiliary, "stats": dict(stats)}
    )


def _curriculum_lines(path: str) -> list:
    """(line, record) of every whole record of a curriculum.jsonl ([] if there is none): a line
    without its newline (a kill cut it) or that is no record with an integer step is skipped."""
    try:
        with open(path, errors="replace") as f:
            lines = f.read().split("\n")[:-1]  # complete lines only
    except FileNotFoundError:
        return []
    out = []
    for line in lines:
        try:
            record = json.loads(line)
        except ValueError:
            continue
        step = record.get("step") if isinstance(record, dict) else None
        if isinstance(step, int) and not isinstance(step, bool) and step >= 0:
            out.append((line, record))
    return out


def read_curriculum_log(path: str) -> list:
    """The records of a curriculum.jsonl, in the order they were written ([] if there is none)."""
    return [record for _, record in _curriculum_lines(path)]


def prune_curriculum_log(path: str, keep_before: int) -> None:
    """What open_csv does for the csv logs: a resumed run keeps the records whose step is before
    ``keep_before`` and drops those the killed run wrote after its checkpoint, and torn or foreign
    lines; a new run (``keep_before`` 0) starts without any.  The file is rewritten atomically, and
    removed when no record is left."""
    if not os.path.exists(path):
        return
    kept = [line for line, record in _curriculum_lines(path) if record["step"] < keep_before] if keep_before else []
    if kept:
        write_atomic(path, "\n".join(kept) + "\n")
    else:
        os.remove(path)
