#!/usr/bin/env bash
# Train (or continue) one shipped policy and copy the result into scene_decider/policies/<name>/.
#
#   docs/results/shipped/train_shipped.sh graph_q_highway [MAX_MINUTES]
#   docs/results/shipped/train_shipped.sh deepscene_q_fast_lanes [MAX_MINUTES]
#
# The run lives in runs/<name>/seed-<seed> (checkpoint.pt, tb/, metrics.json, policy/; the seed is the
# shipped policy's, from its provenance.json where it came from an experiment run, else 0). Without
# MAX_MINUTES it trains to the full 1.25M steps. It resumes from runs/<name>/seed-0/checkpoint.pt,
# or, in a fresh checkout, from the trainer checkpoint kept in the repository (not in the installed
# package) at docs/results/shipped/<name>/train_checkpoint.pt, so running it again without
# MAX_MINUTES finishes the 1.25M-step job. Run it under nohup for a background job. The installed
# package gets only what loading the policy needs (policy.json, policy.safetensors) and its
# training record (train_metrics.json, train_wall.json, MODEL_CARD.md).
set -euo pipefail
cd "$(dirname "$0")/../../.."
name=${1:?usage: train_shipped.sh graph_q_highway|deepscene_q_fast_lanes [MAX_MINUTES]}
minutes=${2:-}
case "$name" in
  graph_q_highway)        args=(--dataset data/highway --arch gcn --vehicle-features 3 --edges all_close) ;;
  deepscene_q_fast_lanes) args=(--dataset data/fast_lanes --arch scene_sets --vehicle-features 4) ;;
  *) echo "unknown policy $name" >&2; exit 2 ;;
esac
ship=scene_decider/policies/$name
keep=docs/results/shipped/$name  # the trainer checkpoint, outside the installed package
seed=0
if [[ -f $ship/provenance.json ]]; then
  seed=$(.venv/bin/python -c "import json, sys; print(int(json.load(open(sys.argv[1]))['seed']))" "$ship/provenance.json")
fi
# tau = 1e-3 (the paper: 1e-4): see the model cards, the budget here is ~10x fewer steps than 1.25M
common=(--steps 1250000 --seeds "$seed" --workers 1 --tau 1e-3 --gamma 0.99 --lane-change-penalty 0.05
        --checkpoint-every 10000 --log-every 2000)
run=runs/$name/seed-$seed
mkdir -p "$run" "$ship" "$keep"
if [[ ! -f $run/checkpoint.pt && -f $keep/train_checkpoint.pt ]]; then
  cp "$keep/train_checkpoint.pt" "$run/checkpoint.pt"
fi
export GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967296
.venv/bin/scene-decider train "${args[@]}" "${common[@]}" --out "runs/$name" ${minutes:+--max-minutes "$minutes"}
cp "$run/policy/policy.json" "$run/policy/policy.safetensors" "$ship/"
cp "$run/checkpoint.pt" "$keep/train_checkpoint.pt"
cp "$run/metrics.json" "$ship/train_metrics.json"
# the trainer's metrics.json sums the training wall time over every call and resume (the checkpoint carries it)
.venv/bin/python - "$run/metrics.json" "$ship/train_wall.json" "$(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)" <<'PY'
import json, sys, time
m = json.load(open(sys.argv[1]))
json.dump({"wall_s": m["train_wall_s"], "cumulative": True, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "host": sys.argv[3]}, open(sys.argv[2], "w"), indent=2)
PY
echo "shipped $ship"
