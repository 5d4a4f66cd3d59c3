"""SceneSynchronizer policies without ROS: "exact" (all four stamps match) and "latest_map"."""
import pytest
from builtin_interfaces.msg import Time
from scene_decider_msgs.msg import EgoState, LaneArray, TrafficSignArray, VehicleArray

from scene_decider.nodes.sync import POLICIES, SceneSynchronizer

TYPES = {"vehicles": VehicleArray, "lanes": LaneArray, "signs": TrafficSignArray, "ego": EgoState}
MS = 1_000_000


def msg(topic, stamp_ms):
    m = TYPES[topic]()
    m.header.stamp = Time(sec=stamp_ms // 1000, nanosec=(stamp_ms % 1000) * MS)
    m.header.frame_id = "road"
    return m


def test_defaults_are_the_exact_policy_and_bad_options_are_refused():
    s = SceneSynchronizer(tolerance_ns=10 * MS, queue_size=4)
    assert s.policy == "exact" and POLICIES == ("exact", "latest_map")
    with pytest.raises(ValueError, match="sync policy"):
        SceneSynchronizer(policy="newest")
    with pytest.raises(ValueError, match="map_max_age_ns"):
        SceneSynchronizer(policy="latest_map", map_max_age_ns=0)


def test_exact_policy_needs_all_four_stamps_within_tolerance():
    s = SceneSynchronizer(tolerance_ns=10 * MS)
    for t in ("lanes", "signs"):
        assert s.add(t, msg(t, 980), 0) is None  # map stamped 20 ms before the objects
    assert s.add("vehicles", msg("vehicles", 1000), 1) is None
    assert s.add("ego", msg("ego", 1000), 2) is None  # the wall: never a scene
    assert s.add("lanes", msg("lanes", 1005), 3) is None
    m = s.add("signs", msg("signs", 995), 4)
    assert m is not None and m.stamp_ns == 1000 * MS and m.ages_ns == {
        "vehicles": 0, "lanes": -5 * MS, "signs": 5 * MS, "ego": 0}
    assert all(len(q) == 0 for q in s.queues.values())  # matched and older messages dropped


def test_latest_map_uses_the_newest_map_message_within_the_max_age():
    s = SceneSynchronizer(tolerance_ns=10 * MS, policy="latest_map", map_max_age_ns=1000 * MS)
    assert s.add("lanes", msg("lanes", 0), 0) is None
    assert s.add("signs", msg("signs", 0), 0) is None
    assert s.add("lanes", msg("lanes", 500), 0) is None
    assert s.add("vehicles", msg("vehicles", 980), 1) is None  # ego missing
    m = s.add("ego", msg("ego", 985), 2)
    assert m is not None and m.stamp_ns == 980 * MS and m.completed_ns == 2
    assert m.messages.lanes.header.stamp.nanosec == 500 * MS  # the newest lanes
    assert m.ages_ns == {"vehicles": 0, "lanes": 480 * MS, "signs": 980 * MS, "ego": -5 * MS}
    # map messages serve the next scene too (not consumed); the scene topics are
    assert s.add("vehicles", msg("vehicles", 1000), 3) is None
    m = s.add("ego", msg("ego", 1000), 4)
    assert m is not None and m.stamp_ns == 1000 * MS and not m.reordered
    # signs stamped 0 are now older than 1 s for a scene at 1100 ms: no scene until new signs arrive
    assert s.add("vehicles", msg("vehicles", 1100), 5) is None
    assert s.add("ego", msg("ego", 1100), 6) is None
    m = s.add("signs", msg("signs", 1050), 7)  # the late map message completes the waiting scene
    assert m is not None and m.stamp_ns == 1100 * MS and m.ages_ns["signs"] == 50 * MS


def test_latest_map_ignores_map_messages_stamped_after_the_scene():
    s = SceneSynchronizer(tolerance_ns=10 * MS, policy="latest_map")
    for t in ("lanes", "signs"):
        s.add(t, msg(t, 2000), 0)
    s.add("vehicles", msg("vehicles", 1000), 0)
    assert s.add("ego", msg("ego", 1000), 0) is None  # map from the future of this scene
    s.add("lanes", msg("lanes", 1008), 0)
    assert s.add("signs", msg("signs", 900), 0) is not None  # within tolerance after, and 100 ms old


def test_latest_map_vehicles_and_ego_must_match_and_the_newest_scene_wins():
    s = SceneSynchronizer(tolerance_ns=10 * MS, policy="latest_map")
    s.add("vehicles", msg("vehicles", 1000), 0)
    s.add("ego", msg("ego", 1020), 0)  # 20 ms apart: not one scene
    s.add("lanes", msg("lanes", 900), 0)
    assert s.add("signs", msg("signs", 900), 0) is None
    s.add("vehicles", msg("vehicles", 1200), 0)
    s.add("vehicles", msg("vehicles", 1400), 0)
    s.add("ego", msg("ego", 1200), 0)
    m = s.add("ego", msg("ego", 1400), 0)  # completes 1400 (1200 formed a set at the previous add)
    assert m is not None and m.stamp_ns == 1400 * MS and m.previous_ns == 1200 * MS
    assert [st for st, _ in s.queues["vehicles"]] == []
    # an older scene that completes afterwards is returned, flagged reordered
    s.add("vehicles", msg("vehicles", 1300), 0)
    m = s.add("ego", msg("ego", 1300), 0)
    assert m is not None and m.reordered and s.last_stamp_ns == 1400 * MS


def test_latest_map_does_not_report_quiet_map_topics_as_missing():
    s = SceneSynchronizer(policy="latest_map")
    assert s.missing_since(None) == ["vehicles", "lanes", "signs", "ego"]
    for t in ("lanes", "signs"):
        s.add(t, msg(t, 0), 1)
    for t in ("vehicles", "ego"):
        s.add(t, msg(t, 10), 5)
    assert s.missing_since(3) == []
    assert s.missing_since(5) == ["vehicles", "ego"]
    exact = SceneSynchronizer()
    for t in ("lanes", "signs"):
        exact.add(t, msg(t, 0), 1)
    assert exact.missing_since(3) == ["vehicles", "lanes", "signs", "ego"]


def test_map_qos_is_latched_and_only_map_topics_use_it_under_latest_map():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data

    from scene_decider.nodes.qos import MAP_PUB_QOS, MAP_SUB_QOS, input_sub_qos

    for q in (MAP_PUB_QOS, MAP_SUB_QOS):
        assert q.durability == DurabilityPolicy.TRANSIENT_LOCAL and q.reliability == ReliabilityPolicy.RELIABLE
        assert q.depth == 1
    assert input_sub_qos("lanes", "latest_map") is MAP_SUB_QOS
    assert input_sub_qos("signs", "latest_map") is MAP_SUB_QOS
    assert input_sub_qos("vehicles", "latest_map") is qos_profile_sensor_data
    assert all(input_sub_qos(t, "exact") is qos_profile_sensor_data for t in ("vehicles", "lanes", "signs", "ego"))
    with pytest.raises(ValueError, match="sync_policy"):
        input_sub_qos("lanes", "bogus")


class _ExactOracle:
    """The synchronizer as it was before the policies (commit b90a98e), kept verbatim as the oracle."""

    def __init__(self, tolerance_ns: int = 0, queue_size: int = 8) -> None:
        from collections import deque

        self.tolerance_ns = int(tolerance_ns)
        self.queues = {t: deque(maxlen=queue_size) for t in TYPES}
        self.last_stamp_ns = None

    def add(self, topic, msg, receive_ns):
        from scene_decider.nodes.convert import stamp_to_ns

        stamp = stamp_to_ns(msg.header.stamp)
        self.queues[topic].append((stamp, msg))
        chosen = {topic: (stamp, msg)}
        for other in TYPES:
            if other == topic:
                continue
            best = None
            for item in self.queues[other]:
                d = abs(item[0] - stamp)
                if d <= self.tolerance_ns and (best is None or d < abs(best[0] - stamp)):
                    best = item
            if best is None:
                return None
            chosen[other] = best
        for t, (s, _) in chosen.items():
            q = self.queues[t]
            keep = [item for item in q if item[0] > s]
            q.clear()
            q.extend(keep)
        set_stamp = chosen["vehicles"][0]
        previous = self.last_stamp_ns
        reordered = previous is not None and set_stamp <= previous
        if not reordered:
            self.last_stamp_ns = set_stamp
        return (set_stamp, reordered, previous, tuple(id(chosen[t][1]) for t in TYPES))


def test_exact_policy_is_the_old_synchronizer():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    events = st.lists(st.tuples(st.sampled_from(sorted(TYPES)), st.integers(0, 40)), max_size=60)

    @settings(max_examples=300, deadline=None)
    @given(events, st.sampled_from([0, 5, 12]), st.integers(1, 4))
    def check(evs, tol_ms, queue_size):
        new, old = SceneSynchronizer(tol_ms * MS, queue_size), _ExactOracle(tol_ms * MS, queue_size)
        for i, (topic, stamp_ms) in enumerate(evs):
            m = msg(topic, stamp_ms * 10)
            got, want = new.add(topic, m, i), old.add(topic, m, i)
            if want is None:
                assert got is None
            else:
                assert got is not None and (got.stamp_ns, got.reordered, got.previous_ns) == want[:3]
                assert tuple(id(x) for x in got.messages) == want[3] and got.completed_ns == i

    check()
