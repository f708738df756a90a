#!/usr/bin/env bash
# One command for a GPU session: the CUDA checks, forward times of both gating layouts and every
# precision beside the paper's Table 4 (inference times), and a fadiv-19 training run for the time
# left, packed into at most 8 files under $OUT (see benchmarks/gpu_run.py).
#   OUT=/dir benchmarks/gpu_run.sh              full run, under 9 minutes (budget 500 s)
#   OUT=/dir benchmarks/gpu_run.sh --quick      under 4 minutes (budget 210 s)
#   OUT=/dir benchmarks/gpu_run.sh --dry-run    CPU, tiny sizes (budget 90 s)
# The budget counts from this script's start (FADIV_GPU_T0). Runs from a copy of the repository with
# nothing installed but its dependencies: the package is imported from the repository root
# (PYTHONPATH), no pip, no network.
set -euo pipefail
export FADIV_GPU_T0="$(date +%s.%N)"
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
exec "${PYTHON:-python}" benchmarks/gpu_run.py "$@"
