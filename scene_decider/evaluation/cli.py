"""`scene-decider evaluate`: agents on the fixed-seed evaluation protocol -> results table + manifest.

Agents (``--agent``, repeatable):

- ``lc2013``   SUMO's LC2013 lane-change model drives the ego (the paper's rule-based controller)
- ``keep``     always keep the lane
- ``random``   uniformly random actions (seeded by the scenario seed)
- ``PATH`` or ``GROUP=PATH``   a saved policy directory (scene_decider.policy); the group (curve of
  the report) is read from the policy's model config unless given, e.g.
  ``deep_scene_sets=scene_decider/policies/deepscene_q_fast_lanes``

Policies propose through the gate-check action mask by default, as the decider node does
(``--mask gate+lane_end``, :mod:`scene_decider.safety.action_mask`): the best action the safety
gate's check approves now, with the floors ``--mask-min-distance`` and
``--mask-min-time-between-changes`` over the gate's parameters, and leaving (never entering) a lane
that ends within ``--lane-end-exit-distance``; ``--mask gate`` without the lane-end rule; ``--mask
none`` is the paper's plain argmax; ``--mask both`` evaluates each policy with none and
gate+lane_end (two curves), ``--mask all`` with all three. The rule-based agents never take a mask.

The default is the paper's full protocol (n = 30, 35, ..., 90; 20 scenarios each; 150 decisions of
2 s per episode). ``--n``, ``--scenarios`` and ``--episode-steps`` (or ``--quick``) run a reduced
protocol, which the manifest and the report label as such. Interrupted runs resume: rerun the same
command and the episodes already in ``<out>/partial.jsonl`` are skipped.
"""
from __future__ import annotations

import argparse
import sys

from scene_decider.evaluation.protocol import (DEFAULT_EPISODE_STEPS, PAPER_SCENARIOS_PER_COUNT,
                                               PAPER_VEHICLE_COUNTS, VALIDATION_SEED_BASE, EVAL_SEED_BASE,
                                               EvaluationProtocol, ProtocolError)
from scene_decider.safety.action_mask import DEFAULT_MASK, MaskSettings

QUICK = {"n": (30, 60, 90), "scenarios": 2, "episode_steps": 20}


def _counts(text: str) -> tuple[int, ...]:
    try:
        out = []
        for part in text.split(","):
            part = part.strip()
            if ":" in part:  # start:stop:step, stop inclusive
                a, b, *c = (int(x) for x in part.split(":"))
                out.extend(range(a, b + 1, c[0] if c else 5))
            elif part:
                out.append(int(part))
        return tuple(out)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--n expects integers like 30,60,90 or 30:90:5, got {text!r}") from exc


def add_protocol_arguments(parser: argparse.ArgumentParser, prefix: str = "") -> None:
    """Options that choose the protocol (shared by evaluate and experiment)."""
    g = parser.add_argument_group("evaluation protocol (defaults: the paper's full protocol)")
    g.add_argument(f"--{prefix}n", dest="n", type=_counts, default=None,
                   help="traffic levels, e.g. 30,60,90 or 30:90:5 (default: 30:90:5)")
    g.add_argument(f"--{prefix}scenarios", dest="scenarios", type=int, default=None,
                   help=f"scenarios per traffic level (default: {PAPER_SCENARIOS_PER_COUNT})")
    g.add_argument(f"--{prefix}episode-steps", dest="episode_steps", type=int, default=None,
                   help=f"decisions of 2 s per episode (default: {DEFAULT_EPISODE_STEPS})")
    g.add_argument(f"--{prefix}quick", dest="quick", action="store_true",
                   help=f"reduced protocol for a quick check: n = {QUICK['n']}, {QUICK['scenarios']} scenarios, "
                        f"{QUICK['episode_steps']} decisions (explicit options override it)")
    g.add_argument(f"--{prefix}validation", dest="validation", action="store_true",
                   help=f"the validation seeds ({VALIDATION_SEED_BASE} + 100 n + k) instead of the evaluation "
                        "seeds: for choosing among policies (budgets, the run to ship) without looking at the "
                        "evaluation scenarios")


def protocol_from_args(args: argparse.Namespace, scenario: str) -> EvaluationProtocol:
    base = EvaluationProtocol(scenario=scenario,
                              seed_base=VALIDATION_SEED_BASE if getattr(args, "validation", False) else EVAL_SEED_BASE)
    quick = getattr(args, "quick", False)
    pick = lambda value, key, default: value if value is not None else (QUICK[key] if quick else default)
    return base.reduced(vehicle_counts=pick(args.n, "n", PAPER_VEHICLE_COUNTS),
                        scenarios_per_count=pick(args.scenarios, "scenarios", PAPER_SCENARIOS_PER_COUNT),
                        episode_steps=pick(args.episode_steps, "episode_steps", DEFAULT_EPISODE_STEPS))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scene-decider evaluate", description=__doc__.split("\n\n")[0],
                                epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", required=True, choices=("highway", "fast_lanes"))
    p.add_argument("--agent", dest="agents", action="append", required=True,
                   help="lc2013 | keep | random | PATH | GROUP=PATH (repeatable)")
    p.add_argument("--out", required=True, help="results directory (results.csv, manifest.json)")
    p.add_argument("--workers", type=int, default=2, help="parallel worker processes (default: %(default)s)")
    p.add_argument("--gate", choices=("shadow", "enforce", "off"), default="shadow",
                   help="offline safety gate (scene_decider.safety.rss) on lane-change requests: 'shadow' counts "
                        "the ones it would reject and passes them on (the paper's setting: SUMO's safety check "
                        "alone refuses), 'enforce' turns them into KEEP (the closed loop), 'off' (default: %(default)s)")
    p.add_argument("--gate-params", default=None,
                   help="safety_gate parameter YAML (default: config/safety_gate.param.yaml, as the node uses)")
    p.add_argument("--mask", choices=("gate", "gate+lane_end", "none", "both", "all"), default=DEFAULT_MASK,
                   help="policies: 'gate' proposes the best action the safety gate approves (checked with the "
                        "floors below), 'gate+lane_end' also leaves a lane that ends soon and does not enter "
                        "one (the decider's default), 'none' the plain argmax of the Q-values (the paper's "
                        "setting); 'both' evaluates each policy with 'none' and 'gate+lane_end', 'all' with all "
                        "three (default: %(default)s)")
    p.add_argument("--mask-min-distance", type=float, default=MaskSettings.min_distance,
                   help="[m] action mask: floor over the gate's min_distance; 0: the gate's own (default: %(default)s)")
    p.add_argument("--mask-min-time-between-changes", type=float, default=MaskSettings.min_time_between_changes,
                   help="[s] action mask: floor over the gate's min_time_between_changes; 0: the gate's own "
                        "(default: %(default)s)")
    p.add_argument("--lane-end-exit-distance", type=float, default=MaskSettings.lane_end_exit_distance,
                   help="[m] gate+lane_end: leave a lane ending within this, do not enter one (default: %(default)s)")
    p.add_argument("--nice", type=int, default=0, help="niceness of the worker processes")
    add_protocol_arguments(p)
    return p


def with_masks(agents: list, mask: str) -> list:
    """Each policy agent with ``mask``; twice (none, DEFAULT_MASK) for "both", three times for "all"."""
    from dataclasses import replace

    modes = {"both": ("none", DEFAULT_MASK), "all": ("none", "gate", "gate+lane_end")}.get(mask, (mask,))
    return [replace(a, mask=m) for a in agents for m in (modes if a.kind == "policy" else ("none",))]


def main(argv: list[str] | None = None) -> int:
    from scene_decider.evaluation.runner import AgentSpec, evaluate

    args = build_parser().parse_args(argv)
    try:
        protocol = protocol_from_args(args, args.scenario)
        agents = with_masks([AgentSpec.parse(a) for a in args.agents], args.mask)
        mask_settings = MaskSettings(args.mask_min_distance, args.mask_min_time_between_changes,
                                     args.lane_end_exit_distance)
        df = evaluate(agents, protocol, args.out, workers=args.workers, gate=args.gate,
                      gate_params_path=args.gate_params, nice=args.nice, mask_settings=mask_settings,
                      command=["scene-decider", "evaluate", *(argv if argv is not None else sys.argv[2:])])
    except (ProtocolError, ValueError, OSError) as exc:
        print(f"scene-decider evaluate: {exc}", file=sys.stderr)
        return 2
    label = "full protocol" if protocol.is_full else "REDUCED protocol"
    summary = df.groupby(["agent", "n_vehicles"])["mean_speed"].mean().unstack()
    print(f"{label}: {len(df)} episodes -> {args.out}\nmean speed [m/s]:\n{summary.round(2).to_string()}")
    quality = df.groupby("agent").agg(requests=("lane_change_requests", "sum"), refused=("refused_lane_changes", "sum"),
                                      stopped_at_lane_end_s=("stopped_at_lane_end_s", "mean"))
    quality["refused_share"] = quality["refused"] / quality["requests"].where(quality["requests"] > 0)
    print("decision quality (refused share of the requests; stopped at lane ends, s per episode):\n"
          + quality[["refused_share", "stopped_at_lane_end_s"]].round(3).to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
