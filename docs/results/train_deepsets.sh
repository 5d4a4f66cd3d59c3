#!/usr/bin/env bash
# DeepSets baseline for docs/results.md: the shipped policies' recipe (docs/results/shipped/train_shipped.sh
# flags: tau 1e-3, gamma 0.99, p_lc 0.05, seed 0, one thread) and the same step count as the shipped policy
# of that scenario.  Usage: docs/results/train_deepsets.sh deepsets_highway data/highway 3 599400
#                           docs/results/train_deepsets.sh deepsets_fast_lanes data/fast_lanes 4 <steps>
set -euo pipefail
cd "$(dirname "$0")/../.."
name=$1; data=$2; vf=$3; steps=$4
export GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296
start=$(date +%s)
nice -n 10 .venv/bin/scene-decider train --dataset $data --arch deepsets --vehicle-features $vf \
  --steps $steps --seeds 0 --workers 1 --tau 1e-3 --gamma 0.99 --lane-change-penalty 0.05 \
  --checkpoint-every 10000 --log-every 2000 --out runs/$name
end=$(date +%s)
echo "{\"wall_s\": $((end - start)), \"finished\": \"$(date -Is)\", \"host\": \"$(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)\"}" > runs/$name/seed-0/policy/train_wall.json
cp runs/$name/seed-0/metrics.json runs/$name/seed-0/policy/train_metrics.json
echo done $name
