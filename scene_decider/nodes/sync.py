"""Match the four input topics (vehicles, lanes, signs, ego) into one set per scene (no rclpy).

Two policies (``SceneSynchronizer(policy=...)``):

``"exact"`` (the default; what every node did before there was a choice)
    Like message_filters' ApproximateTimeSynchronizer, reduced to what the nodes need: every
    arriving message is a pivot; if each of the other three topics holds a message whose stamp is
    within ``tolerance_ns`` of it, those four form a set. Matched messages and everything older are
    dropped from the queues, so each stamp yields one set. Fits a simulator or a stack that stamps
    all four topics with the perception time.

``"latest_map"``
    For a real stack where lanes and signs are map data published at a low rate (transient-local
    QoS, see :mod:`scene_decider.nodes.qos`): the vehicles and ego messages define the scene (their
    stamps must agree within ``tolerance_ns``); lanes and signs are the newest received messages
    whose stamp is at most ``tolerance_ns`` after the scene's stamp and at most ``map_max_age_ns``
    before it. A map message is not consumed: it serves every scene until a newer one arrives.
    Each arrival (of any topic) tries the newest unmatched vehicles message first, so a map
    message that arrives late completes the newest scene it can, not an old one.
    Lane distances (``distance_to_start``/``distance_to_end``) are relative to the ego at the map
    message's stamp; with a map age ``a`` and ego speed ``v`` they are up to ``a * v`` stale, which
    is why the age is bounded (docs/integration.md, Timing).

In both policies the set's stamp is the stamp of its vehicles message. A set whose stamp is not
newer than the previous set's is still returned, flagged ``reordered`` (the nodes answer it with
KEEP and a diagnostic rather than a decision). Callers reject future-stamped messages before
:meth:`SceneSynchronizer.add`.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from scene_decider.nodes.convert import SceneMessages, stamp_to_ns
from scene_decider.nodes.input_topics import INPUT_TOPICS

#: topics that define the scene in the "latest_map" policy; the others are map data
SCENE_TOPICS = ("vehicles", "ego")
MAP_TOPICS = ("lanes", "signs")
POLICIES = ("exact", "latest_map")
DEFAULT_MAP_MAX_AGE_NS = 1_000_000_000  # [ns] 1 s: 30 m of lane-distance error at 30 m/s


@dataclass
class MatchedSet:
    messages: SceneMessages
    stamp_ns: int  # stamp of the vehicles message
    completed_ns: int  # receive time of the message that completed the set (caller's clock)
    reordered: bool  # stamp_ns <= the previous set's stamp_ns
    previous_ns: int | None  # the previous set's stamp
    #: [ns] stamp_ns minus the stamp of each topic's message (0 for exact matches; map age for
    #: "latest_map"; negative when a message is stamped after the vehicles message)
    ages_ns: dict[str, int] | None = None


class SceneSynchronizer:
    """Collects input messages; :meth:`add` returns a :class:`MatchedSet` when one completes.

    ``tolerance_ns`` [ns] >= 0: largest stamp difference within one set (exact: all four topics;
    latest_map: vehicles vs. ego, and how far a map message may be stamped after the scene).
    ``queue_size`` >= 1: messages kept per topic. ``policy``: one of :data:`POLICIES`.
    ``map_max_age_ns`` [ns] > 0: latest_map only, the oldest a lanes/signs message may be
    relative to the scene's stamp.
    """

    def __init__(self, tolerance_ns: int = 0, queue_size: int = 8, *, policy: str = "exact",
                 map_max_age_ns: int = DEFAULT_MAP_MAX_AGE_NS) -> None:
        if tolerance_ns < 0 or queue_size < 1:
            raise ValueError("tolerance_ns must be >= 0 and queue_size >= 1")
        if policy not in POLICIES:
            raise ValueError(f"sync policy must be one of {POLICIES}, got {policy!r}")
        if not map_max_age_ns > 0:
            raise ValueError(f"map_max_age_ns must be > 0, got {map_max_age_ns!r}")
        self.tolerance_ns = int(tolerance_ns)
        self.policy = policy
        self.map_max_age_ns = int(map_max_age_ns)
        self.queues: dict[str, deque] = {t: deque(maxlen=queue_size) for t in INPUT_TOPICS}
        self.last_stamp_ns: int | None = None
        self.last_seen_ns: dict[str, int | None] = {t: None for t in INPUT_TOPICS}  # receive times
        self.counts: dict[str, int] = {t: 0 for t in INPUT_TOPICS}

    def add(self, topic: str, msg, receive_ns: int) -> MatchedSet | None:
        """Queue ``msg`` (received at ``receive_ns`` on the caller's clock); the completed set or None."""
        if topic not in self.queues:
            raise KeyError(f"unknown input topic {topic!r}, expected one of {INPUT_TOPICS}")
        stamp = stamp_to_ns(msg.header.stamp)
        self.queues[topic].append((stamp, msg))
        self.last_seen_ns[topic] = receive_ns
        self.counts[topic] += 1
        if self.policy == "exact":
            chosen = self._match_exact(topic, (stamp, msg))
            consumed = INPUT_TOPICS
        else:
            chosen = self._match_latest_map()
            consumed = SCENE_TOPICS
        if chosen is None:
            return None
        for t in consumed:  # drop the matched messages and everything older
            self._drop_until(t, chosen[t][0], inclusive=True)
        for t in INPUT_TOPICS:
            if t not in consumed:  # map data: keep the chosen message, drop what is older
                self._drop_until(t, chosen[t][0], inclusive=False)
        set_stamp = chosen["vehicles"][0]
        previous = self.last_stamp_ns
        reordered = previous is not None and set_stamp <= previous
        if not reordered:
            self.last_stamp_ns = set_stamp
        msgs = SceneMessages(*(chosen[t][1] for t in INPUT_TOPICS))
        ages = {t: set_stamp - chosen[t][0] for t in INPUT_TOPICS}
        return MatchedSet(msgs, set_stamp, receive_ns, reordered, previous, ages)

    # ------------------------------------------------------------------ policies
    def _closest(self, topic: str, stamp: int) -> tuple[int, object] | None:
        """The queued message of ``topic`` closest to ``stamp`` within the tolerance, or None."""
        best = None
        for item in self.queues[topic]:
            d = abs(item[0] - stamp)
            if d <= self.tolerance_ns and (best is None or d < abs(best[0] - stamp)):
                best = item
        return best

    def _match_exact(self, topic: str, pivot: tuple[int, object]) -> dict[str, tuple[int, object]] | None:
        chosen = {topic: pivot}
        for other in INPUT_TOPICS:
            if other != topic:
                best = self._closest(other, pivot[0])
                if best is None:
                    return None
                chosen[other] = best
        return chosen

    def _newest_map(self, topic: str, stamp: int) -> tuple[int, object] | None:
        """The newest ``topic`` message stamped in [stamp - map_max_age_ns, stamp + tolerance_ns]."""
        best = None
        for item in self.queues[topic]:
            if stamp - self.map_max_age_ns <= item[0] <= stamp + self.tolerance_ns and \
                    (best is None or item[0] >= best[0]):
                best = item
        return best

    def _match_latest_map(self) -> dict[str, tuple[int, object]] | None:
        for vehicles in sorted(self.queues["vehicles"], key=lambda item: item[0], reverse=True):
            ego = self._closest("ego", vehicles[0])
            if ego is None:
                continue
            maps = {t: self._newest_map(t, vehicles[0]) for t in MAP_TOPICS}
            if all(m is not None for m in maps.values()):
                return {"vehicles": vehicles, "ego": ego, **maps}
        return None

    def _drop_until(self, topic: str, stamp: int, inclusive: bool) -> None:
        q = self.queues[topic]
        keep = [item for item in q if (item[0] > stamp if inclusive else item[0] >= stamp)]
        q.clear()
        q.extend(keep)

    def missing_since(self, since_ns: int | None) -> list[str]:
        """Topics with no message received after ``since_ns`` (all received ever when None).

        In the latest_map policy a map topic counts as missing only if it never arrived: a map
        topic is expected to be quiet between updates (its age is bounded by ``map_max_age_ns``).
        """
        quiet_ok = MAP_TOPICS if self.policy == "latest_map" else ()
        return [t for t, seen in self.last_seen_ns.items()
                if seen is None or (since_ns is not None and seen <= since_ns and t not in quiet_ok)]
