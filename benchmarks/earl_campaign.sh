#!/usr/bin/env bash
# The EARL evidence campaign: IBC against naive reset-free RL on one of the two tasks with
# published numbers (SawyerDoor, TabletopManipulation), at --scale cpu (2x256 networks, batch
# 256, 1e6 steps), one run at a time, in order of importance:
#   IBC seed 1, naive seed 1, IBC seed 2, naive RL towards the evaluation goals only (EARL's naive
#   baseline) seed 1, then IBC seed 3 and naive seed 2 where time allows.
# Run it from a worktree pinned at one commit, one chain per task, side by side:
#   git worktree add ../ibc-earl HEAD && cd ../ibc-earl && python3 -m venv .venv \
#     && .venv/bin/pip install -r requirements.txt
#   mkdir -p runs
#   nohup bash benchmarks/earl_campaign.sh SawyerDoor >>runs/campaign-SawyerDoor.log 2>&1 &
#   nohup bash benchmarks/earl_campaign.sh TabletopManipulation >>runs/campaign-TabletopManipulation.log 2>&1 &
# Each run uses THREADS torch threads (default 1, for two chains side by side on two cores).  One
# chain alone on a 2-core machine finishes each run sooner with THREADS=2: on Tabletop, one run
# alone did 132-151 env steps/s with two threads against 97-105 with one (4000 steps after the
# updates start, interleaved), and two one-thread runs side by side about 80 each, so two chains
# do more in all.  A two-thread run slows down sharply while anything else takes a core.
# The same command resumes every run from its last checkpoint (every 50k steps) and skips the
# finished ones (with any THREADS); benchmarks/reproduce.py refuses runs started by another commit.
set -euo pipefail
cd "$(dirname "$0")/.."
env_id=${1:?usage: bash benchmarks/earl_campaign.sh SawyerDoor|TabletopManipulation}
python=${PYTHON:-.venv/bin/python}
sweep=("$python" -m benchmarks.reproduce --figure earl --scale cpu --env-ids "$env_id" --workers 1 --threads-per-run "${THREADS:-1}")
"${sweep[@]}" --variants ibc naive --seeds 1
"${sweep[@]}" --variants ibc --seeds 2
"${sweep[@]}" --variants naive-eval-goals --seeds 1
"${sweep[@]}" --variants ibc --seeds 3
"${sweep[@]}" --variants naive --seeds 2
