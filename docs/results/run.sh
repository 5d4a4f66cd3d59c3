#!/usr/bin/env bash
# The evaluation behind docs/results.md, exactly as run (see each manifest.json for machine and wall time).
#
#   bash docs/results/run.sh            # evaluate (resumes), then rebuild docs/results.md, figures, model cards
#   bash docs/results/run.sh report     # only rebuild the report from the committed tables
#   bash docs/results/run.sh masked     # only the masked shipped policies (resumes), then the report
#
# Agents: the shipped policies, DeepSets trained with the same recipe and step count
# (docs/results/policies/, trained by docs/results/train_deepsets.sh; budgets in docs/results.md), SUMO's LC2013, keep lane, random.
# Protocol: the paper's full one (n = 30..90 step 5, 20 fixed-seed scenarios each, 150 decisions).
# The policies in docs/results/<scenario> propose as in the paper (--mask none); the shipped ones are
# evaluated again with the gate-check action mask (gate; on Fast Lanes also gate+lane_end) into
# docs/results/masked/.
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=.venv/bin/scene-decider
stage=${1:-all}
if [[ $stage == all ]]; then
  $bin evaluate --scenario fast_lanes --nice 5 --mask none \
      --agent deep_scene_sets=scene_decider/policies/deepscene_q_fast_lanes \
      --agent deepsets=docs/results/policies/deepsets_fast_lanes \
      --agent lc2013 --agent keep --agent random --out docs/results/fast_lanes
  $bin evaluate --scenario highway --nice 5 --mask none \
      --agent graph_q_all_close=scene_decider/policies/graph_q_highway \
      --agent deepsets=docs/results/policies/deepsets_highway \
      --agent lc2013 --agent keep --agent random --out docs/results/highway
fi
if [[ $stage == all || $stage == masked ]]; then
  for mask in gate gate+lane_end; do  # Highway has no lane ends: gate+lane_end drives as gate there
    $bin evaluate --scenario fast_lanes --nice 5 --mask $mask \
        --agent deep_scene_sets=scene_decider/policies/deepscene_q_fast_lanes --out docs/results/masked/fast_lanes
  done
  $bin evaluate --scenario highway --nice 5 --mask gate \
      --agent graph_q_all_close=scene_decider/policies/graph_q_highway --out docs/results/masked/highway
fi
masked=()
for scen in fast_lanes highway; do [[ -f docs/results/masked/$scen/results.csv ]] && masked+=(docs/results/masked/$scen); done
$bin report docs/results/fast_lanes docs/results/highway "${masked[@]}" --out docs/results.md --figures docs/figures \
    --model-card scene_decider/policies/deepscene_q_fast_lanes --model-card scene_decider/policies/graph_q_highway
