#!/usr/bin/env bash
# Merge the N shards of a uvs sweep that sweep.sbatch wrote under OUT.
#
#   sbatch --dependency=afterok:ARRAY_JOB_ID experiments/slurm/merge.sbatch N OUT
#
# Runs `uvs merge OUT/shard-0 ... OUT/shard-(N-1) --out OUT/merged`: the
# summary.json and trials.jsonl one unsharded run gives, byte for byte. uvs
# refuses shards with different configs, duplicate or missing trials (an
# unfinished shard: rerun its task, it resumes). submit.sh submits this after
# the array. The uvs binary is $UVS, else `uvs` on PATH.
#SBATCH --job-name=uvs-merge
#SBATCH --cpus-per-task=1
#SBATCH --ntasks=1
#SBATCH --time=00:30:00
#SBATCH --output=uvs-merge-%j.out
set -euo pipefail

die() {
  echo "merge.sbatch: $*" >&2
  exit 1
}

[[ $# -eq 2 ]] || die "usage: sbatch merge.sbatch N OUT"
count=$1
out=$2
[[ $count =~ ^[1-9][0-9]*$ ]] || die "N must be a positive whole number, got '$count'"
uvs=${UVS:-uvs}
command -v "$uvs" >/dev/null || die "no uvs binary '$uvs': set UVS=/path/to/uvs or put uvs on PATH"

shards=()
for ((k = 0; k < count; k++)); do
  [[ -d $out/shard-$k ]] || die "$out/shard-$k is missing: did array task $k run?"
  shards+=("$out/shard-$k")
done
echo "merging $count shards of $out on $(hostname) into $out/merged"
exec "$uvs" merge "${shards[@]}" --out "$out/merged"
