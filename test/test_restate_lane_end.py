"""stopped_at_lane_end_s: today's definition (the lane end tested at the interval's start and end), tables
counted by the earlier one (the end only) reported as not measured, recomputed on resume, and
docs/results/restate_stopped_at_lane_end.py, which recounts them and checks every other column."""
from __future__ import annotations

import importlib.util
import json
import math
import re
from pathlib import Path

import pytest

from scene_decider.evaluation import page
from scene_decider.evaluation.protocol import EvaluationProtocol
from scene_decider.evaluation.results import read_table, write_table
from scene_decider.evaluation.runner import AgentSpec, evaluate

ROOT = Path(__file__).resolve().parents[1]
# the random agent on Fast Lanes at 90 vehicles: episodes 0 and 3 stop at a lane end (2026-12-15)
PROTOCOL = EvaluationProtocol(scenario="fast_lanes").reduced(vehicle_counts=(90,), scenarios_per_count=4,
                                                             episode_steps=150)


def _restate_module():
    spec = importlib.util.spec_from_file_location("restate", ROOT / "docs" / "results" / "restate_stopped_at_lane_end.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _as_earlier(out: Path, zero_at_lane_end: bool = True) -> None:
    """Make ``out`` look like a table of the earlier definition (manifest without metric_definitions)."""
    manifest = json.loads((out / "manifest.json").read_text())
    manifest.pop("metric_definitions")
    (out / "manifest.json").write_text(json.dumps(manifest))
    if zero_at_lane_end:  # what the end-only test gave for a stop left in the interval's course
        df = read_table(out)
        df.loc[df["stopped_s"] > 0, "stopped_at_lane_end_s"] = 0.0
        write_table(df, out / "results.csv")


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    out = tmp_path_factory.mktemp("fresh") / "ev"
    df = evaluate([AgentSpec.parse("random")], PROTOCOL, out, workers=1, progress=False)
    assert (df["stopped_s"] > 0).sum() >= 1, "the protocol must have an episode with stopped time"
    assert json.loads((out / "manifest.json").read_text())["metric_definitions"] == {
        "stopped_at_lane_end_s": "start_or_end"}
    return out, df


def test_a_table_of_the_earlier_definition_reports_its_stopped_rows_as_not_measured(fresh, tmp_path):
    import shutil

    out = tmp_path / "ev"
    shutil.copytree(fresh[0], out)
    _as_earlier(out)
    table = page.load_inputs([str(out)]).table
    stopped = table["stopped_s"] > 0
    assert table.loc[stopped, "stopped_at_lane_end_s"].isna().all()
    assert (table.loc[~stopped, "stopped_at_lane_end_s"] == 0).all()  # no stop: 0 under every definition


def test_resuming_a_table_of_the_earlier_definition_recomputes_its_stopped_episodes(fresh, tmp_path):
    import shutil

    out = tmp_path / "ev"
    shutil.copytree(fresh[0], out)
    _as_earlier(out)
    again = evaluate([AgentSpec.parse("random")], PROTOCOL, out, workers=1, progress=False)
    want = fresh[1].set_index("scenario_index")["stopped_at_lane_end_s"].sort_index()
    assert again.set_index("scenario_index")["stopped_at_lane_end_s"].sort_index().astype(float).tolist() == want.tolist()
    assert json.loads((out / "manifest.json").read_text())["metric_definitions"]["stopped_at_lane_end_s"] == "start_or_end"


def test_restate_recounts_checks_the_other_columns_and_resumes(fresh, tmp_path, capsys):
    import shutil

    restate = _restate_module()
    out = tmp_path / "tables" / "ev"
    shutil.copytree(fresh[0], out)
    _as_earlier(out)
    assert restate.main([str(tmp_path / "tables"), "--workers", "1"]) == 0
    got = read_table(out).set_index("scenario_index")["stopped_at_lane_end_s"].sort_index()
    assert got.astype(float).tolist() == fresh[1].set_index("scenario_index")["stopped_at_lane_end_s"].sort_index().tolist()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["metric_definitions"]["stopped_at_lane_end_s"] == "start_or_end"
    assert manifest["restated"][0]["episodes_rerun"] == int((fresh[1]["stopped_s"] > 0).sum())
    assert restate.main([str(out)]) == 0 and "already counted by today's definition" in capsys.readouterr().out
    # a rerun that does not reproduce the table's other columns: refused, nothing written
    _as_earlier(out, zero_at_lane_end=False)
    df = read_table(out)
    i = df.index[df["stopped_s"] > 0][0]
    df.loc[i, "mean_speed"] += 0.5
    write_table(df, out / "results.csv")
    before = (out / "results.csv").read_bytes()
    assert restate.main([str(out), "--workers", "1"]) == 1
    assert re.search(r"NOT RESTATED: .*differs from the table in \['mean_speed'\].*nothing written",
                     capsys.readouterr().out)
    assert (out / "results.csv").read_bytes() == before
    assert "metric_definitions" not in json.loads((out / "manifest.json").read_text())


def test_restate_skips_tables_copied_from_another(tmp_path, fresh, capsys):
    import shutil

    out = tmp_path / "baselines"
    shutil.copytree(fresh[0], out)
    _as_earlier(out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["derived_from"] = "docs/results/fast_lanes (the rows of lc2013, keep, random only)"
    (out / "manifest.json").write_text(json.dumps(manifest))
    assert _restate_module().main([str(out)]) == 0
    assert "skipped (restate the source)" in capsys.readouterr().out
    assert math.isnan(page.load_inputs([str(out)]).table.query("stopped_s > 0")["stopped_at_lane_end_s"].iloc[0])


def test_restate_refuses_a_table_whose_policy_has_other_weights_now(tmp_path):
    """A path that holds a newer policy than the table's (weights_sha256 in the manifest) cannot be rerun."""
    import hashlib

    from scene_decider.policy import WEIGHTS_FILE

    restate = _restate_module()
    policy = tmp_path / "policy"
    policy.mkdir()
    (policy / WEIGHTS_FILE).write_bytes(b"the weights now")
    spec = AgentSpec("policy", path=str(policy), group="deep_scene_sets", training_run="r")
    manifest = {"agents": [{"path": str(policy), "training_run": "r",
                            "training": {"weights_sha256": hashlib.sha256(b"the weights then").hexdigest()}}]}
    assert restate._changed_weights(manifest, {spec}) == [str(policy)]
    manifest["agents"][0]["training"]["weights_sha256"] = hashlib.sha256(b"the weights now").hexdigest()
    assert restate._changed_weights(manifest, {spec}) == []
    (policy / WEIGHTS_FILE).unlink()
    assert restate._changed_weights(manifest, {spec}) == [str(policy)]  # gone: cannot be rerun either


def test_an_interrupted_resume_of_an_earlier_table_does_not_claim_todays_count(fresh, tmp_path, monkeypatch):
    """The manifest says today's definition only once every row is counted by it: a resume interrupted
    after one recomputed episode keeps the earlier label, and the next resume recomputes the rest
    (review s10 H1: the old rows had been labelled as new and overwrote the recomputed ones)."""
    import shutil

    from scene_decider.evaluation import runner

    out = tmp_path / "ev"
    shutil.copytree(fresh[0], out)
    _as_earlier(out, zero_at_lane_end=False)
    df = read_table(out)
    df.loc[df["stopped_s"] > 0, "stopped_at_lane_end_s"] = 99.0  # a marker no episode can give
    write_table(df, out / "results.csv")
    real = runner._task
    calls = []

    def interrupted(args):
        if calls:
            raise KeyboardInterrupt
        calls.append(args)
        return real(args)

    monkeypatch.setattr(runner, "_task", interrupted)
    with pytest.raises(KeyboardInterrupt):
        evaluate([AgentSpec.parse("random")], PROTOCOL, out, workers=1, progress=False)
    assert "metric_definitions" not in json.loads((out / "manifest.json").read_text())
    monkeypatch.setattr(runner, "_task", real)
    again = evaluate([AgentSpec.parse("random")], PROTOCOL, out, workers=1, progress=False)
    want = fresh[1].set_index("scenario_index")["stopped_at_lane_end_s"].sort_index()
    assert again.set_index("scenario_index")["stopped_at_lane_end_s"].sort_index().astype(float).tolist() == want.tolist()


def test_evaluating_some_agents_of_an_earlier_table_refuses_to_drop_the_others(tmp_path):
    """Stale episodes of an agent this call does not evaluate cannot be recomputed: one clear error instead of
    dropping them (review s10 H2: they vanished from the table, which then claimed today's count)."""
    out = tmp_path / "ev"
    evaluate([AgentSpec.parse("random"), AgentSpec.parse("keep")], PROTOCOL, out, workers=1, progress=False)
    _as_earlier(out)
    rows_before = len(read_table(out))
    with pytest.raises(ValueError, match=r"episodes of random \(not in this call\).*restate_stopped_at_lane_end"):
        evaluate([AgentSpec.parse("keep")], PROTOCOL, out, workers=1, progress=False)
    assert len(read_table(out)) == rows_before
