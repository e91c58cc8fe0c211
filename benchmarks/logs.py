"""Reading the logs a run writes (eval.csv, attempts.csv, curriculum.jsonl, tensorboard's events), in
its directory or as the copies kept with the figures (``reproduce --export DIR``, read back with
``--from DIR``).  A row that is no row of its file (a torn last line of a killed run, a foreign
line) is reported once, in one line, and skipped: one bad row never hides a run's other records."""

from __future__ import annotations

import glob
import os
import sys
from typing import TYPE_CHECKING

import numpy as np

import run_bookkeeping

if TYPE_CHECKING:  # the sweep's types, for the annotations only: the sweep imports this module
    from benchmarks.reproduce import Args, Run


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

# and, for every run, each agent's temperature, policy entropy and mean Q from tensorboard's
# losses/* scalars: how fast exploration narrowed, which no csv log records
TENSORBOARD_LOSSES = ".losses.csv"
LOSS_SCALARS = tuple(f"{agent}_{k}" for agent in ("forward", "auxiliary") for k in ("alpha", "entropy", "q_mean"))


def kept_dir(name: str, args: Args) -> str:
    """The --from folder that holds run ``name``'s kept logs: the first with its ``<run-name>.csv`` (else
    the first folder, where a missing log then reads as absent)."""
    return next((d for d in args.from_dir if os.path.exists(os.path.join(d, name + ".csv"))), args.from_dir[0])


def log_path(name: str, args: Args, log: str) -> str:
    """Where one of run ``name``'s logs (a key of KEPT_NAMES) is: in its directory, or the copy kept under --from."""
    if args.from_dir:
        return os.path.join(kept_dir(name, args), name + KEPT_NAMES[log])
    return os.path.join(args.runs_dir, name, log)


def logs_named(args: Args, log: str) -> str:
    """Where a message says the runs' ``log`` is looked for: <runs-dir>/<run-name>/log, or each --from folder's copy."""
    if args.from_dir:
        return " or ".join(os.path.join(d, "<run-name>" + KEPT_NAMES[log]) for d in args.from_dir)
    return os.path.join(args.runs_dir, "<run-name>", log)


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


def tensorboard_scalars(run_dir: str, group: str, names: tuple, together: bool = True) -> dict:
    """The scalars ``<group>/<name>`` of a run's tensorboard events as arrays keyed by name, with
    ``step`` ({} where there are none).  ``together``: only the steps where all of them were logged
    (one curriculum update logs them all); else every step where any was (the forward and auxiliary
    agents log their losses at steps of their own), nan where one was not.  A resumed run writes a
    new events file and logs again what follows its checkpoint, so each file (in the order they
    were started) replaces what the earlier ones hold from its own first step on (of any scalar:
    its first curriculum update may come later), as a resumed run drops the records of its csv logs
    after the checkpoint."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def started(path):  # events.out.tfevents.<unix time>.<host>.<pid>.<n>
        parts = os.path.basename(path).split(".")
        return (int(parts[3]) if len(parts) > 3 and parts[3].isdigit() else 0, path)

    rows = {}  # step -> {name: value}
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
        here = [k for k in names if f"{group}/{k}" in tags]
        by_name = {k: {e.step: e.value for e in events.Scalars(f"{group}/{k}")} for k in here}
        if together and len(by_name) < len(names):
            continue
        logged = [set(v) for v in by_name.values()]
        for step in set.intersection(*logged) if together else set().union(*logged):
            rows[step] = {k: v[step] for k, v in by_name.items() if step in v}
    steps = sorted(rows)
    return (
        {"step": np.array(steps, dtype=float)} | {k: np.array([rows[s].get(k, np.nan) for s in steps]) for k in names}
        if rows
        else {}
    )


def tensorboard_curriculum(run_dir: str) -> dict:
    """The curriculum/* scalars of a run's tensorboard events (CURRICULUM_SCALARS), for runs of code
    that wrote no curriculum.jsonl (tensorboard_scalars)."""
    return tensorboard_scalars(run_dir, "curriculum", CURRICULUM_SCALARS)


def scalars_csv(scalars: dict, names: tuple) -> str | None:
    """tensorboard_scalars' arrays as the text of a csv file (``step`` and ``names``), or None where there are none."""
    if not scalars:
        return None
    columns = ["step", *names]
    lines = [f"{int(row[0])}," + ",".join(f"{x:.6g}" for x in row[1:]) for row in zip(*(scalars[k] for k in columns))]
    return ",".join(columns) + "\n" + "".join(line + "\n" for line in lines)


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
        return read_eval_csv(os.path.join(kept_dir(run.name, args), run.name + TENSORBOARD_CURRICULUM))
    return tensorboard_curriculum(os.path.join(args.runs_dir, run.name))
