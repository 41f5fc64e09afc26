#!/usr/bin/env bash
# Run a uvs sweep on a Slurm cluster: N shards as a job array, then a merge.
#
#   experiments/slurm/submit.sh CONFIG N OUT [--set KEY=VALUE]... [SBATCH_OPTION]...
#
# e.g.
#   experiments/slurm/submit.sh experiments/configs/compare-estimators.toml 16 runs/cmp \
#       --set trials=5000 --partition=short --cpus-per-task=8 --time=01:00:00
#
# - Array job (sweep.sbatch, --array=0-(N-1)): task K runs
#   `uvs run CONFIG --set ... --shard K/N --out OUT/shard-K --quiet --threads $SLURM_CPUS_PER_TASK`,
#   and resumes OUT/shard-K if it was started before (preempted, requeued).
# - Merge job (merge.sbatch, --dependency=afterok:ARRAY): runs once every task
#   has succeeded: `uvs merge OUT/shard-0 ... --out OUT/merged`, the
#   summary.json and trials.jsonl one unsharded run gives, byte for byte. If a
#   task fails, Slurm cancels the merge (--kill-on-invalid-dep); rerun the
#   failed tasks with sbatch --array=K,... sweep.sbatch CONFIG N OUT --set ...
#   (they resume) and then merge.sbatch N OUT.
#
# `--set KEY=VALUE` (or --set=KEY=VALUE) goes to `uvs run`; every other
# argument goes to sbatch, for both jobs, after the defaults (so it overrides
# them and the #SBATCH lines: --cpus-per-task=4, --time=04:00:00, --requeue).
# Logs go to OUT/logs/. OUT must be on a file system the compute nodes see.
# The uvs binary: $UVS if set, else `uvs` on PATH, else target/release/uvs of
# this checkout; the jobs get its absolute path through the environment.
# Prints the two job ids.
set -euo pipefail

die() {
  echo "submit.sh: $*" >&2
  exit 1
}

usage="usage: $0 CONFIG N OUT [--set KEY=VALUE]... [SBATCH_OPTION]..."
[[ $# -ge 3 ]] || die "$usage"
config=$1
count=$2
out=$3
shift 3
[[ $count =~ ^[1-9][0-9]*$ ]] || die "N must be a positive whole number, got '$count'"

sets=()
sbatch_args=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --set)
      [[ $# -ge 2 ]] || die "--set needs KEY=VALUE"
      sets+=(--set "$2")
      shift 2
      ;;
    --set=*)
      sets+=(--set "${1#--set=}")
      shift
      ;;
    --array | --array=* | -a | -a?*)
      die "the array is 0-$((count - 1)), one task per shard; to rerun some tasks, sbatch --array=... sweep.sbatch directly"
      ;;
    *)
      sbatch_args+=("$1")
      shift
      ;;
  esac
done

[[ -f $config ]] || die "config $config: no such file"
command -v sbatch >/dev/null || die "sbatch not found: is this a Slurm login node?"

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
if [[ -n ${UVS:-} ]]; then
  uvs=$(command -v "$UVS") || die "UVS=$UVS is not an executable"
elif command -v uvs >/dev/null; then
  uvs=$(command -v uvs)
elif [[ -x $here/../../target/release/uvs ]]; then
  uvs=$here/../../target/release/uvs
else
  die "no uvs binary: set UVS=/path/to/uvs, put uvs on PATH, or cargo build --release -p uvs-cli"
fi
# Absolute paths: the jobs may start in another directory.
uvs=$(cd "$(dirname "$uvs")" && pwd)/$(basename "$uvs")
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")

# A bad config or --set fails here, not in N jobs.
"$uvs" config show "$config" "${sets[@]}" >/dev/null || die "config $config ${sets[*]} does not load"

mkdir -p "$out/logs" || die "cannot create $out/logs"
out=$(cd "$out" && pwd)
if [[ -s $out/merged/trials.jsonl ]]; then
  die "$out/merged already holds a merged sweep: choose another OUT"
fi

export UVS=$uvs
jobid() { # sbatch --parsable prints ID or ID;CLUSTER
  local line
  line=$(sbatch --parsable "$@") || die "sbatch refused the job (see above)"
  [[ ${line%%;*} =~ ^[0-9]+$ ]] || die "sbatch printed '$line', not a job id"
  echo "${line%%;*}"
}

array=$(jobid --array="0-$((count - 1))" --output="$out/logs/%x-%A_%a.out" \
  "${sbatch_args[@]}" "$here/sweep.sbatch" "$config" "$count" "$out" "${sets[@]}")
merge=$(jobid --dependency="afterok:$array" --kill-on-invalid-dep=yes \
  --output="$out/logs/%x-%j.out" "${sbatch_args[@]}" "$here/merge.sbatch" "$count" "$out") || {
  scancel "$array" || true
  die "the merge job was not submitted, so array job $array is cancelled"
}

echo "submitted array job $array: $count shards of $config into $out/shard-0..$((count - 1))"
echo "submitted merge job $merge: runs after every shard succeeds, writes $out/merged"
echo "logs in $out/logs; watch with: squeue -j $array,$merge"
