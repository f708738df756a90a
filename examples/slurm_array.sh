#!/usr/bin/env bash
# Render every scene under $ROOT on a SLURM job array: each array task takes one disjoint shard.
# Submit:  sbatch --array=1-16 examples/slurm_array.sh /data/scenes /data/renders
# A task that dies can simply be resubmitted: finished scenes and frames are skipped.
#SBATCH --job-name=fadiv-batch
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=04:00:00
#SBATCH --output=fadiv-%A_%a.log
set -euo pipefail
ROOT=${1:?usage: sbatch --array=1-N examples/slurm_array.sh ROOT OUTDIR}
OUTDIR=${2:?usage: sbatch --array=1-N examples/slurm_array.sh ROOT OUTDIR}
K=${SLURM_ARRAY_TASK_ID:?run this through sbatch --array}
N=${SLURM_ARRAY_TASK_COUNT:?run this through sbatch --array}
# Array ids must run 1..N (sbatch --array=1-N) so that K/N covers every shard exactly once.
fadiv batch "$ROOT" -t interpolate -o "$OUTDIR" --shard "$K/$N" --video
# Exit code: number of scenes that failed in this shard; their reasons are in
# $OUTDIR/batch_report_${K}_of_${N}.json.
