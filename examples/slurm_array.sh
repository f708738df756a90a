#!/usr/bin/env bash
# Render every scene under ROOT on a SLURM job array: each array task renders one disjoint shard.
#
# Submit, one task per scene (the array's size from the scene count):
#   sbatch --array=1-$(fadiv batch /data/scenes --count) examples/slurm_array.sh /data/scenes /data/renders --video
# Several scenes per task: give the number of shards, the same at every submission:
#   SHARDS=16 sbatch --array=1-16 examples/slurm_array.sh ROOT OUTDIR --video
# Resubmit one task (its finished scenes and frames are skipped): sbatch --array=2 examples/slurm_array.sh ...
#   (the shard count is SHARDS, else the scene count: never the size of the array being submitted).
# 0-based arrays (--array=0-15): ARRAY_BASE=0 sbatch --array=0-15 ...
# Everything after OUTDIR is passed on to fadiv batch (-t spiral --video --scale 0.5 -m plane-select ...).
# Resources belong to the submission, not to this file (partitions differ):
#   sbatch --cpus-per-task=8 --mem=16G --time=04:00:00 --array=... examples/slurm_array.sh ...
# A GPU: sbatch --gres=gpu:1 ...; the task then passes --device cuda unless you give --device yourself.
# Preemption and time limits: SLURM sends SIGTERM 120 s before the end (--signal below); fadiv stops after
# the frame it is writing and keeps every finished frame; the task is requeued (--requeue; after a time
# limit through scontrol requeue, unless REQUEUE=0) and continues where it stopped. Its log is appended to.
# Each task ends by merging the shards' reports into OUTDIR/batch_report.json (shards done and missing).
#
# Exit status: 0: every scene of the shard is done (or the task has no shard); 1: some scenes failed
# (named, with the reason, in the shard's report OUTDIR/batch_report_K_of_N.json); 2: bad arguments, of
# this script or of fadiv batch; 130/143: stopped by a signal (frames kept); other: fadiv's own error.
#SBATCH --job-name=fadiv-batch
#SBATCH --output=fadiv-%A_%a.log
#SBATCH --open-mode=append
#SBATCH --requeue
#SBATCH --signal=B:TERM@120
set -uo pipefail
FADIV=${FADIV:-fadiv}
USAGE="usage: sbatch --array=1-N examples/slurm_array.sh ROOT OUTDIR [fadiv batch options]"
fail() { echo "Error: $*" >&2; exit 2; }
whole() { case "$1" in ''|*[!0-9]*) return 1;; esac; }

[ $# -ge 2 ] || fail "give ROOT and OUTDIR ($USAGE)"
ROOT=$1 OUTDIR=$2
shift 2
ID=${SLURM_ARRAY_TASK_ID:-}
whole "$ID" || fail "SLURM_ARRAY_TASK_ID is ${ID:-not set}: submit this script as a job array ($USAGE)"
BASE=${ARRAY_BASE:-1}
whole "$BASE" || fail "ARRAY_BASE=$BASE: give 0 or 1 (the first task id of the array)"
if [ -n "${SHARDS:-}" ]; then
    N=$SHARDS
    whole "$N" && [ "$N" -ge 1 ] || fail "SHARDS=$N: give the number of shards, a whole number from 1"
else
    N=$("$FADIV" batch "$ROOT" --count) || exit 2
    whole "$N" || fail "fadiv batch $ROOT --count said '$N', not a number of scenes"
    [ "$N" -ge 1 ] || fail "no scene found under $ROOT"
fi
K=$((ID - BASE + 1))
[ "$K" -ge 1 ] || fail "task id $ID is below the array's first id $BASE: set ARRAY_BASE (0 or 1)"
if [ "$K" -gt "$N" ]; then
    echo "Note: task $ID has no shard ($N shard(s) from id $BASE): nothing to do"
    exit 0
fi

EXTRA=()
if [ -n "${SLURM_JOB_GPUS:-}${SLURM_GPUS_ON_NODE:-}${SLURM_STEP_GPUS:-}" ]; then
    case " $* " in *" --device "*|*" --device="*) ;; *) EXTRA=(--device cuda) ;; esac
fi
if [ "$N" -eq 1 ]; then REPORT="$OUTDIR/batch_report.json"; else REPORT="$OUTDIR/batch_report_${K}_of_${N}.json"; fi
STARTED=$(date +%s)
echo "$(date '+%F %T') task $ID (job ${SLURM_JOB_ID:-none}, restart ${SLURM_RESTART_COUNT:-0}): fadiv batch" \
     "$ROOT -o $OUTDIR --shard $K/$N ${EXTRA[*]} $*"

# fadiv runs as a child so that the SIGTERM SLURM sends this shell (--signal=B:TERM) reaches it
"$FADIV" batch "$ROOT" -o "$OUTDIR" --shard "$K/$N" "${EXTRA[@]}" "$@" &
CHILD=$!
trap 'kill -TERM "$CHILD" 2>/dev/null' TERM
trap 'kill -INT "$CHILD" 2>/dev/null' INT
wait "$CHILD"
RC=$?
while kill -0 "$CHILD" 2>/dev/null; do  # a trapped signal ends `wait` early: wait for fadiv itself
    wait "$CHILD"
    RC=$?
done
trap - TERM INT

if [ "$N" -gt 1 ] && [ -f "$REPORT" ]; then
    "$FADIV" batch "$ROOT" -o "$OUTDIR" --merge-reports || true
fi
case "$RC" in
    0) exit 0 ;;
    130|143)
        echo "Stopped by a signal: every finished frame is kept in $OUTDIR"
        if [ "${REQUEUE:-1}" != 0 ] && [ -n "${SLURM_ARRAY_JOB_ID:-}" ] && command -v scontrol >/dev/null; then
            scontrol requeue "${SLURM_ARRAY_JOB_ID}_${ID}" && echo "requeued ${SLURM_ARRAY_JOB_ID}_${ID}"
        fi
        exit "$RC" ;;
esac
FAILED=""
if [ -f "$REPORT" ] && [ "$(stat -c %Y "$REPORT")" -ge "$STARTED" ]; then
    FAILED=$(sed -n 's/^  "failed": \([0-9][0-9]*\),\{0,1\}$/\1/p' "$REPORT" | head -n 1)
fi
if [ -n "$FAILED" ] && [ "$FAILED" -gt 0 ] && { [ "$FAILED" -eq "$RC" ] || [ "$RC" -eq 100 ]; }; then
    echo "$FAILED scene(s) of shard $K/$N failed: their reasons are in $REPORT"
    exit 1
fi
exit "$RC"  # fadiv's own error (2: a bad option), its message above
