"""SceneSynchronizer policies without ROS: "exact" (all four stamps within the tolerance) and "latest_map"; reset, restarts
and why no set forms."""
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


def _consume(oracle, chosen: dict) -> tuple:
    """Both oracles' bookkeeping after a match: drop the matched and older messages of every topic, then
    (set stamp, reordered, previous stamp), the previous stamp advancing only for a set that is not reordered."""
    for t, (stamp, _) in chosen.items():
        q = oracle.queues[t]
        keep = [item for item in q if item[0] > stamp]
        q.clear()
        q.extend(keep)
    set_stamp = chosen["vehicles"][0]
    previous = oracle.last_stamp_ns
    reordered = previous is not None and set_stamp <= previous
    if not reordered:
        oracle.last_stamp_ns = set_stamp
    return set_stamp, reordered, previous


class _ExactOracle:
    """The synchronizer as it was before the policies (commit b90a98e), kept as the oracle (its matching verbatim;
    the bookkeeping after a match, :func:`_consume`, shared with the brute-force oracle).

    It matched through the pivot: every other topic's closest message within the tolerance of the
    pivot, so the four stamps could lie up to 2 x tolerance apart.
    """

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
        set_stamp, reordered, previous = _consume(self, chosen)
        spread = max(s for s, _ in chosen.values()) - min(s for s, _ in chosen.values())
        return (set_stamp, reordered, previous, tuple(id(chosen[t][1]) for t in TYPES), spread)


class _BruteForceExact:
    """What docs/ros.md promises for sync_policy exact, by brute force: of all sets of the pivot and one
    queued message per other topic whose four stamps lie within the tolerance (max - min), the one with
    the smallest sum of |stamp - pivot| (ties: the first in queue order); matched and older messages dropped."""

    def __init__(self, tolerance_ns: int, queue_size: int) -> None:
        from collections import deque
        from itertools import product

        self.product = product
        self.tolerance_ns = tolerance_ns
        self.queues = {t: deque(maxlen=queue_size) for t in TYPES}
        self.last_stamp_ns = None

    def add(self, topic, msg, receive_ns):
        from scene_decider.nodes.convert import stamp_to_ns
        from scene_decider.nodes.input_topics import INPUT_TOPICS

        p = stamp_to_ns(msg.header.stamp)
        self.queues[topic].append((p, msg))
        others = [t for t in INPUT_TOPICS if t != topic]
        best = best_cost = None
        for combo in self.product(*(list(self.queues[t]) for t in others)):
            stamps = [p] + [c[0] for c in combo]
            if max(stamps) - min(stamps) > self.tolerance_ns:
                continue
            cost = sum(abs(c[0] - p) for c in combo)
            if best_cost is None or cost < best_cost:
                best, best_cost = combo, cost
        if best is None:
            return None
        chosen = {topic: (p, msg), **dict(zip(others, best))}
        set_stamp, reordered, previous = _consume(self, chosen)
        return (set_stamp, reordered, previous, tuple(id(chosen[t][1]) for t in TYPES))


def test_exact_policy_bounds_the_spread_of_all_four_stamps():
    """The review's case: vehicles 0.990, lanes 1.010, ego and signs 1.000 with tolerance 0.01 are 20 ms apart:
    no set (the pivot-based matching formed one); a lanes message that fits completes it."""
    s = SceneSynchronizer(tolerance_ns=10 * MS)
    assert s.add("vehicles", msg("vehicles", 990), 0) is None
    assert s.add("lanes", msg("lanes", 1010), 1) is None
    assert s.add("signs", msg("signs", 1000), 2) is None
    assert s.add("ego", msg("ego", 1000), 3) is None  # each within 10 ms of the pivot, but 20 ms apart
    old = _ExactOracle(10 * MS)  # the old, pivot-based synchronizer formed this set
    for i, (t, st) in enumerate((("vehicles", 990), ("lanes", 1010), ("signs", 1000))):
        assert old.add(t, msg(t, st), i) is None
    assert old.add("ego", msg("ego", 1000), 3)[4] == 20 * MS
    m = s.add("lanes", msg("lanes", 995), 4)
    assert m is not None and m.stamp_ns == 990 * MS and max(m.ages_ns.values()) - min(m.ages_ns.values()) <= 10 * MS
    assert m.ages_ns == {"vehicles": 0, "lanes": -5 * MS, "signs": -10 * MS, "ego": -10 * MS}


def test_exact_policy_takes_a_set_that_fits_when_the_closest_messages_do_not():
    s = SceneSynchronizer(tolerance_ns=10 * MS)
    s.add("lanes", msg("lanes", 992), 0)  # closest to the pivot 1000, but 18 ms from ego
    s.add("lanes", msg("lanes", 1009), 1)
    s.add("ego", msg("ego", 1010), 2)
    s.add("signs", msg("signs", 1005), 3)
    m = s.add("vehicles", msg("vehicles", 1000), 4)
    assert m is not None and m.messages.lanes.header.stamp.nanosec == 9 * MS
    assert m.ages_ns == {"vehicles": 0, "lanes": -9 * MS, "signs": -5 * MS, "ego": -10 * MS}
    assert all(len(q) == 0 for q in s.queues.values())


def test_identical_stamps_as_the_sumo_bridge_sends_them_match_as_before():
    """The bridge stamps all four messages of a scene identically: every scene forms, in any arrival order."""
    s, old = SceneSynchronizer(tolerance_ns=10 * MS), _ExactOracle(10 * MS)
    orders = [("vehicles", "lanes", "signs", "ego"), ("ego", "signs", "lanes", "vehicles"), ("lanes", "ego", "vehicles", "signs")]
    for k in range(30):
        stamp, results = 500 * k, []
        for i, t in enumerate(orders[k % 3]):
            m = msg(t, stamp)
            results.append((s.add(t, m, i), old.add(t, m, i)))
        (got, want) = results[-1]
        assert got is not None and (got.stamp_ns, got.reordered) == want[:2] == (stamp * MS, False)
        assert all(g is None and w is None for g, w in results[:-1])


def test_exact_policy_is_the_documented_rule_and_the_old_synchronizer_where_that_fitted():
    """Random arrivals: the synchronizer gives exactly the brute-force sets of the documented rule, every set
    within the tolerance; and, as long as every set of the old (pivot-based) synchronizer fitted, the same sets."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    events = st.lists(st.tuples(st.sampled_from(sorted(TYPES)), st.integers(0, 40)), max_size=60)

    @settings(max_examples=400, deadline=None)
    @given(events, st.sampled_from([0, 5, 12, 25]), st.integers(1, 4))
    def check(evs, tol_ms, queue_size):
        new = SceneSynchronizer(tol_ms * MS, queue_size)
        brute, old = _BruteForceExact(tol_ms * MS, queue_size), _ExactOracle(tol_ms * MS, queue_size)
        same_as_old = True
        for i, (topic, stamp_ms) in enumerate(evs):
            m = msg(topic, stamp_ms * 5)
            got, want = new.add(topic, m, i), brute.add(topic, m, i)
            if want is None:
                assert got is None
            else:
                assert got is not None and (got.stamp_ns, got.reordered, got.previous_ns) == want[:3]
                assert tuple(id(x) for x in got.messages) == want[3] and got.completed_ns == i
                assert max(got.ages_ns.values()) - min(got.ages_ns.values()) <= tol_ms * MS
            if same_as_old:
                was = old.add(topic, m, i)
                if was is not None and was[4] > tol_ms * MS:
                    same_as_old = False  # the old one matched across more than the tolerance: histories part
                elif was is None:
                    assert got is None
                else:
                    assert got is not None and (got.stamp_ns, got.reordered, got.previous_ns) == was[:3]
                    assert tuple(id(x) for x in got.messages) == was[3]

    check()


def _scene(s: SceneSynchronizer, stamp_ms: int, receive_ms: int, topics=tuple(TYPES)):
    out = None
    for t in topics:
        out = s.add(t, msg(t, stamp_ms), receive_ms * MS)
    return out


def test_reset_forgets_the_previous_stamp_and_every_queued_message():
    s = SceneSynchronizer(tolerance_ns=10 * MS)
    assert not _scene(s, 5000, 5000).reordered
    assert _scene(s, 4000, 5100).reordered  # older than the previous set
    _scene(s, 3000, 5200, topics=("vehicles", "lanes", "signs"))  # queued, no ego yet
    s.reset()
    assert s.last_stamp_ns is None and all(len(q) == 0 for q in s.queues.values())
    assert s.missing_since(None) == list(TYPES)  # nothing received since the reset
    assert s.add("ego", msg("ego", 3000), 5300 * MS) is None  # the vehicles etc. queued before the reset are gone
    m = _scene(s, 3500, 5400)
    assert m is not None and not m.reordered and m.previous_ns is None and not m.restarted


def test_a_jump_back_of_stamps_and_clock_is_a_restart_and_only_later_sets_count():
    s = SceneSynchronizer(tolerance_ns=10 * MS, restart_jump_ns=1000 * MS)
    assert SceneSynchronizer().restart_jump_ns == 0  # off unless asked for (the gate's default)
    for k in range(3):
        assert not _scene(s, 500_000 + 100 * k, 500_000 + 100 * k).reordered
    # a late set (receive clock running on) is reordered, however old: never a restart
    m = _scene(s, 400_000, 500_300)
    assert m.reordered and not m.restarted
    # stamps back, but the clock only 0.5 s back: reordered, not a restart
    m = _scene(s, 10_000, 499_800)
    assert m.reordered and not m.restarted
    # leftovers of the old timeline: newer-stamped messages still queued
    s.add("vehicles", msg("vehicles", 500_300), 499_900 * MS)
    s.add("lanes", msg("lanes", 500_300), 499_900 * MS)
    # the simulation restarted: stamps and clock both 490 s back
    m = _scene(s, 10_000, 10_000)
    assert m.reordered and m.restarted and m.previous_ns == 500_200 * MS and s.restarts == 1
    assert all(len(q) == 0 for q in s.queues.values())  # the leftovers are gone with the rest
    assert s.last_stamp_ns == 10_000 * MS
    assert s.missing_since(10_000 * MS) == list(TYPES)  # receive times on the new clock
    # a set of the old timeline's leftovers would need messages received before the restart: none forms
    assert s.add("signs", msg("signs", 500_300), 10_050 * MS) is None
    assert s.add("ego", msg("ego", 500_300), 10_050 * MS) is None
    # not newer than the restarting set: still reordered
    assert _scene(s, 9_990, 10_060).reordered
    m = _scene(s, 10_100, 10_100)
    assert not m.reordered and not m.restarted and m.previous_ns == 10_000 * MS
    with pytest.raises(ValueError, match="restart_jump_ns"):
        SceneSynchronizer(restart_jump_ns=-1)


def test_a_restart_under_latest_map_drops_the_old_map_too():
    s = SceneSynchronizer(tolerance_ns=10 * MS, policy="latest_map", map_max_age_ns=60_000 * MS, restart_jump_ns=1000 * MS)
    for t in ("lanes", "signs"):
        s.add(t, msg(t, 499_000), 499_000 * MS)
    assert not _scene(s, 500_000, 500_000, topics=("vehicles", "ego")).reordered
    for t in ("lanes", "signs"):
        s.add(t, msg(t, 9_000), 9_000 * MS)  # the restarted simulation's map
    m = _scene(s, 10_000, 10_000, topics=("vehicles", "ego"))
    assert m.restarted and m.messages.lanes.header.stamp.sec == 9
    assert _scene(s, 10_100, 10_100, topics=("vehicles", "ego")) is None  # its map went with the reset
    assert "no lanes message since the last reset" in s.unmatched_reason()
    s.add("lanes", msg("lanes", 10_050), 10_150 * MS)
    assert s.add("signs", msg("signs", 10_050), 10_150 * MS) is not None


def test_unmatched_reason_names_what_keeps_the_sets_from_forming():
    s = SceneSynchronizer(tolerance_ns=10 * MS)
    for t, st in (("vehicles", 1000), ("lanes", 1030), ("signs", 1000), ("ego", 1000)):
        s.add(t, msg(t, st), 0)
    assert s.unmatched_reason() == ("messages arrived but their stamps do not match within sync_tolerance 0.01 s "
                                    "(newest queued: vehicles 1.000 s, lanes 1.030 s, signs 1.000 s, ego 1.000 s)")
    m = SceneSynchronizer(tolerance_ns=10 * MS, policy="latest_map", map_max_age_ns=1000 * MS)
    m.add("lanes", msg("lanes", 1000), 0)
    m.add("signs", msg("signs", 2500), 0)
    m.add("vehicles", msg("vehicles", 3000), 0)
    assert m.add("ego", msg("ego", 3000), 0) is None
    assert m.unmatched_reason() == "the newest lanes is 2.000 s older than the newest scene (3.000 s): more than map_max_age 1 s"
    m.add("ego", msg("ego", 3200), 0)
    m.add("vehicles", msg("vehicles", 3300), 0)
    assert "the newest lanes is 2.000 s older" in m.unmatched_reason()  # the newest scene with an ego match
    late = SceneSynchronizer(tolerance_ns=10 * MS, policy="latest_map")
    for t in ("lanes", "signs"):
        late.add(t, msg(t, 5000), 0)
    late.add("vehicles", msg("vehicles", 3000), 0)
    late.add("ego", msg("ego", 3050), 0)
    assert late.unmatched_reason() == ("vehicles and ego stamps do not match within sync_tolerance 0.01 s "
                                       "(newest 3.000 s and 3.050 s)")
    late.add("ego", msg("ego", 3000), 0)
    assert "every lanes message is stamped after the scene" in late.unmatched_reason()
