#!/usr/bin/env bash
# The Point-U-Maze study of c, the weight of the initial-state term of Eq. (hgg_cost): IBC with
# c = 3 (the paper's value and the default), 0.3 and 0, and naive reset-free RL, 3 seeds each, at
# --scale cpu (2x256 networks, batch 256, 1e5 steps), THREADS torch threads per run (default 1),
# one run at a time, seed by seed, so that a partial study already compares every variant.  Each
# run writes eval.csv and curriculum.jsonl.  Run it from a worktree pinned at one commit:
#   git worktree add ../ibc-c-study HEAD && cd ../ibc-c-study && python3 -m venv .venv \
#     && .venv/bin/pip install -r requirements.txt
#   nohup bash benchmarks/c_study.sh >>runs/c-study.log 2>&1 &
# The same command resumes every run from its last checkpoint and skips the finished ones.
# Afterwards: python -m benchmarks.reproduce --figure c-study --scale cpu --seeds 1 2 3 --plot
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-.venv/bin/python}
sweep=("$python" -m benchmarks.reproduce --figure c-study --scale cpu --workers 1 --threads-per-run "${THREADS:-1}")
for seed in 1 2 3; do
  "${sweep[@]}" --seeds "$seed"
done
