"""Learning curves on CPU: run a training script for several seeds and print (step, eval success).

    python -m benchmarks.bench_learning --script ibc_sac_continuous.py --env-id FetchReach \
        --total-timesteps 20000 --eval-frequency 2000 --seeds 1 2 [--parallel] [-- extra flags...]

Each seed runs as its own process with the script's default (paper) settings plus the given
flags, logging to ``benchmarks/runs/``.  With ``--parallel`` the seeds run at the same time, one
torch thread each.  Prints one table row per evaluation step: the success rate of every seed,
and, where the script logs it, the normalised distance to the goal.
"""

import argparse
import csv
import glob
import os
import subprocess
import sys
import time

from benchmarks.bench_speed import main_until_ctrl_c

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def read_eval_csv(run_dir):
    with open(os.path.join(run_dir, "eval.csv")) as f:
        return list(csv.DictReader(f))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--script", default="ibc_sac_continuous.py")
    p.add_argument("--env-id", default="FetchReach")
    p.add_argument("--total-timesteps", type=int, default=20000)
    p.add_argument("--eval-frequency", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--parallel", action="store_true")
    p.add_argument("--exp-name", default=None, help="run-name tag (default: script name + 'bench')")
    p.add_argument("extra", nargs=argparse.REMAINDER, help="flags passed on to the script (after --)")
    a = p.parse_args()
    extra = [x for x in a.extra if x != "--"]
    exp = a.exp_name or os.path.splitext(os.path.basename(a.script))[0] + "_bench"
    workdir = os.path.join(ROOT, "benchmarks")
    env = dict(os.environ, PYTHONPATH=ROOT, MUJOCO_GL="egl")
    if a.parallel:
        env["OMP_NUM_THREADS"] = "1"
    procs, t0 = [], time.time()
    for seed in a.seeds:
        cmd = [
            sys.executable,
            os.path.join(ROOT, a.script),
            "--env-id",
            a.env_id,
            "--seed",
            str(seed),
            "--total-timesteps",
            str(a.total_timesteps),
            "--eval-frequency",
            str(a.eval_frequency),
            "--exp-name",
            exp,
        ] + extra
        log = open(os.path.join(workdir, f"{exp}_{a.env_id}_seed{seed}.log"), "w")
        print("running:", " ".join(cmd[1:]), flush=True)
        proc = subprocess.Popen(cmd, cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT)
        if a.parallel:
            procs.append(proc)
        else:
            proc.wait()
            procs.append(proc)
    for proc in procs:
        proc.wait()
    wall = time.time() - t0
    curves, dists = {}, {}
    for seed in a.seeds:
        runs = sorted(glob.glob(os.path.join(workdir, "runs", f"{a.env_id}__{exp}__*__{seed}__*")))
        if not runs:
            print(f"seed {seed}: no run directory (see the log)")
            continue
        rows = read_eval_csv(runs[-1])
        curves[seed] = {int(r["step"]): float(r["success_rate"]) for r in rows}
        dists[seed] = {int(r["step"]): float(r["normalized_distance"]) for r in rows if "normalized_distance" in r}
    print(f"\n{a.script} {a.env_id} {' '.join(extra)}  ({wall / 60:.1f} min wall)")
    header = "step    " + "  ".join(f"success s{s}" for s in curves)
    if any(dists.values()):
        header += "  " + "  ".join(f"norm.dist s{s}" for s in dists)
    print(header)
    steps = sorted(set().union(*[c.keys() for c in curves.values()])) if curves else []
    for step in steps:
        row = f"{step:<8d}" + "  ".join(f"{curves[s].get(step, float('nan')):10.2f}" for s in curves)
        if any(dists.values()):
            row += "  " + "  ".join(f"{dists[s].get(step, float('nan')):12.3f}" for s in dists)
        print(row)
    sys.exit(max(p.returncode for p in procs) if procs else 1)


if __name__ == "__main__":
    main_until_ctrl_c(main)  # Ctrl-C also reaches the runs, which checkpoint and stop
