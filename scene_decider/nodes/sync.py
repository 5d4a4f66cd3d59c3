"""Match the four input topics (vehicles, lanes, signs, ego) into one set per stamp (no rclpy).

Like message_filters' ApproximateTimeSynchronizer, reduced to what the nodes need: every arriving
message is a pivot; if each of the other three topics holds a message whose stamp is within
``tolerance_ns`` of it, those four form a set. The set's stamp is the stamp of its vehicles
message. Matched messages and everything older are dropped from the queues, so each stamp yields
one set. A set whose stamp is not newer than the previous set's is still returned, flagged
``reordered`` (the nodes answer it with KEEP and a diagnostic rather than a decision).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from scene_decider.nodes.convert import SceneMessages, stamp_to_ns

TOPICS = ("vehicles", "lanes", "signs", "ego")


@dataclass
class MatchedSet:
    messages: SceneMessages
    stamp_ns: int  # stamp of the vehicles message
    completed_ns: int  # receive time of the message that completed the set (caller's clock)
    reordered: bool  # stamp_ns <= the previous set's stamp_ns
    previous_ns: int | None  # the previous set's stamp


class SceneSynchronizer:
    """Collects input messages; :meth:`add` returns a :class:`MatchedSet` when one completes."""

    def __init__(self, tolerance_ns: int = 0, queue_size: int = 8) -> None:
        if tolerance_ns < 0 or queue_size < 1:
            raise ValueError("tolerance_ns must be >= 0 and queue_size >= 1")
        self.tolerance_ns = int(tolerance_ns)
        self.queues: dict[str, deque] = {t: deque(maxlen=queue_size) for t in TOPICS}
        self.last_stamp_ns: int | None = None
        self.last_seen_ns: dict[str, int | None] = {t: None for t in TOPICS}  # receive times
        self.counts: dict[str, int] = {t: 0 for t in TOPICS}

    def add(self, topic: str, msg, receive_ns: int) -> MatchedSet | None:
        if topic not in self.queues:
            raise KeyError(f"unknown input topic {topic!r}, expected one of {TOPICS}")
        stamp = stamp_to_ns(msg.header.stamp)
        self.queues[topic].append((stamp, msg))
        self.last_seen_ns[topic] = receive_ns
        self.counts[topic] += 1
        chosen: dict[str, tuple[int, object]] = {topic: (stamp, msg)}
        for other in TOPICS:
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
        for t, (s, _) in chosen.items():  # drop the matched messages and everything older
            q = self.queues[t]
            keep = [item for item in q if item[0] > s]
            q.clear()
            q.extend(keep)
        set_stamp = chosen["vehicles"][0]
        previous = self.last_stamp_ns
        reordered = previous is not None and set_stamp <= previous
        if not reordered:
            self.last_stamp_ns = set_stamp
        msgs = SceneMessages(*(chosen[t][1] for t in TOPICS))
        return MatchedSet(msgs, set_stamp, receive_ns, reordered, previous)

    def missing_since(self, since_ns: int | None) -> list[str]:
        """Topics with no message received after ``since_ns`` (all received ever when None)."""
        return [t for t, seen in self.last_seen_ns.items()
                if seen is None or (since_ns is not None and seen <= since_ns)]
