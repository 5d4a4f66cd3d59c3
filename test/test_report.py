"""The report builds docs-style Markdown, figures and its t-tests (over training runs) from a small results table."""
from __future__ import annotations

import math
import os

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from scene_decider.evaluation import model_card, page, paper_claims, report
from scene_decider.evaluation import stats as evstats
from scene_decider.evaluation.groups import display_label
from scene_decider.evaluation.metrics import METRIC_COLUMNS
from scene_decider.evaluation.protocol import EvaluationProtocol, scenario_seed
from scene_decider.evaluation.results import ResultsError, write_manifest, write_table


def _rows(group, scenario, runs, base_speed, rng, ns=(30, 60, 90), k=4, share=None, mask="none"):
    rows = []
    for run in runs:
        offset = rng.normal(0, 0.1) if run != "-" else 0.0
        for n in ns:
            for i in range(k):
                m = dict.fromkeys(METRIC_COLUMNS, 0)
                m.update(steps=10, duration_s=20.0, mean_speed=base_speed - 0.02 * n + offset + rng.normal(0, 0.05),
                         gate_applied=False, fast_lane_share=(share if share is not None else math.nan))
                rows.append({"agent": display_label(group) + ("" if mask == "none" else " + gate mask"), "group": group,
                             "action_mask": mask,
                             "agent_kind": "policy" if run != "-" else group, "training_run": run,
                             "policy_path": f"/p/{run}" if run != "-" else "", "training_steps": 1000 if run != "-" else 0,
                             "training_seed": 0, "scenario": scenario, "n_vehicles": n, "scenario_index": i,
                             "seed": scenario_seed(n, i), "episode_steps": 10, "gate_mode": "off", "wall_s": 0.1, **m})
    return rows


@pytest.fixture
def tables(tmp_path):
    rng = np.random.default_rng(0)
    fl = (_rows("deep_scene_sets", "fast_lanes", ["a", "b", "c"], 10.0, rng, share=0.4)
          + _rows("lc2013", "fast_lanes", ["-"], 8.0, rng, share=0.02)
          + _rows("keep", "fast_lanes", ["-"], 7.0, rng, share=0.0))
    hw = (_rows("graph_q_all_close", "highway", ["g1"], 9.0, rng)
          + _rows("deepsets", "highway", ["d1"], 9.0, rng)
          + _rows("lc2013", "highway", ["-"], 8.5, rng))
    out = []
    for name, rows, scen in (("fl", fl, "fast_lanes"), ("hw", hw, "highway")):
        d = tmp_path / name
        d.mkdir()
        write_table(pd.DataFrame(rows), d / "results.csv")
        proto = EvaluationProtocol(scenario=scen).reduced(vehicle_counts=(30, 60, 90), scenarios_per_count=4,
                                                          episode_steps=10)
        write_manifest(d, {"protocol": proto.to_dict(), "wall_s": 12.0, "command": "scene-decider evaluate ...",
                           "machine": {"cpu": "test cpu", "cores": 2},
                           "agents": [{"agent": "x", "group": "deep_scene_sets", "agent_kind": "policy",
                                       "training_run": "a", "spec": "deep_scene_sets=/p/a",
                                       "training": {"steps": 1000, "seed": 0, "wall_s": 36.0}}]})
        out.append(d)
    return out


def test_report_builds_page_and_figures(tables, tmp_path):
    out_md, figs = tmp_path / "docs" / "results.md", tmp_path / "docs" / "figures"
    rc = report.main([str(t) for t in tables] + ["--out", str(out_md), "--figures", str(figs)])
    assert rc == 0
    text = out_md.read_text()
    for comp in ("fast_lanes_architectures", "highway_architectures"):
        assert (figs / f"{comp}.png").stat().st_size > 1000
    assert (figs / "fast_lane_share.png").exists()
    for comp in ("fast_lanes_ablation", "fast_lanes_inputs", "highway_edges"):  # < 2 of their groups present
        assert not (figs / f"{comp}.png").exists()
    assert "REDUCED protocol" in text and "scene-decider evaluate --scenario fast_lanes" in text
    assert "Not evaluated" in text and "Deep Scene-Sets (multiple rho)" in text
    assert "](figures/fast_lanes_architectures.png)" in text
    # 3 training runs vs the rule-based agent on the same seeds: the unit is a run, not an episode
    df = pd.concat([pd.read_csv(t / "results.csv") for t in tables])
    a = df[(df.group == "deep_scene_sets") & (df.n_vehicles == 90)].groupby("training_run")["mean_speed"].mean()
    b = df[(df.group == "lc2013") & (df.n_vehicles == 90) & (df.scenario == "fast_lanes")]["mean_speed"]
    ref = stats.ttest_1samp(a, b.mean())
    t, p = ref.statistic, ref.pvalue
    assert f"| 3 vs 1 runs: the runs' means against the rule-based agent's mean on the same seeds (one-sample t) " \
           f"| {page.fmt(t, 2)} | {page.fmt_p(p)} | agrees |" in text
    pooled = stats.ttest_ind(df[(df.group == "deep_scene_sets") & (df.n_vehicles == 90)]["mean_speed"], b,
                             equal_var=False).pvalue
    assert pooled < p / 10  # pooling the runs' episodes would have overstated the evidence
    # two single runs (Highway Graph-Q vs Deep Sets) stay Welch over their episodes
    g = df[(df.group == "graph_q_all_close") & (df.n_vehicles == 90)]["mean_speed"]
    d = df[(df.group == "deepsets") & (df.n_vehicles == 90) & (df.scenario == "highway")]["mean_speed"]
    assert f"| 4 vs 4 episodes (Welch) | {page.fmt(stats.ttest_ind(g, d, equal_var=False).statistic, 2)} | " \
           f"{page.fmt_p(stats.ttest_ind(g, d, equal_var=False).pvalue)} |" in text
    assert "two-sided" in text
    # fast-lane share of the learned agent, computed from the table
    assert f"{100 * df[df.group == 'deep_scene_sets'].fast_lane_share.mean():.1f} %" in text


def test_curve_std_is_over_training_runs_when_there_are_several(tables):
    inputs = page.load_inputs(tables)
    st = evstats.curve_stats(inputs.table, "fast_lanes", "deep_scene_sets").set_index("n_vehicles")
    df = inputs.table
    sub = df[(df.group == "deep_scene_sets") & (df.n_vehicles == 60)]
    run_means = sub.groupby("training_run")["mean_speed"].mean()
    assert st.loc[60, "std_over"] == "training runs" and st.loc[60, "runs"] == 3
    assert st.loc[60, "mean"] == pytest.approx(run_means.mean())
    assert st.loc[60, "std"] == pytest.approx(run_means.std(ddof=1))
    one = evstats.curve_stats(df, "fast_lanes", "lc2013").set_index("n_vehicles")
    assert one.loc[60, "std_over"] == "scenarios" and one.loc[60, "episodes"] == 4


def test_welch_verdicts():
    r = evstats.TestResult(90, 2.0, 1.0, 5, 5, 3.0, 0.01, "episodes")
    assert paper_claims.verdict(r) == "agrees"
    assert paper_claims.verdict(evstats.TestResult(90, 1.0, 2.0, 5, 5, -3.0, 0.01, "episodes")) == "disagrees"
    assert paper_claims.verdict(evstats.TestResult(90, 1.0, 2.0, 5, 5, -1.0, 0.4, "episodes")).startswith(
        "not significant (opposite")
    assert paper_claims.verdict(None).startswith("not evaluated")


def test_p_values_print_readably_also_when_they_underflow():
    from scipy.stats import ttest_ind

    assert page.fmt_p(0.034) == "0.034" and page.fmt_p(5.5e-5) == "5.5e-05" and page.fmt_p(float("nan")) == "-"
    p = ttest_ind([100.0 + 0.001 * i for i in range(300)], [0.001 * i for i in range(300)]).pvalue
    assert p == 0.0 and page.fmt_p(p) == "< 1e-300"  # scipy's p underflows for groups this far apart


def test_bad_tables_give_clear_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"agent": ["x"], "mean_speed": [1.0]}).to_csv(bad, index=False)
    assert report.main([str(bad), "--out", str(tmp_path / "r.md")]) == 2
    assert "missing columns" in capsys.readouterr().err
    with pytest.raises(ResultsError, match="no such results table"):
        page.load_inputs([tmp_path / "nothing.csv"])


def test_overlapping_tables_are_rejected(tables):
    with pytest.raises(ResultsError, match="overlap"):
        page.load_inputs([tables[0], tables[0] / "results.csv"])


def test_model_card_gets_only_its_evaluation_section(tables, tmp_path):
    card_dir = tmp_path / "pol"
    card_dir.mkdir()
    card = card_dir / "MODEL_CARD.md"
    head = "# Model card\n\n## Training\n\nsteps: as trained\n\n## Evaluation summary\n\n(reserved)\n"
    tail = "\n## Limitations\n\nhand-written text\n"
    card.write_text(head + tail)
    # point the learned rows of one run at this policy directory
    fl = pd.read_csv(tables[0] / "results.csv")
    fl.loc[fl.training_run == "a", "policy_path"] = str(card_dir)
    write_table(fl, tables[0] / "results.csv")
    argv = [str(t) for t in tables] + ["--out", str(tmp_path / "docs" / "results.md"), "--figures",
                                       str(tmp_path / "docs" / "f"), "--model-card", str(card_dir)]
    assert report.main(argv) == 0
    text = card.read_text()
    assert text.startswith("# Model card\n\n## Training\n\nsteps: as trained\n\n## Evaluation summary\n")
    assert text.endswith(tail) and "(reserved)" not in text
    assert model_card.CARD_BEGIN in text and "REDUCED" in text.upper()
    mine = fl[fl.training_run == "a"]
    assert f"{mine[mine.n_vehicles == 90].mean_speed.mean():.2f} ±" in text
    assert "../docs/results.md" in text
    assert report.main(argv) == 0  # idempotent: the marked block is replaced in place
    assert card.read_text().count(model_card.CARD_BEGIN) == 1 and card.read_text().endswith(tail)
    (card_dir / "MODEL_CARD.md").write_text("# card without the section\n")
    assert report.main(argv) == 2


def test_model_card_with_reserved_markers(tables, tmp_path):
    card_dir = tmp_path / "pol2"
    card_dir.mkdir()
    card = card_dir / "MODEL_CARD.md"
    before = "# Card\n\n## Evaluation against the rule-based controller\n<!-- EVALUATION START -->\n"
    after = "<!-- EVALUATION END -->\n\n## Notes\nkeep me\n"
    card.write_text(before + "_To be filled._\n" + after)
    fl = pd.read_csv(tables[0] / "results.csv")
    fl.loc[fl.training_run == "b", "policy_path"] = str(card_dir)
    write_table(fl, tables[0] / "results.csv")
    argv = [str(tables[0]), "--out", str(tmp_path / "r.md"), "--figures", str(tmp_path / "f"),
            "--model-card", str(card_dir)]
    for _ in range(2):  # idempotent
        assert report.main(argv) == 0
        text = card.read_text()
        assert text.startswith(before) and text.endswith(after) and "_To be filled._" not in text
        assert "Mean speed [m/s] per traffic level" in text and model_card.CARD_BEGIN not in text
        assert "Decision quality" in text and "| none |" in text  # one row per action mask


def _result(t, p, reason, *_):
    return evstats.TestResult(0, 0.0, 0.0, 2, 2, t, p, "episodes", reason)


def test_verdict_says_why_no_test_was_possible():
    few = _result(*evstats.welch([1.0], [2.0, 3.0]))
    flat = _result(*evstats.welch([2.0, 2.0, 2.0], [2.0, 2.0]))
    apart = evstats.welch([3.0, 3.0], [2.0, 2.0])
    assert math.isnan(few.p) and paper_claims.verdict(few) == "no test possible (too few samples)"
    assert math.isnan(flat.p) and paper_claims.verdict(flat) == "no test possible (no variance in either group)"
    assert (apart[1], apart[0], apart[2]) == (0.0, math.inf, evstats.NO_VARIANCE)
    regular = evstats.welch([1.0, 2.0, 3.0], [2.0, 3.0, 5.0])
    ref = stats.ttest_ind([1, 2, 3], [2, 3, 5], equal_var=False)
    assert regular[:2] == pytest.approx((ref.statistic, ref.pvalue)) and regular[2] == ""
    assert regular[4] == pytest.approx(ref.df)
    assert evstats.one_sample([2.0, 2.0], 2.0)[2] == evstats.NO_VARIANCE
    assert evstats.one_sample([3.0, 3.0], 2.0)[:2] == (math.inf, 0.0)
    assert math.isnan(evstats.one_sample([3.0], 2.0)[1])


def _episodes(group, runs, speeds, seeds=((90, 0), (90, 1), (90, 2)), kind="policy"):
    """One row per (run, seed): speeds[run index][seed index]."""
    return pd.DataFrame([{"group": group, "training_run": run, "agent_kind": kind, "n_vehicles": n, "seed": seed,
                          "mean_speed": speeds[i][j]} for i, run in enumerate(runs)
                         for j, (n, seed) in enumerate(seeds)])


def test_compare_groups_picks_the_unit_of_the_test():
    """The unit is a training run. Oracles: SciPy's own tests on the per-run means (Welch; one-sample against a
    rule-based agent; Student's pooled t with a sample of one, which is Crawford-Howell, against one run)."""
    many = _episodes("a", ["r1", "r2", "r3"], [[8.0, 9.0, 10.0], [8.5, 9.5, 9.0], [7.0, 8.0, 8.0]])
    other = _episodes("b", ["s1", "s2"], [[7.0, 7.5, 7.0], [6.0, 6.5, 7.5]])
    lc = _episodes("lc", ["-"], [[6.0, 7.0, 8.0]], kind="lc2013")
    single = _episodes("c", ["c1"], [[6.0, 7.0, 8.0]])
    xa, xb = [9.0, 9.0, 23 / 3], [43 / 6, 20 / 3]
    res = evstats.compare_groups(many, other)
    ref = stats.ttest_ind(xa, xb, equal_var=False)
    assert res.unit == "training runs" and (res.t, res.p) == pytest.approx((ref.statistic, ref.pvalue))
    lo, hi = res.ci(0.95)
    assert (lo, hi) == pytest.approx(tuple(ref.confidence_interval(0.95)))
    one = evstats.compare_groups(many, lc)
    ref1 = stats.ttest_1samp(xa, 7.0)
    assert one.unit == "training runs vs reference" and (one.size_a, one.size_b) == (3, 1)
    assert (one.t, one.p) == pytest.approx((ref1.statistic, ref1.pvalue))
    flipped = evstats.compare_groups(lc, many)
    assert flipped.t == pytest.approx(-one.t) and flipped.p == pytest.approx(one.p) and flipped.mean_a == 7.0
    ch = evstats.compare_groups(many, single)
    ref2 = stats.ttest_ind(xa, [7.0], equal_var=True)
    assert ch.unit == "training runs vs one run" and (ch.t, ch.p) == pytest.approx((ref2.statistic, ref2.pvalue))
    assert ch.p > one.p  # the single run's own variance counts
    elsewhere = lc.assign(seed=lc["seed"] + 100)  # no episode in common: nothing to test
    assert evstats.compare_groups(many, elsewhere).reason == evstats.TOO_FEW
    # a run lacking an episode (or with the metric unmeasured there): still over runs, on the shared episodes
    partial = many[~((many["training_run"] == "r3") & (many["seed"] == 2))]
    sub = evstats.compare_groups(partial, lc)
    shared = [np.mean(v[:2]) for v in ([8.0, 9.0], [8.5, 9.5], [7.0, 8.0])]
    ref3 = stats.ttest_1samp(shared, 6.5)
    assert sub.unit == "training runs vs reference" and sub.dropped == 2 + 1
    assert (sub.t, sub.p) == pytest.approx((ref3.statistic, ref3.pvalue)) and "left out" in sub.samples
    unmeasured = many.assign(mean_speed=many["mean_speed"].where(~((many["training_run"] == "r3")
                                                                   & (many["seed"] == 2))))
    assert evstats.compare_groups(unmeasured, lc).p == pytest.approx(sub.p)


def test_equivalence_verdict_needs_the_interval_inside_the_margin():
    m = paper_claims.EQUIVALENCE_MARGIN
    tight = evstats.TestResult(90, 6.30, 6.25, 10, 10, 0.5, 0.6, "training runs", "", 0.05, 18)
    wide = evstats.TestResult(90, 6.30, 6.00, 10, 10, 1.2, 0.25, "training runs", "", 0.25, 18)
    apart = evstats.TestResult(90, 6.30, 5.50, 10, 10, 4.0, 0.001, "training runs", "", 0.2, 18)
    lo, hi = tight.ci(0.90)
    assert -m < lo < hi < m and paper_claims.verdict(tight, similar=True).startswith("agrees (equivalent")
    assert paper_claims.verdict(wide, similar=True).startswith("not shown either way")
    assert paper_claims.verdict(apart, similar=True) == "disagrees (the first is faster)"
    assert paper_claims.verdict(apart) == "agrees"  # the same numbers for a better-than claim


def test_paired_test_pairs_episodes_by_seed():
    a = _episodes("a+mask", ["r"], [[8.0, 9.0, 10.5]])
    b = _episodes("a", ["r"], [[7.5, 9.0, 10.0]]).iloc[::-1]  # order must not matter
    res = evstats.paired_test(a, b)
    ref = stats.ttest_rel([8.0, 9.0, 10.5], [7.5, 9.0, 10.0])
    assert res.unit == "episode pairs" and res.size_a == 3
    assert (res.t, res.p) == pytest.approx((ref.statistic, ref.pvalue))
    same = evstats.paired_test(a, a)
    assert math.isnan(same.p) and same.reason == evstats.NO_VARIANCE


def test_tables_of_different_protocols_are_refused(tables, tmp_path, capsys):
    # a second Fast Lanes table with 20-decision episodes: one figure over both would mix them
    rng = np.random.default_rng(1)
    d = tmp_path / "fl_short"
    d.mkdir()
    rows = _rows("deepsets", "fast_lanes", ["s1"], 9.0, rng)
    for r in rows:
        r["episode_steps"] = 20
    write_table(pd.DataFrame(rows), d / "results.csv")
    proto = EvaluationProtocol(scenario="fast_lanes").reduced(vehicle_counts=(30, 60, 90), scenarios_per_count=4,
                                                              episode_steps=20)
    write_manifest(d, {"protocol": proto.to_dict()})
    with pytest.raises(ResultsError, match="different protocols for fast_lanes"):
        page.load_inputs([tables[0], d])
    # without manifests the protocol is read from the tables themselves
    with pytest.raises(ResultsError, match="different protocols"):
        page.load_inputs([tables[0] / "results.csv", d / "results.csv"])
    assert report.main([str(tables[0]), str(d), "--out", str(tmp_path / "r.md")]) == 2
    assert "report them separately" in capsys.readouterr().err
    page.load_inputs([tables[1], d])  # different scenarios: fine


def test_older_tables_load_and_say_not_measured(tables, tmp_path):
    old = pd.read_csv(tables[0] / "results.csv")
    later = ["action_mask", "sumo_refusals", "stopped_s", "stopped_at_lane_end_s", "mask_overrides"]
    old["lane_change_requests"], old["refused_lane_changes"] = 10, 4
    old.drop(columns=later).to_csv(tables[0] / "results.csv", index=False)
    inputs = page.load_inputs([tables[0]])
    t = inputs.table
    assert (t["action_mask"] == "none").all() and (t["mask_overrides"] == 0).all()
    assert (t["sumo_refusals"] == t["refused_lane_changes"]).all()  # gate off: every refusal was SUMO's
    assert t["stopped_s"].isna().all()
    text = page.build_report(inputs, tmp_path / "r.md", tmp_path / "f", "test")
    section = text[text.index("## Decision quality"):]
    row = next(ln for ln in section.splitlines() if ln.startswith("| fast_lanes | Deep Scene-Sets"))
    assert "| 40.0 % | 40.0 % | gate not applied | not measured | not measured |" in row


def test_decision_quality_and_the_mask_comparison(tmp_path):
    rng = np.random.default_rng(2)
    plain = _rows("deep_scene_sets", "fast_lanes", ["a"], 9.0, rng)
    masked = _rows("deep_scene_sets", "fast_lanes", ["a"], 9.2, rng, mask="gate")
    for r in plain:
        r.update(lane_change_requests=10, refused_lane_changes=7, sumo_refusals=7, stopped_s=12.0,
                 stopped_at_lane_end_s=8.0, lane_changes=3)
    for i, r in enumerate(masked):
        r.update(lane_change_requests=5, refused_lane_changes=i % 2, sumo_refusals=i % 2, stopped_s=4.0,
                 stopped_at_lane_end_s=float(i % 3), lane_changes=4, mask_overrides=6)
    d = tmp_path / "t"
    d.mkdir()
    write_table(pd.DataFrame(plain + masked), d / "results.csv")
    inputs = page.load_inputs([d])
    assert set(inputs.table["group"]) == {"deep_scene_sets", "deep_scene_sets+gate"}  # one curve per mask
    dq = evstats.decision_quality(inputs.table).set_index("group")
    n_masked = len(masked)
    assert dq.loc["deep_scene_sets+gate", "refused_share"] == pytest.approx(
        sum(i % 2 for i in range(n_masked)) / (5 * n_masked))
    km = sum(r["mean_speed"] * r["duration_s"] for r in masked) / 1000
    assert dq.loc["deep_scene_sets+gate", "changes_per_km"] == pytest.approx(4 * n_masked / km)
    assert dq.loc["deep_scene_sets", "stopped_at_lane_end_s"] == 8.0
    text = page.build_report(inputs, tmp_path / "r.md", tmp_path / "f", "test")
    comp = text[text.index("Action mask against the paper's plain argmax"):]
    # the same seeds on both sides: paired episode by episode (rows are in the same (n, seed) order)
    assert [(m["n_vehicles"], m["seed"]) for m in masked] == [(q["n_vehicles"], q["seed"]) for q in plain]
    p = stats.ttest_rel([m["mean_speed"] for m in masked], [q["mean_speed"] for q in plain]).pvalue
    assert f"| {len(masked)} episode pairs on the same seeds (paired t) | {page.fmt_p(p)} |" in comp
    assert "refused <= 10 %: met" in comp
    assert "stopped at lane ends <= 2 s: met" in comp  # mean of 0, 1, 2 s
    # both curves in the overview's speed table, each under its own label
    assert "| n | Deep Scene-Sets (shared last layer) | Deep Scene-Sets (shared last layer) + gate mask |" in text


@pytest.mark.parametrize("page_path, must_read", [
    ("docs/results.md", {"docs/results/paper_experiment/baselines/fast_lanes"}),
    ("docs/results/shipped_policies.md", {"docs/results/fast_lanes", "docs/results/highway"})])
def test_the_committed_page_is_what_the_committed_tables_give(page_path, must_read, tmp_path, monkeypatch):
    """Each committed results page, rebuilt from the committed tables (and --section / --intro pages) its
    "Generated by" line names, as docs/results/run.sh does, has the same lines; the shipped cards'
    evaluation sections are their policy's part of the shipped policies' page."""
    import re
    import shlex
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    committed = (root / page_path).read_text()
    words = shlex.split(re.search(r"Generated by `scene-decider report (.*?)`", committed).group(1))
    tables, sections, cards, i = [], [], [], 0
    options = {"--title": "Results", "--intro": "", "--figures": "docs/figures"}
    while i < len(words):
        if words[i] in ("--out", "--figures", "--model-card", "--section", "--title", "--intro"):
            if words[i] == "--section":
                sections.append((words[i + 1], (root / words[i + 1]).read_text()))
            elif words[i] == "--model-card":
                cards.append(words[i + 1])
            elif words[i] == "--intro":
                options["--intro"] = (root / words[i + 1]).read_text()
            elif words[i] in ("--title", "--figures"):
                options[words[i]] = words[i + 1]
            i += 2
        else:
            tables.append(words[i])
            i += 1
    inputs = page.load_inputs(tables)
    assert must_read <= {src for src, _, _ in inputs.sources}
    out = tmp_path / page_path
    text = page.build_report(inputs, out, tmp_path / options["--figures"], "test", sections,
                             options["--title"], options["--intro"])
    body = lambda t: [ln for ln in t.splitlines() if not ln.startswith("Generated by")]  # noqa: E731
    assert body(text) == body(committed)
    for policy_dir in cards:
        card = (root / policy_dir / "MODEL_CARD.md").read_text()
        lines = model_card.model_card_summary(inputs, policy_dir, "test",
                                              os.path.relpath(root / page_path, root / policy_dir))
        for line in lines[3:-1]:  # after the marker and the "Generated by" line
            assert line in card.splitlines()
    if page_path == "docs/results/shipped_policies.md":
        assert cards == ["scene_decider/policies/deepscene_q_fast_lanes", "scene_decider/policies/graph_q_highway"]


def test_a_directory_without_a_table_stands_for_every_table_below_it(tables, tmp_path, capsys):
    """`report DIR` where DIR holds results directories (an experiment's stash) reads each of them."""
    import shutil

    stash = tmp_path / "stash"
    for t in tables:
        shutil.copytree(t, stash / "experiment" / t.name)
    direct, via_dir = page.load_inputs([str(t) for t in tables]), page.load_inputs([str(stash)])
    assert [src for src, _, _ in via_dir.sources] == [str(stash / "experiment" / t.name) for t in tables]
    pd.testing.assert_frame_equal(direct.table, via_dir.table)
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    assert report.main([str(tmp_path / "empty"), "--out", str(tmp_path / "r.md"),
                        "--figures", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert "empty: no results.csv in it or in any directory below it" in err and len(err.splitlines()) == 1


def test_report_title_and_intro(tables, tmp_path, capsys):
    intro = tmp_path / "intro.md"
    intro.write_text("What this page holds.\n")
    out = tmp_path / "page.md"
    assert report.main([str(t) for t in tables] + ["--out", str(out), "--figures", str(tmp_path / "f"),
                                                   "--title", "Results: the shipped policies",
                                                   "--intro", str(intro)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "# Results: the shipped policies"
    assert lines[2].startswith("Generated by `scene-decider report ") and lines[4] == "What this page holds."
    assert report.main([str(t) for t in tables] + ["--out", str(out), "--figures", str(tmp_path / "f"),
                                                   "--intro", str(tmp_path / "absent.md")]) == 2
    err = capsys.readouterr().err
    assert "--intro" in err and "absent.md" in err and len(err.strip().splitlines()) == 1


def test_report_section_option_includes_the_page_and_names_a_missing_one(tmp_path, capsys):
    """--section appends a generated page verbatim (before "Not evaluated"); an unreadable one is a
    one-line error naming it (exit 2), and nothing is written."""
    from pathlib import Path

    from scene_decider.evaluation import report

    root = Path(__file__).resolve().parents[1]
    section = tmp_path / "curves.md"
    section.write_text("## Learning curves\n\n| step | speed |\n|---|---|\n| 50,000 | 7.5 |\n")
    out = tmp_path / "r.md"
    args = [str(root / "docs/results/highway"), "--out", str(out), "--figures", str(tmp_path / "f")]
    assert report.main(args + ["--section", str(section)]) == 0
    text = out.read_text()
    assert "| 50,000 | 7.5 |" in text and text.index("## Learning curves") < text.index("## Not evaluated")
    out.unlink()
    assert report.main(args + ["--section", str(tmp_path / "missing.md")]) == 2
    assert "missing.md" in capsys.readouterr().err and not out.exists()


def test_a_validation_table_is_not_mixed_with_evaluation_tables(tables, tmp_path):
    """Same traffic levels, scenarios and episode length, but the validation seeds: another protocol,
    named as such (with and without a manifest)."""
    from scene_decider.evaluation.protocol import VALIDATION_SEED_BASE

    rng = np.random.default_rng(2)
    d = tmp_path / "fl_validation"
    d.mkdir()
    rows = _rows("deepsets", "fast_lanes", ["v1"], 9.0, rng)
    for r in rows:
        r["seed"] = scenario_seed(r["n_vehicles"], r["scenario_index"], VALIDATION_SEED_BASE)
    write_table(pd.DataFrame(rows), d / "results.csv")
    proto = EvaluationProtocol("fast_lanes", (30, 60, 90), 4, 10, seed_base=VALIDATION_SEED_BASE)
    write_manifest(d, {"protocol": proto.to_dict()})
    for inputs in ([tables[0], d], [tables[0] / "results.csv", d / "results.csv"]):
        with pytest.raises(ResultsError, match="not the evaluation seeds"):
            page.load_inputs(inputs)


def test_compute_line_counts_each_training_run_once_and_stacked_seeds_as_shared_time(tables):
    """The page's total compute: distinct training runs (a run evaluated in two tables counts once),
    their wall time and its process-time share when K seeds trained stacked in one process."""
    inputs = page.load_inputs(tables)
    run = {"agent_kind": "policy"}
    m1 = {"wall_s": 1800.0, "agents": [
        {**run, "training_run": "a", "training": {"wall_s": 3600.0, "seeds_in_process": 4, "weights_sha256": "x"}},
        {**run, "training_run": "b", "training": {"wall_s": 3600.0, "seeds_in_process": 4, "weights_sha256": "y"}},
        {"agent_kind": "lc2013", "training_run": "-", "training": {}}]}
    m2 = {"wall_s": 1800.0, "agents": [  # run a again, and a run of an older policy without seeds_in_process
        {**run, "training_run": "a", "training": {"wall_s": 3600.0, "seeds_in_process": 4, "weights_sha256": "x"}},
        {**run, "training_run": "c", "training": {"wall_s": 1800.0, "weights_sha256": "z"}}]}
    # the kept episodes' own time: 1,800 s + 900 s; the manifests' wall time (every call, recomputed
    # episodes included) is larger
    d1, d2 = pd.DataFrame({"wall_s": [900.0, 900.0]}), pd.DataFrame({"wall_s": [900.0, None]})
    fake = page.ReportInputs(inputs.table, [("t1", m1, d1), ("t2", m2, d2)])
    assert page.compute_line(fake) == ("Compute behind this page: 3 training run(s), 2.50 h of training wall time "
                                       "(1.00 h of process time: runs trained stacked in one process share it), "
                                       "1.00 h of evaluation wall time over 2 table(s) (0.75 h of episode time "
                                       "in the kept episodes).")
    text = page.build_report(inputs, tables[0].parent / "r.md", tables[0].parent / "f", "test")
    assert "Compute behind this page: 1 training run(s)" in text


def test_rows_copied_from_another_table_do_not_claim_its_wall_time(tables, tmp_path):
    """A table of rows copied from a bigger evaluation (manifest derived_from) keeps that run's manifest;
    its wall time is not this table's: the budget row says so and the compute line counts the rows' own
    episode time."""
    import json

    manifest = json.loads((tables[0] / "manifest.json").read_text())
    manifest.update(derived_from="docs/results/fast_lanes (the rows of lc2013 only)", wall_s=9999.0)
    (tables[0] / "manifest.json").write_text(json.dumps(manifest))
    inputs = page.load_inputs(tables)
    text = page.build_report(inputs, tmp_path / "r.md", tmp_path / "f", "test")
    row = next(ln for ln in text.splitlines() if ln.startswith(f"| `{tables[0]}`"))
    assert "| - (rows copied) |" in row and "rows copied from docs/results/fast_lanes" in row
    df = pd.read_csv(tables[0] / "results.csv")
    want = (df["wall_s"].sum() + 12.0) / 3600  # the copied rows' episodes + the other table's manifest
    assert f"{want:.2f} h of evaluation wall time over 2 table(s) (a table of rows copied" in text


@pytest.mark.parametrize("masks", [(), ("gate+lane_end",), ("gate",), ("none",), ("none", "gate+lane_end"),
                                   ("none", "gate"), ("gate", "gate+lane_end"), ("none", "gate", "gate+lane_end")])
def test_suggested_full_protocol_command_evaluates_the_same_masks(masks):
    """The reduced-protocol note's command, run through evaluate's own parser and mask expansion
    (call by call), gives each policy exactly the masks of the reduced table, on the full protocol."""
    import shlex

    from scene_decider.evaluation.cli import build_parser, with_masks
    from scene_decider.evaluation.runner import AgentSpec

    cmd = page.full_protocol_command("fast_lanes", ["deep_scene_sets=p/pol", "lc2013"], "results/x", masks)
    got = set()
    for call in cmd.split(" && "):
        argv = shlex.split(call)
        assert argv[:2] == ["scene-decider", "evaluate"], call
        args = build_parser().parse_args(argv[2:])
        assert args.out == "results/x" and args.agents == ["deep_scene_sets=p/pol", "lc2013"]
        assert args.n is None and args.scenarios is None and not (args.quick or args.validation)  # full protocol
        policy = AgentSpec("policy", path="p/pol", group="deep_scene_sets")
        got |= {a.mask for a in with_masks([policy], args.mask)}
    assert got == (set(masks) or {"gate+lane_end"}), cmd
