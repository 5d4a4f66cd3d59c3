"""Match the four input topics (vehicles, lanes, signs, ego) into one set per scene (no rclpy).

Two policies (``SceneSynchronizer(policy=...)``):

``"exact"`` (the default; what every node did before there was a choice)
    Like message_filters' ApproximateTimeSynchronizer, reduced to what the nodes need: every
    arriving message is a pivot; four messages (the pivot and one queued message of each other
    topic) form a set when all four stamps lie within ``tolerance_ns`` of each other (newest minus
    oldest <= ``tolerance_ns``). Of the sets that fit, the one closest to the pivot is taken
    (smallest sum of ``|stamp - pivot|``): each topic's closest message whenever those four fit,
    which is what was chosen before the spread was bounded (any messages within ``tolerance_ns``
    of the pivot matched then, so up to 2 x ``tolerance_ns`` apart). Matched messages and everything older are dropped from the
    queues, so each stamp yields one set. Fits a simulator (the SUMO bridge stamps all four topics
    identically) or a stack that stamps all four topics with the perception time.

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

Restarts. Stamps that jump backwards (a simulation restarted, a bag replayed in a loop) would
make every later set ``reordered``. :meth:`SceneSynchronizer.reset` forgets everything (queues,
the previous stamp, the receive times; the decider calls it on activate). With ``restart_jump_ns``
> 0 (off by default) a reordered set is a *restart* when its stamp is more than
``restart_jump_ns`` before the previous set's **and** it is received more than ``restart_jump_ns``
earlier, on the caller's clock, than the previous set was (the caller's clock went back with the
stamps: simulation time restarted; a set that is merely late never satisfies this on a clock that
runs forward). The restarting set is still returned flagged ``reordered`` (so it is answered with
KEEP, never decided) and ``restarted``; every queued message is dropped (map messages included),
and its stamp becomes the previous stamp: only sets made of messages received afterwards, stamped
after it, count as new.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import product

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
    #: a restart (see the module docstring): reordered too; the synchronizer was cleared after it
    restarted: bool = False


class SceneSynchronizer:
    """Collects input messages; :meth:`add` returns a :class:`MatchedSet` when one completes.

    ``tolerance_ns`` [ns] >= 0: largest stamp difference within one set (exact: all four topics;
    latest_map: vehicles vs. ego, and how far a map message may be stamped after the scene).
    ``queue_size`` >= 1: messages kept per topic. ``policy``: one of :data:`POLICIES`.
    ``map_max_age_ns`` [ns] > 0: latest_map only, the oldest a lanes/signs message may be
    relative to the scene's stamp. ``restart_jump_ns`` [ns] >= 0: a backward jump of stamps and
    receive times larger than this is a restart (module docstring); 0: off.
    """

    def __init__(self, tolerance_ns: int = 0, queue_size: int = 8, *, policy: str = "exact",
                 map_max_age_ns: int = DEFAULT_MAP_MAX_AGE_NS, restart_jump_ns: int = 0) -> None:
        if tolerance_ns < 0 or queue_size < 1:
            raise ValueError("tolerance_ns must be >= 0 and queue_size >= 1")
        if policy not in POLICIES:
            raise ValueError(f"sync policy must be one of {POLICIES}, got {policy!r}")
        if not map_max_age_ns > 0:
            raise ValueError(f"map_max_age_ns must be > 0, got {map_max_age_ns!r}")
        if restart_jump_ns < 0:
            raise ValueError(f"restart_jump_ns must be >= 0, got {restart_jump_ns!r}")
        self.tolerance_ns = int(tolerance_ns)
        self.policy = policy
        self.map_max_age_ns = int(map_max_age_ns)
        self.restart_jump_ns = int(restart_jump_ns)
        self.queues: dict[str, deque] = {t: deque(maxlen=queue_size) for t in INPUT_TOPICS}
        self.counts: dict[str, int] = {t: 0 for t in INPUT_TOPICS}
        self.restarts = 0
        self.reset()

    def reset(self) -> None:
        """Forget every queued message, the previous set's stamp and the receive times (counts stay)."""
        for q in self.queues.values():
            q.clear()
        self.last_stamp_ns: int | None = None
        self.last_seen_ns: dict[str, int | None] = {t: None for t in INPUT_TOPICS}  # receive times
        self.last_set_received_ns: int | None = None  # receive time of the previous set (any, reordered too)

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
        restarted = (reordered and self.restart_jump_ns > 0 and previous - set_stamp > self.restart_jump_ns
                     and self.last_set_received_ns is not None
                     and self.last_set_received_ns - receive_ns > self.restart_jump_ns)
        if restarted:  # nothing received before it may be part of a later set
            for q in self.queues.values():
                q.clear()
            # receive times on the caller's clock as it is now (each topic gave a message to this set)
            self.last_seen_ns = {t: receive_ns for t in INPUT_TOPICS}
            self.restarts += 1
        if not reordered or restarted:
            self.last_stamp_ns = set_stamp
        self.last_set_received_ns = receive_ns
        msgs = SceneMessages(*(chosen[t][1] for t in INPUT_TOPICS))
        ages = {t: set_stamp - chosen[t][0] for t in INPUT_TOPICS}
        return MatchedSet(msgs, set_stamp, receive_ns, reordered, previous, ages, restarted)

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
        """The set with ``pivot`` whose four stamps lie within ``tolerance_ns``, closest to the pivot, or None."""
        p, tol = pivot[0], self.tolerance_ns
        others = [t for t in INPUT_TOPICS if t != topic]
        closest = {t: self._closest(t, p) for t in others}
        if any(c is None for c in closest.values()):
            return None
        chosen = {topic: pivot, **closest}
        stamps = [item[0] for item in chosen.values()]
        if max(stamps) - min(stamps) <= tol:  # each topic's closest message fits: the best set
            return chosen
        # search the sets that fit (every candidate within tol of the pivot), smallest sum of |stamp - pivot|;
        # ties go to the first in queue order (the earlier received), as _closest does
        candidates = [[item for item in self.queues[t] if abs(item[0] - p) <= tol] for t in others]
        best, best_cost = None, None
        for combo in product(*candidates):
            lo, hi = min(p, *(c[0] for c in combo)), max(p, *(c[0] for c in combo))
            if hi - lo > tol:
                continue
            cost = sum(abs(c[0] - p) for c in combo)
            if best_cost is None or cost < best_cost:
                best, best_cost = combo, cost
        return None if best is None else {topic: pivot, **dict(zip(others, best))}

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

    def unmatched_reason(self) -> str:
        """Why the queued messages form no set (for a missing-input report when no topic is missing)."""
        def newest(t: str) -> int | None:
            return max((item[0] for item in self.queues[t]), default=None)

        tol = f"sync_tolerance {self.tolerance_ns / 1e9:g} s"
        if self.policy == "exact":
            stamps = ", ".join(f"{t} {n / 1e9:.3f} s" if (n := newest(t)) is not None else f"{t} none"
                               for t in INPUT_TOPICS)
            return f"messages arrived but their stamps do not match within {tol} (newest queued: {stamps})"
        scene = next((v for v in sorted(self.queues["vehicles"], key=lambda item: item[0], reverse=True)
                      if self._closest("ego", v[0]) is not None), None)
        if scene is None:
            v, e = newest("vehicles"), newest("ego")
            if v is None or e is None:
                return f"no unmatched {'vehicles' if v is None else 'ego'} message queued"
            return f"vehicles and ego stamps do not match within {tol} (newest {v / 1e9:.3f} s and {e / 1e9:.3f} s)"
        stamp, problems = scene[0], []
        max_age = f"map_max_age {self.map_max_age_ns / 1e9:g} s"
        for t in MAP_TOPICS:
            stamps = [item[0] for item in self.queues[t]]
            usable = [s for s in stamps if s <= stamp + self.tolerance_ns]
            if not stamps:
                problems.append(f"no {t} message since the last reset")
            elif not usable:
                problems.append(f"every {t} message is stamped after the scene (newest scene {stamp / 1e9:.3f} s, "
                                f"oldest {t} {min(stamps) / 1e9:.3f} s, {tol})")
            elif stamp - max(usable) > self.map_max_age_ns:
                problems.append(f"the newest {t} is {(stamp - max(usable)) / 1e9:.3f} s older than the newest scene "
                                f"({stamp / 1e9:.3f} s): more than {max_age}")
        return "; ".join(problems) or "messages arrived but do not form a scene"
