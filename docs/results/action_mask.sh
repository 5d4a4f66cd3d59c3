#!/usr/bin/env bash
# The shipped policies with and without the gate-check action mask (evaluate --mask all: none, gate, gate+lane_end) on a
# REDUCED protocol: n = 30, 60, 90, the protocol's first 8 fixed-seed scenarios each, 150 decisions.
# Results in docs/results/action_mask/{fast_lanes,highway}; the "Decision quality" section of the
# page built from them compares both settings (Welch's t-test on the mean speed).
#
#   bash docs/results/action_mask.sh            # evaluate (resumes), then write docs/results/action_mask.md
#   bash docs/results/action_mask.sh report     # only rebuild the page from the committed tables
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=.venv/bin/scene-decider
out=docs/results/action_mask
reduced=(--n 30,60,90 --scenarios 8 --mask all --nice 10)
if [[ "${1:-}" != report ]]; then
  $bin evaluate --scenario fast_lanes "${reduced[@]}" \
      --agent deep_scene_sets=scene_decider/policies/deepscene_q_fast_lanes --out $out/fast_lanes
  $bin evaluate --scenario highway "${reduced[@]}" \
      --agent graph_q_all_close=scene_decider/policies/graph_q_highway --out $out/highway
fi
$bin report $out/fast_lanes $out/highway --out $out.md --figures $out/figures
