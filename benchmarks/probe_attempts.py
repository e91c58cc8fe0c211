"""Where each attempt started and what goal it had: what attempts.csv does not say.

    python -m benchmarks.probe_attempts runs/SawyerDoor__ibc__cpu__s2 --steps 10000
    python -m benchmarks.probe_attempts ../ibc-earl/runs/SawyerDoor__ibc__cpu__s2 --checkpoint 100000 \\
        --steps 10000 --code ../ibc-earl

It copies the run's checkpoint and logs into a scratch directory (``--out``; the run itself is
never touched), continues it there for ``--steps`` env steps with the run's own flags, and
records every attempt that starts after the checkpoint: the goal it was given and the goal
coordinates phi_f and phi_a of the state it started from.  Resume is exact, so the continuation
repeats what the run itself did after that checkpoint (its evaluations and attempts; compare the
copy's eval.csv with the run's).  With ``--code DIR`` the scripts of the checkout in DIR run it:
a pinned campaign's runs must be continued by the code that made them.

It writes ``attempt_starts.jsonl`` in the copy's run directory (one record per finished attempt:
the step it ended, mode, succeeded, length, goal, phi_f and phi_a at its start, and, but for the
last attempt, phi_f_end and phi_a_end at the state it ended in) and prints, per
mode, the attempts by the distance from where they started to their goal, in units of the
task's success threshold, and how many reached it; where phi_f and phi_a are as long as each other
(points of one space: on Fetch the block and the gripper), how far apart they were where each
forward attempt started and ended and how far phi_a went in between; and where the forward
attempts' phi_a was, the median of each coordinate, at the start (and the end).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import shutil
import sys

import numpy as np
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BINS = (0, 1, 2, 5, 10, np.inf)  # start-to-goal distance, in units of the mode's success threshold


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("run_dir", help="the run's directory (runs/<run-name>); it is only read")
    p.add_argument("--steps", type=int, default=10_000, help="env steps to continue for (default 10000)")
    p.add_argument("--checkpoint", type=int, default=None, help="the checkpoint's step (default: the latest)")
    p.add_argument("--code", default=ROOT, help="the checkout whose scripts made the run (default: this one)")
    p.add_argument("--out", default=None, help="the scratch directory (default /tmp/probe-<run-name>-<step>)")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads (default 1, as reproduce runs them: more than the free cores slows it many times over)",
    )
    return p.parse_args(argv)


def main(argv=None) -> str:
    a = parse(argv)
    sys.path.insert(0, os.path.abspath(a.code))
    import envs_reset_free
    import run_bookkeeping

    run_dir, name = os.path.abspath(a.run_dir), os.path.basename(os.path.abspath(a.run_dir))
    if a.checkpoint is None:
        latest = run_bookkeeping.latest_checkpoint(run_dir)
        if latest is None:
            sys.exit(f"error: {run_dir} holds no checkpoint to continue from")
        a.checkpoint = run_bookkeeping.checkpoint_step(latest)
    checkpoint = f"checkpoint_{a.checkpoint:012d}.pt"
    if not os.path.exists(os.path.join(run_dir, checkpoint)):
        found = sorted(f for f in os.listdir(run_dir) if f.startswith("checkpoint_") and f.endswith(".pt"))
        sys.exit(f"error: {run_dir} has no {checkpoint}; its checkpoints: {', '.join(found) or 'none'}")
    if a.steps <= 0:
        sys.exit(f"error: --steps must be positive, got {a.steps}")
    if a.threads <= 0:
        sys.exit(f"error: --threads must be positive, got {a.threads}")
    torch.set_num_threads(a.threads)
    out = os.path.abspath(a.out or f"/tmp/probe-{name}-{a.checkpoint}")
    shutil.rmtree(out, ignore_errors=True)
    os.makedirs(os.path.join(out, "runs", name))
    for f in os.listdir(run_dir):
        if f.startswith(checkpoint) or f in ("run_config.json", "eval.csv", "attempts.csv"):
            shutil.copy(os.path.join(run_dir, f), os.path.join(out, "runs", name, f))
    with open(os.path.join(run_dir, "run_config.json")) as f:
        config = json.load(f)
    # the script that made the run: only C-learning's flags have --w-clipping (--exp-name may be anything)
    script = importlib.import_module("ibc_c_learning" if "w_clipping" in config else "ibc_sac_continuous")
    fields = {f.name for f in dataclasses.fields(script.Args)}
    args = script.Args(**{k: v for k, v in config.items() if k in fields} | {"run_name": name})
    args.total_timesteps = a.checkpoint + a.steps
    task = envs_reset_free.get_task(args.env_id)

    # the env the run trains on, its goal commands recorded: step counts from the checkpoint on
    env = (envs_reset_free.make_eval_env if args.oracle else envs_reset_free.make_env)(args.env_id, seed=args.seed)
    starts, clock = [], {"step": None, "last": None}
    step, reset, set_goal = env.step, env.reset, env.set_goal

    def record(obs, mode):
        if (
            clock["step"] is not None
        ):  # the goal of the first attempt, set before the checkpoint is restored, is not one
            if starts and starts[-1]["start"] < clock["step"]:  # the attempt before ended at the last step's state
                last = clock["last"]
                starts[-1] |= dict(phi_f_end=task.phi_f_of(last).tolist(), phi_a_end=task.phi_a_of(last).tolist())
            o = obs["observation"]
            starts.append(
                dict(start=clock["step"], mode=mode, goal=obs["desired_goal"].tolist())
                | dict(phi_f=task.phi_f_of(o).tolist(), phi_a=task.phi_a_of(o).tolist())
            )
        return obs

    def stepped(action):
        clock["step"] = a.checkpoint if clock["step"] is None else clock["step"]
        clock["step"] += 1
        out = step(action)
        clock["last"] = out[0]["observation"]
        return out

    env.step = stepped
    env.reset = lambda **k: (lambda out: (record(out[0], "forward"), out[1]))(reset(**k))
    env.set_goal = lambda goal, mode="forward": record(set_goal(goal, mode), mode)
    cwd = os.getcwd()
    os.chdir(out)
    try:
        script.train(args, env=env)
    finally:
        os.chdir(cwd)

    # join each start with the attempt that began there (attempts.csv rows: the step it ended, length)
    with open(os.path.join(out, "runs", name, "attempts.csv")) as f:
        rows = [line.split(",") for line in f.read().splitlines()[1:]]
    ended = {
        int(s) - int(n): (int(s), m, s_ok == "1", int(n)) for s, m, s_ok, n, *_where in rows if int(s) > a.checkpoint
    }
    records = []
    latest = {s["start"]: s for s in starts}  # a hard reset's goal may be set again at once: the last one counts
    for s in latest.values():
        if s["start"] in ended and ended[s["start"]][1] == s["mode"]:
            end, mode, ok, length = ended[s["start"]]
            records.append(dict(step=end, mode=mode, succeeded=ok, length=length) | s)
    path = os.path.join(out, "runs", name, "attempt_starts.jsonl")
    with open(path, "w") as f:
        f.writelines(json.dumps(r) + "\n" for r in records)
    print(f"wrote {path}: {len(records)} attempts from step {a.checkpoint:,} to {args.total_timesteps:,}")
    for line in summary(records, task):
        print(line)
    return path


def summary(records: list, task) -> list:
    """Per mode: the attempts by start-to-goal distance (in thresholds), how many reached their
    goal, and how many were met at their first step."""
    lines = []
    for mode in ("forward", "auxiliary"):
        rs = [r for r in records if r["mode"] == mode]
        if not rs:
            continue
        phi = "phi_f" if mode == "forward" else "phi_a"
        d = np.array([task.goal_distance(np.array(r[phi]), np.array(r["goal"])) for r in rs]) / task.threshold(mode)
        ok = np.array([r["succeeded"] for r in rs])
        once = ok & (np.array([r["length"] for r in rs]) == 1)
        lines.append(f"{mode}: {len(rs)} attempts, {once.sum()} met at their first step")
        for lo, hi in zip(BINS, BINS[1:]):
            m = (d >= lo) & (d < hi) & ~once
            if m.any():
                lines.append(
                    f"  goal {lo}-{hi} thresholds from the start: {m.sum()} attempts, {ok[m].sum()} reached it"
                )
    forward = [r for r in records if r["mode"] == "forward"]
    ended = [r for r in forward if "phi_a_end" in r]  # probes written before ends were recorded have none
    if forward and len(task.phi_f) == len(task.phi_a):  # both maps name points of one space: how far apart
        gap = np.array([np.linalg.norm(np.subtract(r["phi_f"], r["phi_a"])) for r in forward])
        near = 2 * task.threshold_f
        lines.append(
            f"forward attempts: phi_a to phi_f at the start median "
            f"{np.median(gap):.3f}, 10-90th percentile {np.percentile(gap, 10):.3f}-{np.percentile(gap, 90):.3f}; "
            f"{(gap < near).sum()} of {len(gap)} within {near:g} (2 thresholds)"
        )
        if ended:
            gap = np.array([np.linalg.norm(np.subtract(r["phi_f_end"], r["phi_a_end"])) for r in ended])
            went = np.array([np.linalg.norm(np.subtract(r["phi_a_end"], r["phi_a"])) for r in ended])
            lines.append(
                f"forward attempts: phi_a to phi_f at the end median {np.median(gap):.3f}, 10-90th percentile "
                f"{np.percentile(gap, 10):.3f}-{np.percentile(gap, 90):.3f}; {(gap < near).sum()} of {len(gap)} "
                f"within {near:g}; phi_a moved a median {np.median(went):.3f} from where it started"
            )
    if forward:  # where the agent (phi_a) was: the median of each coordinate, at the start (and the end)
        where = f"forward attempts: phi_a, median of each coordinate, at the start {median_point(forward, 'phi_a')}"
        lines.append(where + (f", at the end {median_point(ended, 'phi_a_end')}" if ended else ""))
    if task.target_goals is not None:  # where forward attempts started and went, against the task's target list
        targets = np.array(task.target_goals)

        def place(x):
            d = task.goal_distance(np.array(x)[None], targets)
            return f"target {int(np.argmin(d))}" if d.min() <= 2 * task.threshold_f else "elsewhere"

        outcomes = {}
        for r in records:
            if r["mode"] == "forward":
                how = (
                    "met at once"
                    if r["succeeded"] and r["length"] == 1
                    else ("reached" if r["succeeded"] else "failed")
                )
                key = (place(r["phi_f"]), place(r["goal"]), how)
                outcomes[key] = outcomes.get(key, 0) + 1
        lines.append(
            f"forward attempts by where phi_f started and where their goal was (within 2 thresholds of a target: "
            f"{np.round(targets, 3).tolist()}):"
        )
        for (start, goal, how), n in sorted(outcomes.items(), key=lambda kv: -kv[1]):
            lines.append(f"  from {start} to a goal at {goal}: {n} {how}")
    return lines


def median_point(records: list, key: str) -> list:
    return np.round(np.median([r[key] for r in records], axis=0), 3).tolist()


if __name__ == "__main__":
    main()
