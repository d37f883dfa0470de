#!/usr/bin/env bash
# One shard of a payload-mpc sweep per Slurm array task (docs/deploy.md, "Sweeps on many
# machines"). Submit with:   sbatch --array=0-31 docs/deploy/sweep-slurm.sh sweep.json results
# then, when every task has finished:
#   payload-mpc merge results/shard-*.ndjson --format summary
#SBATCH --job-name=payload-mpc-sweep
#SBATCH --cpus-per-task=8
#SBATCH --time=02:00:00
#SBATCH --output=payload-mpc-sweep-%A_%a.log
set -euo pipefail

sweep=${1:?usage: sweep-slurm.sh SWEEP.json OUTDIR}
outdir=${2:?usage: sweep-slurm.sh SWEEP.json OUTDIR}
# The binary (override with PAYLOAD_MPC=/path/to/payload-mpc).
bin=${PAYLOAD_MPC:-payload-mpc}
# Slurm sets both for an array job: this task's index and the number of tasks.
index=${SLURM_ARRAY_TASK_ID:?run as a Slurm array job (sbatch --array=0-N)}
count=${SLURM_ARRAY_TASK_COUNT:?run as a Slurm array job (sbatch --array=0-N)}

mkdir -p "$outdir"
# The file appears only once the shard is complete, so a rerun of a failed task replaces
# nothing that was finished.
"$bin" sweep "$sweep" --shard "$index/$count" --threads "${SLURM_CPUS_PER_TASK:-1}" \
  --output "$outdir/shard-$index.ndjson"
