#!/bin/bash
# Paint an asset library as a Slurm job array: each array task takes its shard of the
# manifest (matany reads SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT). Re-submitting the same
# array resumes: finished items are skipped, interrupted ones run again.
#
#   sbatch --array=0-31 deploy/slurm-array.sbatch library.jsonl /shared/painted
#
#SBATCH --job-name=matany-paint
#SBATCH --cpus-per-task=8
#SBATCH --mem=16G
#SBATCH --time=12:00:00
#SBATCH --output=logs/matany-%A_%a.log
set -euo pipefail
manifest=$1
out=$2
export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-8}
# Two items at a time share the cores; a stuck item is given up after 30 minutes; the memory
# guard stops items before the node's limit kills the task.
exec matany batch "$manifest" -o "$out" --jobs 2 --timeout-s 1800 --max-memory-mib 14000 -- --views 10 --uv-size 2048
