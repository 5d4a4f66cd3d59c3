#!/usr/bin/env bash
# Graph-Q's divergence with the tau 1e-3 recipe (issue #13): seeds 3 and 6 of the paper experiment's
# graph_q_all_close runs diverged (mean Q far above 1 / (1 - gamma) = 100). This retrains exactly those
# runs -- same model config, dataset, seed (so the same minibatch stream), batch, lr, gamma, p_lc --
# with the paper's tau 1e-4, and prints mean Q every 10k steps beside the tau 1e-3 runs' (read from
# the experiment's Ray results).
#
#   bash docs/results/tau_diagnostic/run.sh [STEPS] [EXPERIMENT_DIR]     # trains (resumes), then prints
#   bash docs/results/tau_diagnostic/run.sh report [EXPERIMENT_DIR]      # only prints
#   bash docs/results/tau_diagnostic/run.sh eval [EXPERIMENT_DIR]        # how the runs drive: the tau 1e-4 policies
#       and the experiment's tau 1e-3 policies of the same seeds and of stable seed 0 on the validation seeds
#       (n = 30, 40, ..., 90, 4 scenarios, the paper's plain argmax) into runs/tau_diagnostic/eval
set -euo pipefail
cd "$(dirname "$0")/../../.."
steps=${1:-200000}
exp=${2:-runs/experiments/highway-paper-10seeds}
out=runs/tau_diagnostic
if [[ $steps == eval ]]; then
  exec .venv/bin/scene-decider evaluate --scenario highway --validation --n 30,40,50,60,70,80,90 --scenarios 4 \
      --mask none --workers 2 --out $out/eval \
      --agent "tau1e-4_seed3=$out/seed-3/policy" --agent "tau1e-4_seed6=$out/seed-6/policy" \
      --agent "tau1e-3_seed3=$exp/runs/graph_q_all_close-c00-seed3/policy" \
      --agent "tau1e-3_seed6=$exp/runs/graph_q_all_close-c00-seed6/policy" \
      --agent "tau1e-3_seed0=$exp/runs/graph_q_all_close-c00-seed0/policy"
fi
if [[ $steps != report ]]; then  # train (resumes)
  model=$(.venv/bin/python -c "import json,sys; print(json.dumps(json.load(open(sys.argv[1]))['train_config']['model']))" \
      "$exp/runs/graph_q_all_close-c00-seed3/trial.json")
  .venv/bin/scene-decider train --dataset data/highway --arch gcn --model-json "$model" --seeds 3 6 \
      --steps "$steps" --batch-size 64 --lr 1e-4 --tau 1e-4 --gamma 0.99 --lane-change-penalty 0.05 \
      --checkpoint-every 10000 --log-every 1000 --processes 2 --seeds-per-process 1 --nice 10 --out $out
fi
.venv/bin/python docs/results/tau_diagnostic/summary.py "$out" "$exp"
