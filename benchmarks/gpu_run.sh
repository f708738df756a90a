#!/usr/bin/env bash
# One command for a GPU session: CUDA tests, forward times beside the paper's Table 5, and a
# fadiv-19 training run on synthetic scenes for the minutes left (see benchmarks/gpu_run.py).
#   OUT=/dir benchmarks/gpu_run.sh [--dry-run]      results under $OUT (default ./gpu_out)
# Runs from a copy of the repository with nothing installed but its dependencies: the package is
# imported from the repository root (PYTHONPATH), no pip, no network.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
exec "${PYTHON:-python}" benchmarks/gpu_run.py "$@"
