"""Write MODEL_CARD.md of a shipped policy from its training record (run by train_shipped.sh's user).

    .venv/bin/python docs/results/shipped/make_model_card.py graph_q_highway

Reads policy.json, train_metrics.json, train_wall.json (written by train_shipped.sh) and the dataset
manifest; keeps an existing evaluation section (between the EVALUATION markers) untouched.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]
SHIPPED = REPO / "scene_decider" / "policies"  # the installed policies
SELECTIONS = REPO / "docs" / "results" / "shipped" / "selection"  # select_policy.py --out directories
TOOLS = "docs/results/shipped"  # this script, train_shipped.sh and the trainer checkpoints
EVAL_START, EVAL_END = "<!-- EVALUATION START -->", "<!-- EVALUATION END -->"
EVAL_PLACEHOLDER = ("_To be filled by the evaluation (scene_decider/evaluation): mean agent speed vs. number of "
                    "vehicles against the rule-based LC2013 controller on the fixed-seed protocol._")


def main(name: str, shipped: Path = SHIPPED, selections: Path = SELECTIONS) -> int:
    from scene_decider.evaluation.groups import DISPLAY_NAMES, SCENARIO_TITLES, group_of
    from scene_decider.features import VEHICLE_FEATURES
    from scene_decider.policy import load, ranges_markdown

    d = shipped / name
    pol = json.loads((d / "policy.json").read_text())
    met = json.loads((d / "train_metrics.json").read_text())
    wall = json.loads((d / "train_wall.json").read_text())
    tc = met["config"]
    ds_path = pol["metadata"].get("dataset_path")
    man = json.loads((REPO / ds_path / "manifest.json").read_text()) if ds_path and (REPO / ds_path / "manifest.json").exists() else {}
    group = group_of(load(d).model_config)
    scenario = man.get("scenario") or Path(ds_path or "?").name
    title = f"{DISPLAY_NAMES[group].policy} ({SCENARIO_TITLES.get(scenario, scenario)})"
    nf = pol["model"]["vehicle_features"]
    what = f"{DISPLAY_NAMES[group].description}, vehicle features ({', '.join(VEHICLE_FEATURES[:nf])})"
    old = (d / "MODEL_CARD.md").read_text() if (d / "MODEL_CARD.md").exists() else ""
    evaluation = old[old.index(EVAL_START) + len(EVAL_START):old.index(EVAL_END)].strip() if EVAL_START in old else EVAL_PLACEHOLDER
    m = tc["model"]
    cmd_file = REPO / "runs" / name / "command.json"
    cmd = json.loads(cmd_file.read_text())["argv"] if cmd_file.exists() else ["(see train_shipped.sh)"]
    cmd = ["scene-decider"] + cmd[1:] if cmd and cmd[0].endswith("scene-decider") else cmd
    stopped = met.get("stopped_by_time_limit")
    ranges_section = ranges_markdown(load(d))
    prov_file = d / "provenance.json"
    if prov_file.is_file():
        training = _training_from_experiment(json.loads(prov_file.read_text()), tc, met, wall, name, selections)
    else:
        training = f"""## Training
- offline clipped double Q, seed {tc['seed']}, batch {tc['batch_size']}, Adam lr {tc['lr']}, gamma {tc['gamma']},
  lane-change penalty {tc['lane_change_penalty']}, tau {tc['tau']} (the paper: 1e-4; raised 10x so that the target networks converge within
  the budget one session allows, a fraction of the paper's 1.25M steps).
- **steps: {met['steps']:,} of the 1,250,000 target**{' (stopped by the wall-time limit of this session)' if stopped else ''};
  final loss {met['final_loss']:.4f}, final mean Q {met['final_mean_q']:.2f}.
- wall time {wall['wall_s'] / 60:.1f} min ({met['steps_per_s']:.0f} steps/s) on {wall['host']}, 1 thread, while other jobs
  (dataset collection, a second training, tests) shared the 2 cores; finished {wall['finished']}.
- command: `{TOOLS}/train_shipped.sh {name} {cmd[cmd.index('--max-minutes') + 1] if '--max-minutes' in cmd else ''}`, which ran
  `{' '.join(cmd)}`. To finish the 1.25M steps, run it again without a time limit:
  `nohup nice {TOOLS}/train_shipped.sh {name} &` — it resumes from
  `{TOOLS}/{name}/train_checkpoint.pt` (bit-identical continuation) and re-ships the result.
"""
    card = f"""# {title}

{what}. Files: `policy.json` + `policy.safetensors` (load with `scene_decider.policy.load`),
`train_metrics.json`, `train_wall.json`; the trainer checkpoint to continue training is kept in the
repository, not in the installed package: `{TOOLS}/{name}/train_checkpoint.pt`.

## Data
- dataset `{ds_path}`: scenario `{man.get('scenario')}`, {sum(s['transitions'] for s in man.get('shards', {}).values()) if man else '?'} transitions,
  traffic n in {man.get('n_range')}, collected by the `{man.get('agent')}` agent (rule-based driving with
  random lane changes, SUMO safety module), base seed {man.get('base_seed')}.

## Network
- arch `{m['arch']}`, vehicle features {m['vehicle_features']}, phi {m['phi']}, rho {m['rho']}, GCN {m['gcn'] if m['arch'] in ('gcn', 'scene_graphs') else '-'},
  head {m['head']}, shared last layer {m['shared_last'] if m['arch'].startswith('scene') else '-'}, graph edges {m['graph']['edges'] if m['arch'] in ('gcn', 'scene_graphs') else '-'}
  (edge weights {m['graph']['edge_weights'] if m['arch'] in ('gcn', 'scene_graphs') else '-'}). Q-values = mean of the two online nets.

{training}
{ranges_section}
## Evaluation against the rule-based controller
{EVAL_START}
{evaluation}
{EVAL_END}
"""
    (d / "MODEL_CARD.md").write_text(card)
    print(f"wrote {d / 'MODEL_CARD.md'}")
    return 0


def _training_from_experiment(prov: dict, tc: dict, met: dict, wall: dict, name: str, selections: Path) -> str:
    """The Training section of a policy shipped from an experiment run (ship_from_selection.py)."""
    proto = prov["selection_protocol"]
    rows = []
    for run, sc in sorted(prov["scores"].items(), key=lambda kv: -kv[1]["mean_speed"]):
        refused = "-" if sc.get("refused_share") is None else f"{sc['refused_share']:.1%}"
        mark = " (shipped)" if run == prov["run"] else (" (reference)" if run in prov.get("references", {}) else "")
        rows.append(f"| {run}{mark} | {sc['mean_speed']:.3f} | {refused} | {int(sc['episodes'])} |")
    refs = ", ".join(f"{r} ({'beaten' if b else 'NOT beaten'})" for r, b in prov.get("beats_references", {}).items())
    mask = prov.get("selection_mask", "none")
    proposing = ("the plain argmax (the paper's setting)" if mask == "none"
                 else f"the decider's action mask `{mask}`")
    scored = f"; scored on the same episodes: {refs}" if refs else ""
    return f"""## Training
- offline clipped double Q, seed {tc['seed']}, batch {tc['batch_size']}, Adam lr {tc['lr']}, gamma {tc['gamma']},
  lane-change penalty {tc['lane_change_penalty']}, tau {tc['tau']} (the paper: 1e-4; the learning curves' recipe, see
  docs/evaluation.md "The experiment over training runs").
- **steps: {met['steps']:,}** (the budget chosen from the learning curves; the paper: 1,250,000); final loss
  {met['final_loss']:.4f}, final mean Q {met['final_mean_q']:.2f}.
- training wall time **{wall['wall_s'] / 60:.1f} min summed over every call and resume** on {wall['host']}, 1 thread
  ({wall.get('seeds_in_process') or 1} seed(s) stacked in the process); finished {wall['finished']}.
- one of the runs of experiment `{Path(prov['experiment']).name}` (run `{prov['run']}`), command
  `{prov['command']}`; chosen as the fastest on the validation protocol (n = {', '.join(map(str, proto['vehicle_counts']))},
  {proto['scenarios_per_count']} scenarios each, {proto['episode_steps']} decisions, seeds {proto['seed_formula']}, never an
  evaluation seed), proposing through {proposing}, among the finished runs of its variant{scored}. Validation
  scores:

| run | validation mean speed [m/s] | refused share | episodes |
|---|---|---|---|
""" + "\n".join(rows) + "\n\n" + _later_selections(prov, selections) + f"""  The trainer checkpoint to continue it: `{TOOLS}/{name}/train_checkpoint.pt`.
"""


def _later_selections(prov: dict, selections: Path) -> str:
    """Reruns of the selection over more finished runs of the same variant (select_policy.py --out
    docs/results/shipped/selection/...): their choice and scores, so the card shows every run scored
    ("" when there is none)."""
    out = []
    for f in sorted(selections.glob("*/selection.json")):
        sel = json.loads(f.read_text())
        if (sel.get("experiment") != prov["experiment"] or sel.get("variant") != prov["variant"]
                or sel.get("protocol") != prov["selection_protocol"] or len(sel["scores"]) <= len(prov["scores"])):
            continue
        n_runs = sum(not run.startswith("reference:") for run in sel["scores"])
        same = "the same run" if sel["chosen"] == prov["run"] else f"**another run, `{sel['chosen']}`** (not re-shipped)"
        rows = [f"| {run}{' (chosen)' if run == sel['chosen'] else ''}"
                f"{' (reference)' if run.startswith('reference:') else ''} | {sc['mean_speed']:.3f} | "
                f"{'-' if sc.get('refused_share') is None else format(sc['refused_share'], '.1%')} | {int(sc['episodes'])} |"
                for run, sc in sorted(sel["scores"].items(), key=lambda kv: -kv[1]["mean_speed"])]
        out.append(f"""  A later rerun of the selection over {n_runs} finished runs, same protocol and mask
  (`{f.parent.relative_to(REPO) if f.is_relative_to(REPO) else f.parent}`), chose {same}:

| run | validation mean speed [m/s] | refused share | episodes |
|---|---|---|---|
""" + "\n".join(rows) + "\n\n")
    return "".join(out)


if __name__ == "__main__":
    names = sorted(p.name for p in SHIPPED.iterdir() if (p / "policy.json").is_file())
    if len(sys.argv) != 2 or sys.argv[1] not in names:
        print(f"usage: make_model_card.py NAME  (NAME: {' | '.join(names)})", file=sys.stderr)
        sys.exit(0 if len(sys.argv) == 2 and sys.argv[1] in ("-h", "--help") else 2)
    sys.exit(main(sys.argv[1]))
