"""Run agents on the evaluation protocol in parallel worker processes -> tidy results table + manifest.

Each (agent, scenario) pair is one task: a worker process resets the SUMO environment
(``SceneDecider/Highway-v0`` or ``SceneDecider/FastLanes-v0``) with the scenario's a-priori fixed seed
and traffic level, drives ``protocol.episode_steps`` decisions, and returns one row of
:mod:`.metrics`. libsumo holds one simulation per process, so parallelism is by processes (spawned;
each keeps its environment and loaded policies between tasks). Finished rows are appended to
``<out>/partial.jsonl`` at once, so an interrupted evaluation resumes where it stopped.

Per decision:

1. the agent proposes an action for the current Scene (a policy: argmax of its Q-values; with
   ``mask="gate"``, :func:`scene_decider.safety.action_mask.best_approved_action`: the action with
   the highest Q-value that the gate approves now, with the same parameters as step 2);
2. the offline safety gate (:func:`scene_decider.safety.rss.gate_decision`, the check the
   ``safety_gate`` node runs) checks a proposed lane change. ``gate="shadow"`` (default) only counts
   the changes it would reject and passes the proposal on unchanged, so agents are evaluated as in
   the paper (SUMO's safety module alone refuses unsafe changes); ``gate="enforce"`` turns a rejected
   change into KEEP, as in the closed loop; ``gate="off"`` skips it (``gate_applied = False``). The
   rule-based LC2013 controller's changes are SUMO's own and are never gated;
3. the environment applies the action (SUMO refuses a change it finds impossible) and simulates 2 s.

The ego's speed of a decision interval is :func:`.metrics.odometer_mean_speed` of the distance
driven along the road (the Scene's odometer ``ego.s``) over the 2 s, so ``mean_speed`` is the
odometer mean speed of the episode.
"""
from __future__ import annotations

import json
import logging
import os
import shlex
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import pandas as pd

from scene_decider.evaluation.metrics import (
    DecisionRecord,
    episode_metrics,
    odometer_mean_speed,
)
from scene_decider.evaluation.protocol import (
    DECISION_PERIOD_S,
    EvaluationProtocol,
    EvaluationScenario,
)
from scene_decider.evaluation.results import (
    MANIFEST_FILE,
    METRIC_DEFINITIONS,
    PARTIAL_FILE,
    RESULT_COLUMNS,
    RESULTS_FILE,
    ROW_KEY,
    append_partial,
    complete_older_table,
    git_commit,
    manifest_commands,
    read_partial,
    read_table,
    rows_counted_otherwise,
    write_manifest,
    write_table,
)
from scene_decider.machine import machine_description, package_versions
from scene_decider.safety.action_mask import MaskSettings
from scene_decider.safety.gate_params import DEFAULT_GATE_PARAMS, gate_params  # re-exported: the one loader

log = logging.getLogger(__name__)

RULE_AGENTS = {"lc2013": "rule_based", "keep": "keep_lane", "random": "random"}  # ours -> sumo_bridge.agents
RULE_LABELS = {"lc2013": "rule-based (SUMO LC2013)", "keep": "keep lane", "random": "random"}
GATE_MODES = ("shadow", "enforce", "off")


@dataclass(frozen=True)
class AgentSpec:
    """Which agent to evaluate and how its rows are labelled."""

    kind: str  # "policy", "lc2013", "keep" or "random"
    path: str = ""  # policy directory (kind == "policy")
    group: str = ""  # report curve; for a policy read from its model config when empty
    label: str = ""  # display name; default from the group
    training_run: str = "-"  # for a policy: its directory name unless given
    mask: str = "none"  # policy: "gate" / "gate+lane_end" (safety.action_mask) or "none" (the paper's argmax)

    def __post_init__(self) -> None:
        from scene_decider.safety.action_mask import MASK_MODES

        if self.kind not in ("policy", *RULE_AGENTS):
            raise ValueError(f"agent kind must be 'policy' or one of {sorted(RULE_AGENTS)}, got {self.kind!r}")
        if self.kind == "policy" and not self.path:
            raise ValueError("a policy agent needs a path")
        if self.mask not in MASK_MODES:
            raise ValueError(f"mask must be one of {MASK_MODES}, got {self.mask!r}")
        if self.mask != "none" and self.kind != "policy":
            raise ValueError(f"the action mask needs Q-values: only policy agents take one, not {self.kind!r}")

    @classmethod
    def parse(cls, text: str) -> AgentSpec:
        """``lc2013`` | ``keep`` | ``random`` | ``PATH`` | ``GROUP=PATH``."""
        text = text.strip()
        if text in RULE_AGENTS:
            return cls(text, group=text, label=RULE_LABELS[text])
        group, sep, path = text.partition("=")
        if not sep:
            group, path = "", text
        if not Path(path).exists():
            raise ValueError(f"--agent {text!r}: not lc2013/keep/random and no policy at {path}")
        return cls.policy(path, group=group or None)

    @classmethod
    def policy(cls, path: str, group: str | None = None, training_run: str | None = None,
               label: str | None = None, mask: str = "none") -> AgentSpec:
        return cls("policy", str(path), group or "", label or "", training_run or "-", mask)

    @property
    def spec(self) -> str:
        """The ``--agent`` text that recreates this agent."""
        return self.kind if self.kind != "policy" else (f"{self.group}={self.path}" if self.group else self.path)


def resolve_agent(agent: AgentSpec) -> tuple[AgentSpec, dict]:
    """Fill group/label/training_run of a policy from its files; returns (spec, training budget)."""
    if agent.kind != "policy":
        return agent, {}
    from scene_decider.evaluation.groups import GROUP_LABELS, MASK_SUFFIXES, group_of
    from scene_decider.policy import load

    pol = load(agent.path)  # raises PolicyError naming the bad file
    meta = pol.metadata or {}
    group = agent.group or meta.get("group") or group_of(pol.model_config)
    path = Path(agent.path)
    run = agent.training_run if agent.training_run != "-" else (
        path.parent.name if path.name == "policy" else path.name)
    tc = meta.get("train_config", {}) or {}
    def _json(*candidates: Path) -> dict:
        for cand in candidates:
            if cand.is_file():
                try:
                    doc = json.loads(cand.read_text())
                    return doc if isinstance(doc, dict) else {}
                except json.JSONDecodeError:
                    return {}
        return {}

    # the trainer's summary next to the policy (a run directory), or the shipped copies of it
    metrics = _json(path / "train_metrics.json", path / "metrics.json", path.parent / "metrics.json")
    wall_doc = _json(path / "train_wall.json")
    wall = next((v for v in (meta.get("train_wall_s"), wall_doc.get("wall_s"), meta.get("wall_time_s"),
                             metrics.get("wall_time_s")) if isinstance(v, (int, float))), None)
    import hashlib

    from scene_decider.policy import WEIGHTS_FILE

    weights = path / WEIGHTS_FILE if path.is_dir() else path.parent / WEIGHTS_FILE
    dataset = meta.get("dataset_path") or meta.get("dataset") or "?"
    ds_doc = _json(Path(dataset) / "manifest.json") if dataset != "?" else {}
    shards = ds_doc.get("shards")
    ds_transitions = (sum(int(sh.get("transitions", 0)) for sh in shards.values())
                      if isinstance(shards, dict) else None)
    training = {"weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest(),
                "dataset_transitions": ds_transitions,
                "dataset_seeds": (f"{ds_doc['base_seed']} + episode (n in {ds_doc.get('n_range')})"
                                  if "base_seed" in ds_doc else None),
                "steps": int(meta.get("steps", metrics.get("steps", tc.get("steps", -1)))),
                "seed": int(tc.get("seed", -1)),
                "dataset": dataset, "wall_s": wall,
                "seeds_in_process": int(meta.get("seeds_in_process") or metrics.get("seeds_in_process") or 1),
                "machine": meta.get("machine") or wall_doc.get("host") or "?", "arch": pol.model_config.arch,
                "tau": tc.get("tau"), "lr": tc.get("lr"), "batch_size": tc.get("batch_size"),
                "lane_change_penalty": tc.get("lane_change_penalty"), "gamma": tc.get("gamma")}
    label = agent.label or GROUP_LABELS.get(group, group) + MASK_SUFFIXES.get(agent.mask, "")
    return replace(agent, group=group, label=label, training_run=run), training


# ----------------------------------------------------------------------------------- worker side

_ENVS: dict = {}
_POLICIES: dict = {}


def _env(scenario: str):
    if scenario not in _ENVS:
        import gymnasium

        import sumo_bridge  # noqa: F401  registers the environments
        from scene_decider.evaluation.protocol import ENV_IDS

        for other in list(_ENVS):  # libsumo: one simulation per process
            _ENVS.pop(other).close()
        _ENVS[scenario] = gymnasium.make(ENV_IDS[scenario]).unwrapped
    return _ENVS[scenario]


class _PolicyAgent:
    ego_lane_changes = "agent"

    def __init__(self, path: str) -> None:
        from scene_decider.policy import load

        self.policy = load(path)

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, scene, info) -> int:
        action, _ = self.policy(scene)
        return int(action)

    def q_values(self, scene):
        """The policy's Q-values for ``scene`` (KEEP, LEFT, RIGHT)."""
        return self.policy(scene)[1]


def _agent(spec: AgentSpec):
    if spec.kind == "policy":
        if spec.path not in _POLICIES:
            import torch

            torch.set_num_threads(1)
            _POLICIES[spec.path] = _PolicyAgent(spec.path)
        return _POLICIES[spec.path]
    from sumo_bridge.agents import make_agent

    return make_agent(RULE_AGENTS[spec.kind])


def _base_lanes(scenario: str) -> int | None:
    """Lanes of the ring without the fast lanes (an ego above them is on a fast lane); None: no fast lanes."""
    from sumo_bridge.scenarios import get_scenario

    spec = get_scenario(scenario)
    return spec.base_lanes if spec.fast_lanes else None


_GATE_PARAMS: dict = {}


def _gate(params_path: str | None = None):
    """(gate_decision, Proposal, params) of the offline safety gate (params loaded once per path)."""
    from scene_decider.safety.rss import Proposal, gate_decision

    if params_path not in _GATE_PARAMS:
        _GATE_PARAMS[params_path] = gate_params(params_path)
    return gate_decision, Proposal, _GATE_PARAMS[params_path]


def _decide(agent, scene, info, mask_params, last_change: float | None, exit_distance: float) -> tuple[int, bool]:
    """(proposed action, whether the action mask overrode the argmax); ``mask_params`` None: no mask."""
    if mask_params is None:
        return int(agent.act(scene, info)), False
    from scene_decider.safety.action_mask import best_approved_action

    choice = best_approved_action(agent.q_values(scene), scene, scene.stamp, mask_params,
                                  last_change_stamp=last_change, leave_ending_lane_within=exit_distance)
    return int(choice.action), choice.overridden


def _lane_end_ahead(scene) -> float | None:
    """[m] distance from the ego's front to the end of its own lane, None where no end is known."""
    lane = scene.lane(scene.ego.lane_index)
    return None if lane is None else lane.distance_to_end


def _offline_gate(gate_fns, gate: str, scene, proposed: int, last_change: float | None,
                  masked: bool) -> tuple[int, bool, float | None]:
    """(action sent to the environment, gate rejected it, stamp of the last approved change) for one proposal."""
    from scene_decider.scene import Action

    if proposed == Action.KEEP:
        return proposed, False, last_change
    if gate_fns is None:  # no gate: a masked proposal is approved by construction
        return proposed, False, scene.stamp if masked else last_change
    gate_decision, proposal_cls, params = gate_fns
    res = gate_decision(scene, proposal_cls(Action(proposed), scene.stamp), scene.stamp, params,
                        last_change_stamp=last_change)
    if res.approved:
        return proposed, False, scene.stamp
    return (int(Action.KEEP) if gate == "enforce" else proposed), True, last_change


def run_episode(agent_spec: AgentSpec, scenario: EvaluationScenario, episode_steps: int, gate: str = "shadow",
                env=None, agent=None, gate_params_path: str | None = None,
                mask_settings: MaskSettings | None = None) -> dict:
    """One episode of one agent on one scenario; returns the row (identity columns + metrics).

    ``env`` (a SceneDecider environment, unwrapped) and ``agent`` (``reset(seed)``, ``act(scene, info)``,
    ``ego_lane_changes``; ``q_values(scene)`` for ``agent_spec.mask == "gate"``) default to this
    process's cached ones for the scenario and ``agent_spec``. ``mask_settings`` (default
    ``MaskSettings()``) tightens the gate's parameters for the mask's check and sets the
    ``gate+lane_end`` exit distance (docs/results/mask_validation.py chooses them on validation seeds).
    """
    if gate not in GATE_MODES:
        raise ValueError(f"gate must be one of {GATE_MODES}, got {gate!r}")
    t0 = time.perf_counter()
    env = env if env is not None else _env(scenario.scenario)
    agent = agent if agent is not None else _agent(agent_spec)
    # the random agent draws from its own stream seeded by the scenario seed (reproducible per episode)
    agent.reset(scenario.seed)
    sumo_drives = agent.ego_lane_changes == "sumo"
    gate_fns = None if (gate == "off" or sumo_drives) else _gate(gate_params_path)
    mask_params, exit_distance = None, 0.0
    if agent_spec.mask != "none":
        mask_params, exit_distance = (mask_settings or MaskSettings()).check_params(_gate(gate_params_path)[2],
                                                                                    agent_spec.mask)
    base_lanes = _base_lanes(scenario.scenario)
    options = {"n_vehicles": scenario.n_vehicles, "episode_length": episode_steps,
               "ego_lane_changes": agent.ego_lane_changes}
    scene, info = env.reset(seed=scenario.seed, options=options)
    records = []
    last_change = None  # [s] the gate's last approval (the mask's own choice where no gate runs)
    for _ in range(episode_steps):
        proposed, overridden = _decide(agent, scene, info, mask_params, last_change, exit_distance)
        action, rejected, last_change = _offline_gate(gate_fns, gate, scene, proposed, last_change,
                                                      masked=mask_params is not None)
        s0, end_before = scene.ego.s, _lane_end_ahead(scene)
        scene, _, terminated, truncated, info = env.step(action)
        speed = odometer_mean_speed(max(0.0, scene.ego.s - s0), DECISION_PERIOD_S)
        on_fast = None if base_lanes is None else bool(scene.ego.lane_index >= base_lanes)
        records.append(DecisionRecord(speed=speed, requested=proposed, executed=bool(info["executed"]),
                                      collision=bool(info["collision"]), on_fast_lane=on_fast,
                                      gate_rejected=rejected, sent_to_env=action == proposed,
                                      lane_end_ahead=_lane_end_ahead(scene), mask_override=overridden,
                                      lane_end_ahead_start=end_before))
        if terminated or truncated:
            break
    m = episode_metrics(records, gate_applied=gate_fns is not None)
    return {"agent": agent_spec.label or agent_spec.group, "group": agent_spec.group, "agent_kind": agent_spec.kind,
            "training_run": agent_spec.training_run, "policy_path": agent_spec.path,
            "scenario": scenario.scenario, "n_vehicles": scenario.n_vehicles, "scenario_index": scenario.index,
            "seed": scenario.seed, "episode_steps": episode_steps, "gate_mode": gate if gate_fns else "off",
            "action_mask": agent_spec.mask, **m.as_dict(), "wall_s": time.perf_counter() - t0}


def _task(args) -> dict:
    agent_spec, scenario, steps, gate, params_path, mask_settings = args
    return run_episode(agent_spec, scenario, steps, gate, gate_params_path=params_path, mask_settings=mask_settings)


def _init_worker(nice: int) -> None:
    if nice:
        os.nice(nice)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


# ----------------------------------------------------------------------------------- driver side


def _started_manifest(out: Path, protocol: EvaluationProtocol, gate: str) -> dict | None:
    """The manifest of an earlier evaluation in ``out`` (None); ValueError if it ran another protocol or gate,
    or if ``out`` holds a manifest.json that is not an evaluation's (a dataset's, an experiment's: never
    overwritten)."""
    path = out / MANIFEST_FILE
    if not path.exists():
        return None
    try:
        started = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the manifest of the earlier evaluation: {exc}; "
                         "use another --out directory") from None
    kind = started.get("kind") if isinstance(started, dict) else None
    if not isinstance(started, dict) or kind not in ("evaluation", None) or (kind is None and "protocol" not in started):
        what = f"kind {kind!r}" if kind else "no kind and no protocol" if isinstance(started, dict) else "not a JSON object"
        raise ValueError(f"{path}: not the manifest of an evaluation ({what}): {out} holds something else "
                         "(a dataset?); use another --out directory")
    if not isinstance(started.get("protocol", {}), dict):
        raise ValueError(f"{path}: 'protocol' is not an object; use another --out directory")
    if started and started.get("protocol", {}).get("scenario") is not None:
        same = (EvaluationProtocol.from_dict(started["protocol"]) == protocol and started.get("gate") == gate)
        if not same:
            raise ValueError(f"{out}: holds an evaluation with a different protocol or gate mode; "
                             "use another --out directory")
    return started


def started_mask_settings(started: dict | None) -> MaskSettings:
    """The MaskSettings an earlier evaluation's manifest ran its masked agents with.

    A manifest written before the field existed ran the mask with the gate's parameters unchanged
    and a 100 m lane-end exit without the no-entry rule; ``MaskSettings.gate_exact(100.0)`` stands for
    it (the defaults differ, so such rows are recomputed; only an evaluation asking for exactly
    these settings would reuse gate+lane_end rows that lack the no-entry rule).
    """
    recorded = (started or {}).get("mask_settings")
    if not recorded:
        return MaskSettings.gate_exact(100.0)
    try:
        return MaskSettings(**recorded)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"manifest mask_settings {recorded!r} are not MaskSettings: {exc}") from None


def _done_rows(out: Path, resolved: list[tuple[AgentSpec, dict]], started: dict | None,
               mask_settings: MaskSettings) -> list[dict]:
    """Rows already computed in ``out`` (partial.jsonl, results.csv), minus those of policies whose weights
    changed and the masked ones of other mask settings."""
    done_rows = read_table(out).to_dict("records") if (out / RESULTS_FILE).exists() else []  # a finished earlier run
    done_rows += read_partial(out)  # an interrupted later one: its rows are newer and win
    done_rows = list({tuple(r[k] for k in ROW_KEY): r for r in done_rows}.values())
    before_settings = None if started is None else started_mask_settings(started)
    if before_settings is not None and before_settings != mask_settings:
        masked = [r for r in done_rows if r.get("action_mask", "none") != "none"]
        if masked:
            log.warning("%s: %d masked episodes ran with %s, now %s: they are recomputed", out, len(masked),
                        before_settings, mask_settings)
            done_rows = [r for r in done_rows if r.get("action_mask", "none") == "none"]
    if started is not None and done_rows:
        stale = rows_counted_otherwise(complete_older_table(pd.DataFrame(done_rows)), started)
        if stale.any():
            here = {(s.label or s.group, s.training_run) for s, _ in resolved}
            others = sorted({r["agent"] for r, old in zip(done_rows, stale) if old
                             and (r["agent"], r["training_run"]) not in here})
            if others:  # this call cannot recompute them, and the table would claim today's count for them
                raise ValueError(f"{out}: episodes of {', '.join(others)} (not in this call) were counted with an "
                                 "earlier definition of stopped_at_lane_end_s: recount them first with "
                                 f"docs/results/restate_stopped_at_lane_end.py {out}, or evaluate them too")
            log.warning("%s: %d episodes with stopped time were counted with an earlier definition of "
                        "stopped_at_lane_end_s: they are recomputed", out, int(stale.sum()))
            done_rows = [r for r, old in zip(done_rows, stale) if not old]
    before = {(a.get("agent"), a.get("training_run")): a for a in (started or {}).get("agents", [])}
    for s, t in resolved:
        old = before.get((s.label or s.group, s.training_run), {}).get("training", {}).get("weights_sha256")
        if old and old != t.get("weights_sha256"):
            log.warning("%s: weights changed since the last evaluation in %s; its episodes are recomputed",
                        s.path, out)
            done_rows = [r for r in done_rows if (r["agent"], r["training_run"]) != (s.label or s.group, s.training_run)]
    return done_rows


def _gate_info(gate: str, params_path: str | None) -> dict | None:
    """The gate's parameter file and values for the manifest (None with the gate off)."""
    if gate == "off":
        return None
    return {"params_file": params_path or (str(DEFAULT_GATE_PARAMS) if DEFAULT_GATE_PARAMS.is_file()
                                           else "RssParams defaults"),
            "params": asdict(gate_params(params_path))}


def _new_manifest(protocol, gate, gate_info, resolved, started, done_rows, workers, command) -> dict:
    this_call = shlex.join(command) if command else "evaluate(...)"
    # today's definitions only once the table is complete (evaluate's last write): until then a resumed
    # table still holds rows counted by the started table's (none recorded: the earlier ones)
    definitions = METRIC_DEFINITIONS if started is None else started.get("metric_definitions")
    manifest = {
        "kind": "evaluation", "protocol": protocol.to_dict(), "gate": gate, "gate_params": gate_info,
        "agents": [{**asdict(s), "agent": s.label or s.group, "agent_kind": s.kind, "spec": s.spec, "training": t}
                   for s, t in resolved],  # + earlier agents whose rows this directory keeps (below)
        "machine": machine_description(), "workers": workers, "git_commit": git_commit(),
        "versions": package_versions(),
        **({"metric_definitions": dict(definitions)} if definitions else {}),
        "command": this_call,
        "commands": list(dict.fromkeys([*manifest_commands(started or {}), this_call])),  # every call, first first
        "started": (started or {}).get("started", time.strftime("%Y-%m-%dT%H:%M:%S%z")),
        "wall_s": float((started or {}).get("wall_s", 0.0)),
    }
    before = {(a.get("agent"), a.get("training_run")): a for a in (started or {}).get("agents", [])}
    current = {(a["agent"], a["training_run"]) for a in manifest["agents"]}
    kept = {(r["agent"], r["training_run"]) for r in done_rows}
    manifest["agents"] += [a for key, a in before.items() if key not in current and key in kept]
    return manifest


def _run_tasks(tasks: list, out: Path, rows: list[dict], workers: int, nice: int, bar) -> None:
    """Run the episodes (in ``workers`` spawned processes), appending each row to partial.jsonl and ``rows``."""
    if workers <= 1:
        for t in tasks:
            row = _task(t)
            append_partial(out, [row])
            rows.append(row)
            bar.update()
        return
    import multiprocessing as mp

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                             initargs=(nice,)) as pool:
        futures = [pool.submit(_task, t) for t in tasks]
        for fut in as_completed(futures):
            row = fut.result()
            append_partial(out, [row])
            rows.append(row)
            bar.update()


def _results_frame(rows: list[dict], manifest: dict) -> pd.DataFrame:
    """The results table of ``rows`` with every column, training steps and seeds from the manifest."""
    df = complete_older_table(pd.DataFrame(rows))  # rows of partial.jsonl files from older versions
    for c in RESULT_COLUMNS:
        if c not in df.columns:
            df[c] = None
    budgets = {(a["agent"], a["training_run"]): a.get("training") or {} for a in manifest["agents"]}
    keys = list(zip(df["agent"], df["training_run"]))
    df["training_steps"] = [budgets.get(key, {}).get("steps", -1) if k == "policy" else 0
                            for key, k in zip(keys, df["agent_kind"])]
    df["training_seed"] = [budgets.get(key, {}).get("seed", -1) if k == "policy" else -1
                           for key, k in zip(keys, df["agent_kind"])]
    return df


def evaluate(agents: Sequence[AgentSpec], protocol: EvaluationProtocol, out_dir: str | Path, workers: int = 2,
             gate: str = "shadow", nice: int = 0, progress: bool = True,
             command: Sequence[str] | None = None, gate_params_path: str | None = None,
             mask_settings: MaskSettings | None = None) -> pd.DataFrame:
    """Evaluate every agent on every scenario of ``protocol``; writes and returns the results table.

    Resumes from ``out_dir/partial.jsonl``; a manifest from a different protocol in ``out_dir`` is
    refused (ValueError) rather than mixed in. ``mask_settings`` (default ``MaskSettings()``) is
    the masked agents' check (recorded in the manifest); masked episodes computed with other
    settings are recomputed.
    """
    from tqdm import tqdm

    if gate not in GATE_MODES:
        raise ValueError(f"gate must be one of {GATE_MODES}, got {gate!r}")
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a directory")
    resolved = [resolve_agent(a) for a in agents]
    out.mkdir(parents=True, exist_ok=True)
    specs = [s for s, _ in resolved]
    labels = [(s.label, s.training_run) for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"two agents share a label and training run: {labels}; give them distinct GROUP= names")
    mask_settings = mask_settings or MaskSettings()
    started = _started_manifest(out, protocol, gate)
    done_rows = _done_rows(out, resolved, started, mask_settings)
    done = {tuple(r[k] for k in ROW_KEY) for r in done_rows}
    params_path = None if gate_params_path is None else str(Path(gate_params_path).resolve())
    tasks = [(spec, sc, protocol.episode_steps, gate, params_path, mask_settings) for spec in specs
             for sc in protocol.scenarios()
             if (spec.label or spec.group, spec.training_run, sc.scenario, sc.n_vehicles, sc.index) not in done]
    manifest = _new_manifest(protocol, gate, _gate_info(gate, params_path), resolved, started, done_rows, workers,
                             command)
    manifest["mask_settings"] = asdict(mask_settings)
    write_manifest(out, manifest)  # written first, so a resumed run can check its protocol
    t0 = time.perf_counter()
    rows = list(done_rows)
    bar = tqdm(total=len(tasks) + len(done_rows), initial=len(done_rows), disable=not progress, unit="episode",
               desc=f"evaluate {protocol.scenario}", mininterval=2.0)
    try:
        _run_tasks(tasks, out, rows, workers, nice, bar)
    finally:
        bar.close()
        manifest["wall_s"] += time.perf_counter() - t0
        write_manifest(out, manifest)
    df = _results_frame(rows, manifest)
    write_table(df, out / RESULTS_FILE)
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    manifest["episodes"] = len(df)
    manifest["metric_definitions"] = dict(METRIC_DEFINITIONS)  # every row is counted by today's code now
    write_manifest(out, manifest)
    (out / PARTIAL_FILE).unlink(missing_ok=True)
    return df
