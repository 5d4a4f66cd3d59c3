"""docs/results/fast_lane_probe.py (the evidence for the fast-lane-share disagreement) measures what it says.

Its agents are scripted or wrap the shipped policy; the pure parts are checked on hand-built scenes
(which lane counts as an open fast lane, where the fast-lane bonus goes), and one short SUMO episode
per kind of agent checks the probe's rows: the open-fast-lane share is a share, and an agent that is
on a fast lane must have seen one open.
"""
import importlib.util
import sys
from pathlib import Path

import pytest

from scene_decider.scene import EgoState, Lane, Scene

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("fast_lane_probe", REPO / "docs/results/fast_lane_probe.py")
probe = importlib.util.module_from_spec(_spec)
sys.modules["fast_lane_probe"] = probe  # its dataclass looks its module up there
_spec.loader.exec_module(probe)

BASE = 3  # Fast Lanes: three ring lanes, the fast lanes are index 3


def scene(ego_lane: int, fast: Lane | None) -> Scene:
    lanes = tuple(Lane(i, True) for i in range(BASE)) + ((fast,) if fast is not None else ())
    return Scene(10.0, EgoState(100.0, ego_lane, 10.0, 13.0), lanes=lanes)


class ConstantQ:
    ego_lane_changes = "agent"

    def reset(self, seed=None):
        pass

    def act(self, scene, info):
        return 0

    def q_values(self, scene):
        return (1.0, 0.5, 0.2)


def test_open_fast_lane_counts_only_a_passable_lane_above_the_ring():
    counter = probe.OpenFastLaneCounter(ConstantQ(), BASE)
    counter.act(scene(2, None), {})  # no fast lane
    counter.act(scene(2, Lane(3, False, distance_to_start=80.0)), {})  # announced, not begun
    counter.q_values(scene(0, Lane(3, True)))  # open, two lanes away: still open at the ego's position
    counter.q_values(scene(3, Lane(3, True, distance_to_end=40.0)))  # on it
    assert (counter.decisions, counter.open) == (4, 2)
    counter.reset(1)
    assert (counter.decisions, counter.open) == (0, 0)


def test_fast_lane_bonus_goes_to_left_into_an_open_fast_lane_and_to_keep_on_one():
    pref = probe.FastLanePreference(ConstantQ(), BASE, 2.0)
    assert pref.q_values(scene(2, Lane(3, True))) == [1.0, 2.5, 0.2]  # left is an open fast lane
    assert pref.act(scene(2, Lane(3, True)), {}) == 1
    assert pref.q_values(scene(2, Lane(3, False, distance_to_start=50.0))) == [1.0, 0.5, 0.2]  # not open yet
    assert pref.q_values(scene(1, Lane(3, True))) == [1.0, 0.5, 0.2]  # left of lane 1 is a ring lane
    assert pref.q_values(scene(3, Lane(3, True))) == [3.0, 0.5, 0.2]  # on it: stay
    assert probe.FastLanePreference(ConstantQ(), BASE, 0.0).q_values(scene(2, Lane(3, True))) == [1.0, 0.5, 0.2]


@pytest.mark.parametrize("text", ["fast_pref:x", "fast_pref:1,-5", "fast_pref:nan", "keep_left:", "keep_left:inf",
                                  "lc2013x", "policy+gate"])
def test_malformed_agents_are_refused(text):
    with pytest.raises(ValueError, match="agent"):
        probe.parse_agent(text, probe.POLICY)


@pytest.mark.parametrize("text", ["keep_left:50", "fast_pref:1,50", "lc2013"])
def test_probe_episode_rows(text):
    row = probe.run_probe_episode(text, str(REPO / probe.POLICY), 60, 0, 25)
    assert row["probe_agent"] == text and row["steps"] == 25
    assert 0.0 <= row["fast_lane_open"] <= 1.0
    assert 0.0 <= row["fast_lane_share"] <= 1.0
    if row["fast_lane_share"] > 0:  # the ego starts on a ring lane: it changed into an open fast lane
        assert row["fast_lane_open"] > 0 and row["lane_changes"] > 0
