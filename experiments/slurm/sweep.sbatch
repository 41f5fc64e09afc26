#!/usr/bin/env bash
# One shard of a uvs sweep, as one task of a Slurm job array.
#
#   sbatch --array=0-$((N-1)) experiments/slurm/sweep.sbatch CONFIG N OUT [--set KEY=VALUE]...
#
# Task K runs `uvs run CONFIG --shard K/N --out OUT/shard-K` (trials whose
# index is K modulo N, every group of each) on $SLURM_CPUS_PER_TASK threads.
# If OUT/shard-K already holds a started run (the task was preempted, requeued
# or killed at its time limit and resubmitted), it is continued with
# `uvs run --resume OUT/shard-K` instead, once the script has checked it was
# started with the same config and --set values. A finished shard resumed is a
# no-op that rewrites the same files.
#
# submit.sh beside this file submits the array and the merge job in one go;
# use this script directly to rerun some tasks: `sbatch --array=2,3 ... `.
# Options on the sbatch command line override the #SBATCH defaults below.
# OUT must be on a file system every node sees. The uvs binary is $UVS, else
# `uvs` on PATH (the job inherits the submitting shell's environment unless
# --export says otherwise).
#SBATCH --job-name=uvs-sweep
#SBATCH --cpus-per-task=4
#SBATCH --ntasks=1
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=uvs-sweep-%A_%a.out
set -euo pipefail

die() {
  echo "sweep.sbatch: $*" >&2
  exit 1
}

[[ $# -ge 3 ]] || die "usage: sbatch --array=0-\$((N-1)) sweep.sbatch CONFIG N OUT [--set KEY=VALUE]..."
config=$1
count=$2
out=$3
shift 3
sets=("$@")

[[ -n ${SLURM_ARRAY_TASK_ID:-} ]] || die "not an array task (submit with sbatch --array=0-$((count - 1)))"
[[ $count =~ ^[1-9][0-9]*$ ]] || die "N must be a positive whole number, got '$count'"
index=$SLURM_ARRAY_TASK_ID
((index < count)) || die "array task $index is not a shard of $count (use --array=0-$((count - 1)))"
[[ -f $config ]] || die "config $config: no such file"
uvs=${UVS:-uvs}
command -v "$uvs" >/dev/null || die "no uvs binary '$uvs': set UVS=/path/to/uvs or put uvs on PATH"

dir="$out/shard-$index"
threads=${SLURM_CPUS_PER_TASK:-1}
echo "uvs shard $index/$count of $config on $(hostname) (job ${SLURM_ARRAY_JOB_ID:-?}_$index, restart ${SLURM_RESTART_COUNT:-0}), threads: $threads, into $dir"

if [[ -s $dir/config.toml ]]; then
  # A started shard: continue it, but only if it is this config's shard.
  expected=$("$uvs" config show "$config" "${sets[@]}") || die "config $config does not load"
  if [[ $expected != "$(cat "$dir/config.toml")" ]]; then
    die "$dir was started with another config than $config ${sets[*]}: remove it or choose another OUT"
  fi
  if [[ "$(cat "$dir/shard" 2>/dev/null)" != "$index/$count" ]]; then
    die "$dir is not shard $index/$count (its shard file says '$(cat "$dir/shard" 2>/dev/null)'): remove it or choose another OUT"
  fi
  echo "resuming $dir"
  exec "$uvs" run --resume "$dir" --quiet --threads "$threads"
fi
exec "$uvs" run "$config" "${sets[@]}" --shard "$index/$count" --out "$dir" --quiet --threads "$threads"
