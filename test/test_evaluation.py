"""Evaluation protocol: fixed seeds shared by every agent, metrics of a scripted episode, runner + CLI."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from scene_decider.evaluation import cli
from scene_decider.evaluation.metrics import DecisionRecord, episode_metrics
from scene_decider.evaluation.protocol import EvaluationProtocol, EvaluationScenario, ProtocolError, scenario_seed
from scene_decider.evaluation.runner import AgentSpec, run_episode
from scene_decider.safety.action_mask import MaskSettings
from scene_decider.scene import EgoState, Lane, Scene, Vehicle, VehicleClass

# ------------------------------------------------------------------------------------ protocol


def test_full_protocol_is_the_papers():
    p = EvaluationProtocol("highway")
    assert p.vehicle_counts == (30, 35, 40, 45, 50, 55, 60, 65, 70, 75, 80, 85, 90)
    assert p.is_full and len(p) == 13 * 20 == len(list(p.scenarios()))
    seeds = [s.seed for s in p.scenarios()]
    assert len(set(seeds)) == len(seeds)  # every scenario its own seed
    from sumo_bridge.collect import DEFAULT_BASE_SEED

    # clear of the training data's episode seeds (collect: base seed + episode, base 1,000,000 or 0)
    assert 100_000 < min(seeds) and max(seeds) < DEFAULT_BASE_SEED
    assert p.episode_duration_s == 150 * 2.0


def test_seeds_are_fixed_a_priori_and_independent_of_agent_and_reduction():
    p = EvaluationProtocol("fast_lanes")
    first = [(s.n_vehicles, s.index, s.seed) for s in p.scenarios()]
    assert first == [(s.n_vehicles, s.index, s.seed) for s in EvaluationProtocol("fast_lanes").scenarios()]
    assert scenario_seed(90, 19) == 909_019  # the documented formula, not a draw
    small = p.reduced(vehicle_counts=(30, 90), scenarios_per_count=3, episode_steps=10)
    assert not small.is_full
    assert {(s.n_vehicles, s.index): s.seed for s in small.scenarios()}.items() <= \
        {(n, k): sd for n, k, sd in first}.items()
    with pytest.raises(ProtocolError, match="scenario must be"):
        EvaluationProtocol("city")
    with pytest.raises(ProtocolError, match="scenarios_per_count"):
        p.reduced(scenarios_per_count=0)
    with pytest.raises(ProtocolError, match="duplicates"):
        p.reduced(vehicle_counts=(30, 30))
    assert EvaluationProtocol.from_dict(small.to_dict()) == small


def test_cli_protocol_options():
    args = cli.build_parser().parse_args(["--scenario", "highway", "--agent", "keep", "--out", "x", "--quick"])
    p = cli.protocol_from_args(args, "highway")
    assert (p.vehicle_counts, p.scenarios_per_count, p.episode_steps) == ((30, 60, 90), 2, 20)
    args = cli.build_parser().parse_args(["--scenario", "highway", "--agent", "keep", "--out", "x",
                                          "--n", "30:50:10", "--episode-steps", "7"])
    p = cli.protocol_from_args(args, "highway")
    assert (p.vehicle_counts, p.scenarios_per_count, p.episode_steps) == ((30, 40, 50), 20, 7)
    args = cli.build_parser().parse_args(["--scenario", "fast_lanes", "--agent", "keep", "--out", "x"])
    assert cli.protocol_from_args(args, "fast_lanes").is_full


# ------------------------------------------------------------------------- scripted episode


def _scene(t, s, lane, vehicles=()):
    lanes = tuple(Lane(i, True) for i in range(4))
    return Scene(stamp=20.0 + 2.0 * t, ego=EgoState(s=s, lane_index=lane, speed=8.0, desired_speed=10.0),
                 vehicles=tuple(vehicles), lanes=lanes)


class ScriptedEnv:
    """Fast Lanes stand-in: odometer, lanes, SUMO's verdicts and a collision follow a fixed script."""

    # per decision: (odometer after [m], lane change SUMO would allow for a request, collision)
    SCRIPT = [(20.0, True, False), (38.0, True, False), (54.0, False, False), (70.0, True, True)]

    def __init__(self, blocker_at_t2=False):
        self.blocker = blocker_at_t2
        self.resets, self.actions = [], []

    def reset(self, seed=None, options=None):
        self.resets.append((seed, dict(options)))
        self.t, self.s, self.lane = 0, 0.0, 2
        return _scene(0, 0.0, 2), {}

    def step(self, action):
        self.actions.append(int(action))
        s_after, allowed, collision = self.SCRIPT[self.t]
        executed = action != 0 and allowed
        if executed:
            self.lane += 1 if action == 1 else -1
        self.t, self.s = self.t + 1, s_after
        vehicles = ()
        if self.blocker and self.t == 2:  # a car right beside the ego on the lane to its right
            vehicles = (Vehicle("x", VehicleClass.CAR, s_after, self.lane - 1, 8.0, 4.5),)
        info = {"executed": executed, "collision": collision, "requested": int(action)}
        return _scene(self.t, s_after, self.lane, vehicles), 0.0, collision, self.t >= 4, info


class ScriptedAgent:
    ego_lane_changes = "agent"
    ACTIONS = [1, 0, 2, 2]  # left, keep, right (refused by SUMO / the gate), right

    def reset(self, seed=None):
        self.t = 0

    def act(self, scene, info):
        self.t += 1
        return self.ACTIONS[self.t - 1]


def test_metrics_of_hand_built_records():
    recs = [DecisionRecord(10.0, 1, True, on_fast_lane=True), DecisionRecord(9.0, 0, False, on_fast_lane=True),
            DecisionRecord(8.0, 2, False, on_fast_lane=True, gate_rejected=True),
            DecisionRecord(7.0, 0, True, collision=True, on_fast_lane=False)]  # an LC2013-style own change
    m = episode_metrics(recs, gate_applied=True)
    assert (m.steps, m.duration_s, m.mean_speed) == (4, 8.0, 8.5)
    assert (m.lane_change_requests, m.lane_changes, m.refused_lane_changes, m.gate_rejections) == (2, 2, 1, 1)
    assert (m.collisions, m.fast_lane_share) == (1, 0.75)
    assert math.isnan(episode_metrics([DecisionRecord(1.0, 0, False)], False).fast_lane_share)
    with pytest.raises(ValueError, match="gate_applied"):
        episode_metrics(recs, gate_applied=False)
    with pytest.raises(ValueError, match="speed"):
        DecisionRecord(float("nan"), 0, False)
    with pytest.raises(ValueError, match="at least one"):
        episode_metrics([], True)


@pytest.mark.parametrize("gate", ["shadow", "enforce", "off"])
def test_scripted_episode_metrics_equal_hand_computed(gate):
    env = ScriptedEnv(blocker_at_t2=True)
    sc = EvaluationScenario("fast_lanes", 60, 3, scenario_seed(60, 3))
    row = run_episode(AgentSpec("keep", group="scripted"), sc, 4, gate=gate, env=env, agent=ScriptedAgent())
    assert env.resets == [(906_003, {"n_vehicles": 60, "episode_length": 4, "ego_lane_changes": "agent"})]
    # speeds from the odometer: 20/2, 18/2, 16/2, 16/2 m/s
    assert row["mean_speed"] == pytest.approx((10 + 9 + 8 + 8) / 4)
    assert row["steps"] == 4 and row["duration_s"] == 8.0
    assert row["lane_change_requests"] == 3  # left, right, right
    assert row["lane_changes"] == 2  # left at t0, right at t3; the right at t2 was refused
    assert row["refused_lane_changes"] == 1
    assert row["collisions"] == 1
    assert row["fast_lane_share"] == pytest.approx(3 / 4)  # lane 3 after t0, t1, t2; lane 2 after t3
    if gate == "off":
        assert (row["gate_applied"], row["gate_rejections"], row["gate_mode"]) == (False, 0, "off")
    else:  # the car beside the ego at t2 makes the RSS gate reject the request to change right
        assert (row["gate_applied"], row["gate_rejections"], row["gate_mode"]) == (True, 1, gate)
    # enforce turns the rejected request into KEEP before it reaches the simulation
    assert env.actions == ([1, 0, 0, 2] if gate == "enforce" else [1, 0, 2, 2])


class ScriptedQAgent(ScriptedAgent):
    """A policy stand-in: Q-values per decision (argmax LEFT, LEFT, RIGHT, RIGHT)."""

    Q = [[0.0, 1.0, 0.5], [0.0, 2.0, 1.0], [0.0, -1.0, 1.0], [0.0, 0.0, 1.0]]

    def q_values(self, scene):
        self.t += 1
        return self.Q[self.t - 1]


def test_the_action_mask_proposes_the_best_action_the_gate_approves():
    env = ScriptedEnv(blocker_at_t2=True)
    sc = EvaluationScenario("fast_lanes", 60, 3, scenario_seed(60, 3))
    spec = AgentSpec("policy", path="scripted", group="scripted", mask="gate")
    row = run_episode(spec, sc, 4, gate="shadow", env=env, agent=ScriptedQAgent(),
                      mask_settings=MaskSettings.gate_exact())
    # the gate's own check: t0 LEFT to lane 3; t1 LEFT masked (no lane 4) -> RIGHT; t2 RIGHT masked (car
    # beside) -> KEEP; t3 RIGHT
    assert env.actions == [1, 2, 0, 2]
    assert (row["action_mask"], row["mask_overrides"], row["gate_rejections"]) == ("gate", 2, 0)
    assert (row["lane_change_requests"], row["lane_changes"], row["refused_lane_changes"]) == (3, 3, 0)
    # the default floors: 4 s between changes, so t1 (2 s after t0's change) keeps too; t2 RIGHT is still
    # masked (car beside) and t3 RIGHT comes 6 s after the last change
    env = ScriptedEnv(blocker_at_t2=True)
    row = run_episode(spec, sc, 4, gate="shadow", env=env, agent=ScriptedQAgent())
    assert env.actions == [1, 0, 0, 2]
    assert (row["mask_overrides"], row["gate_rejections"], row["refused_lane_changes"]) == (2, 0, 0)
    plain = run_episode(AgentSpec("policy", path="scripted", group="scripted"), sc, 4, gate="shadow",
                        env=ScriptedEnv(blocker_at_t2=True), agent=ScriptedQAgent())
    assert (plain["action_mask"], plain["mask_overrides"]) == ("none", 0)


def test_decision_quality_columns_of_a_scripted_episode():
    env = ScriptedEnv(blocker_at_t2=True)
    sc = EvaluationScenario("fast_lanes", 60, 3, scenario_seed(60, 3))
    for gate, sumo in (("shadow", 1), ("enforce", 0)):  # enforce keeps the rejected request from SUMO
        row = run_episode(AgentSpec("keep", group="scripted"), sc, 4, gate=gate, env=env, agent=ScriptedAgent())
        assert row["sumo_refusals"] == sumo and row["refused_lane_changes"] == 1
        assert row["stopped_s"] == 0.0 and row["stopped_at_lane_end_s"] == 0.0  # 8-10 m/s throughout


def test_masks_apply_to_policies_only():
    keep, pol = AgentSpec("keep"), AgentSpec("policy", path="p", group="g")
    assert [(a.kind, a.mask) for a in cli.with_masks([keep, pol], "both")] == [
        ("keep", "none"), ("policy", "none"), ("policy", "gate+lane_end")]
    assert [a.mask for a in cli.with_masks([keep, pol], "gate")] == ["none", "gate"]
    with pytest.raises(ValueError, match="only policy agents"):
        AgentSpec("lc2013", mask="gate")
    with pytest.raises(ValueError, match="mask must be"):
        AgentSpec("policy", path="p", mask="oracle")


def test_every_agent_gets_the_same_scenarios():
    envs = {}
    for kind in ("keep", "random"):
        envs[kind] = ScriptedEnv()
        for sc in EvaluationProtocol("fast_lanes").reduced((30, 90), 3, 4).scenarios():
            run_episode(AgentSpec(kind), sc, 4, gate="off", env=envs[kind], agent=ScriptedAgent())
    keep = [(seed, o["n_vehicles"]) for seed, o in envs["keep"].resets]
    assert keep == [(seed, o["n_vehicles"]) for seed, o in envs["random"].resets]
    assert keep == [(scenario_seed(n, k), n) for n in (30, 90) for k in range(3)]


# ----------------------------------------------------------------------- SUMO end to end


def _tiny_policy(tmp_path):
    """A Deep Sets policy trained for a few steps on random data (only the plumbing is under test)."""
    from test_experiment import tiny_dataset

    from scene_decider.models import ModelConfig
    from scene_decider.training import TrainConfig, train

    data = tiny_dataset(tmp_path / "data", scenario="highway")
    cfg = TrainConfig(model=ModelConfig.paper("deepsets", vehicle_features=3), steps=20, checkpoint_every=20)
    return train(data, cfg, tmp_path / "run", progress=False)["policy_path"]


@pytest.mark.timeout(240)
def test_cli_evaluates_agents_in_sumo_and_resumes(tmp_path, capsys):
    policy = _tiny_policy(tmp_path)
    out = tmp_path / "results"
    argv = ["--scenario", "highway", "--agent", "keep", "--agent", "random", "--agent", f"deepsets={policy}",
            "--n", "30,45", "--scenarios", "2", "--episode-steps", "6", "--workers", "2", "--out", str(out)]
    assert cli.main(argv) == 0
    assert "REDUCED protocol" in capsys.readouterr().out
    df = pd.read_csv(out / "results.csv")
    assert len(df) == 3 * 2 * 2 and not (out / "partial.jsonl").exists()
    seeds = df.pivot_table(index=["n_vehicles", "scenario_index"], columns="group", values="seed")
    assert (seeds.nunique(axis=1) == 1).all()  # identical scenarios for every agent
    assert set(seeds["keep"]) == {scenario_seed(n, k) for n in (30, 45) for k in range(2)}
    assert (df["steps"] == 6).all() and df["fast_lane_share"].isna().all()  # Highway has no fast lanes
    keep = df[df.group == "keep"]
    assert (keep["lane_change_requests"] == 0).all() and (keep["lane_changes"] == 0).all()
    assert (df["mean_speed"] > 0).all() and (df["mean_speed"] <= 10.5).all()
    pol = df[df.group == "deepsets"]
    assert (pol["agent_kind"] == "policy").all() and (pol["training_steps"] == 20).all()
    # the default --mask gate+lane_end: the policy proposes only what the (shadow) gate approves
    assert (pol["action_mask"] == "gate+lane_end").all() and (pol["gate_rejections"] == 0).all()
    assert pol["agent"].str.endswith("+ gate mask + lane-end exit").all()
    assert (df[df.group != "deepsets"]["action_mask"] == "none").all()
    assert (pol["training_run"] == "run").all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["protocol"]["is_full"] is False and manifest["episodes"] == 12
    assert {a["spec"] for a in manifest["agents"]} == {"keep", "random", f"deepsets={policy}"}
    # resume: an interrupted run keeps the rows it had (partial.jsonl) and computes only the rest
    kept = df[df.n_vehicles == 30]
    (out / "results.csv").unlink()
    with open(out / "partial.jsonl", "w") as fh:
        for r in kept.to_dict("records"):
            fh.write(json.dumps(r) + "\n")
        fh.write('{"torn line')  # killed while writing
    assert cli.main(argv) == 0
    again = pd.read_csv(out / "results.csv")
    key = ["group", "n_vehicles", "scenario_index"]
    merged = again.merge(df, on=key, suffixes=("", "_first"))
    assert len(again) == 12
    old = merged[merged.n_vehicles == 30]
    assert (old["wall_s"] == old["wall_s_first"]).all()  # reused, not rerun
    new = merged[merged.n_vehicles == 45]
    # SUMO episodes are reproducible from their seed: the recomputed rows equal the first run's
    assert np.allclose(new["mean_speed"], new["mean_speed_first"])
    assert (new["lane_changes"] == new["lane_changes_first"]).all()
    # a policy whose weights changed since has its rows recomputed; the other agents' rows are kept
    manifest = json.loads((out / "manifest.json").read_text())
    for a in manifest["agents"]:
        if a["agent_kind"] == "policy":
            a["training"]["weights_sha256"] = "0" * 64
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert cli.main(argv) == 0
    third = pd.read_csv(out / "results.csv").merge(again, on=key, suffixes=("", "_before"))
    assert len(third) == 12
    same = third["wall_s"] == third["wall_s_before"]
    assert same[third.group != "deepsets"].all() and not same[third.group == "deepsets"].any()
    # every call that wrote into the directory is recorded once, in order, and the page's budget lists them
    first = "scene-decider evaluate " + " ".join(argv)
    assert json.loads((out / "manifest.json").read_text())["commands"] == [first]  # resumes: the same call
    plain = argv[:argv.index("--out")] + ["--mask", "none", "--out", str(out)]
    assert cli.main(plain) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["commands"] == [first, "scene-decider evaluate " + " ".join(plain)]
    assert manifest["command"] == manifest["commands"][-1]
    from scene_decider.evaluation import page
    assert page.commands_text(manifest) == f"`{manifest['commands'][0]}` and `{manifest['commands'][1]}`"
    assert page.commands_text({"command": "x"}) == "`x`"  # a manifest from before the list
    # a different protocol in the same directory is refused
    assert cli.main(argv[:-4] + ["--episode-steps", "7", "--out", str(out)]) == 2


def test_validation_protocol_never_meets_an_evaluation_seed():
    """The validation seeds (for choosing budgets and the policy to ship) are disjoint from every
    evaluation seed the protocol can use, survive the manifest round trip, and are not 'full'."""
    import argparse

    from scene_decider.evaluation.cli import protocol_from_args
    from scene_decider.evaluation.protocol import EVAL_SEED_BASE, MAX_SCENARIOS_PER_COUNT, VALIDATION_SEED_BASE

    full = EvaluationProtocol("highway").reduced(scenarios_per_count=MAX_SCENARIOS_PER_COUNT)
    val = EvaluationProtocol("highway", full.vehicle_counts, MAX_SCENARIOS_PER_COUNT, seed_base=VALIDATION_SEED_BASE)
    eval_seeds, val_seeds = {s.seed for s in full.scenarios()}, {s.seed for s in val.scenarios()}
    assert len(val_seeds) == len(eval_seeds) == 13 * MAX_SCENARIOS_PER_COUNT and not eval_seeds & val_seeds
    small = EvaluationProtocol.validation("fast_lanes")
    assert [s.seed for s in small.scenarios()][:5] == [703_000, 703_001, 703_002, 703_003, 704_000]
    assert not small.is_full and not dataclasses.replace(full.reduced(scenarios_per_count=20),
                                                         seed_base=VALIDATION_SEED_BASE).is_full
    d = small.to_dict()
    assert d["seed_formula"] == "700000 + 100 * n_vehicles + index" and EvaluationProtocol.from_dict(d) == small
    d.pop("seed_base")  # a manifest written before the field existed: the evaluation seeds
    assert EvaluationProtocol.from_dict(d).seed_base == EVAL_SEED_BASE
    with pytest.raises(ProtocolError, match="seed_base"):
        EvaluationProtocol("highway", seed_base=800_000)
    ns = argparse.Namespace(n=(30, 60), scenarios=2, episode_steps=5, quick=False, validation=True)
    assert {s.seed for s in protocol_from_args(ns, "highway").scenarios()} == {703_000, 703_001, 706_000, 706_001}
    ns.validation = False
    assert {s.seed for s in protocol_from_args(ns, "highway").scenarios()} == {903_000, 903_001, 906_000, 906_001}


def test_masked_rows_of_other_mask_settings_are_recomputed(tmp_path):
    """A resumed evaluation keeps its plain rows but not the masked ones computed with other MaskSettings."""
    from scene_decider.evaluation import runner

    rows = [{"agent": a, "training_run": "-", "scenario": "highway", "n_vehicles": 30, "scenario_index": 0,
             "action_mask": mask, "mean_speed": 8.0} for a, mask in (("p", "none"), ("p + gate mask", "gate"))]
    (tmp_path / runner.PARTIAL_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows))
    old = {"agents": []}  # a manifest from before MaskSettings: the gate's exact check, 100 m exit
    assert runner.started_mask_settings(old) == MaskSettings.gate_exact(100.0)
    kept = runner._done_rows(tmp_path, [], old, MaskSettings())
    assert [r["action_mask"] for r in kept] == ["none"]
    assert len(runner._done_rows(tmp_path, [], old, MaskSettings.gate_exact(100.0))) == 2
    same = {"agents": [], "mask_settings": dataclasses.asdict(MaskSettings())}
    assert len(runner._done_rows(tmp_path, [], same, MaskSettings())) == 2
    assert len(runner._done_rows(tmp_path, [], None, MaskSettings())) == 2  # nothing started: nothing to compare


@pytest.mark.parametrize("flag, value", [("--mask-min-distance", "nan"), ("--mask-min-time-between-changes", "-1"),
                                         ("--lane-end-exit-distance", "inf")])
def test_bad_mask_settings_on_the_command_line_are_one_line_errors(tmp_path, capsys, flag, value):
    argv = ["--scenario", "highway", "--agent", "keep", "--quick", "--out", str(tmp_path / "r"), flag, value]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("scene-decider evaluate: MaskSettings.") and "finite number >= 0" in err
    assert not (tmp_path / "r").exists()  # refused before anything was evaluated or written


def test_a_manifest_with_malformed_mask_settings_is_named(tmp_path):
    from scene_decider.evaluation import runner

    with pytest.raises(ValueError, match="manifest mask_settings .* are not MaskSettings"):
        runner.started_mask_settings({"mask_settings": {"min_distance": 2.0, "bogus": 1}})
    with pytest.raises(ValueError, match="are not MaskSettings: MaskSettings.min_distance"):
        runner.started_mask_settings({"mask_settings": {"min_distance": -2.0}})
