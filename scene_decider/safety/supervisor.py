"""What the safety gate publishes, and when: the gate's state machine as a plain, clock-driven class.

:class:`GateSupervisor` holds the state that decides the gate's output (newest scene, object lists
awaiting a proposal, proposals waiting for their object lists, answered stamps, the decider's
liveliness, the last approved change, the gate's own input timeout) and is driven by plain inputs
(scene stamps and Scenes, :class:`ProposalIn`, liveliness counts) and an injected :class:`Clock`.
Every method returns the :class:`GateCommand` s to publish; the ``safety_gate`` node only converts
messages and publishes. Unit tests drive it with a fake clock (test/test_supervisor.py).

Two time bases (both integer nanoseconds):

* ``clock.now_ns()``: the node's ROS clock (simulation time with ``use_sim_time``), the time base
  of the stamps: freshness of object lists and proposals, the time between lane changes;
* ``clock.monotonic_ns()``: wall time for deadlines that must expire even when simulation time
  stands still (sync mode waits for the gate): watchdog, proposal wait, liveliness grace, the
  no-input timeout.

Transitions (each returns commands to publish):

* object lists (:meth:`GateSupervisor.on_input_set`): a reordered set is counted and ignored; an
  already answered stamp is remembered as the newest scene but not answered again; while the
  decider is dead the set is answered with a WATCHDOG KEEP at once; otherwise it waits for a
  proposal (pending) and releases the proposals deferred for it.
* proposal (:meth:`on_proposal`): proof that the decider lives; a duplicate/late one is counted;
  a lane change newer than the newest object lists waits up to ``proposal_wait`` for them; else it
  is checked by :func:`~scene_decider.safety.rss.gate_decision` and answered.
* liveliness (:meth:`on_liveliness`): a loss is confirmed after ``liveliness_grace`` unless the
  decider shows life again (liveliness regained or a proposal); once confirmed, pending object lists
  are answered with KEEP (or one KEEP stamped now when none are pending).
* :meth:`tick` (the node calls it every 10 ms): confirms liveliness losses, answers object lists
  not answered within ``watchdog_timeout`` with KEEP, releases expired deferred proposals, and, when
  no complete input set arrived for ``input_timeout`` (the gate's own input timeout: it does not
  rely on the decider), reports the silence once (``count input_silences``, /diagnostics WARN) and
  publishes one KEEP (``WATCHDOG``) only if the newest set has no command yet (before any input, after
  a restart): no stamp gets two commands (docs/ros.md, "Watchdog").
"""
from __future__ import annotations

import math
import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field, replace
from typing import Mapping, Protocol

from scene_decider.safety.rss import GateResult, Proposal, Reason, RssParams, gate_decision
from scene_decider.scene import Action, Scene

NS = 1_000_000_000
KEEP = int(Action.KEEP)
DECIDER_FALLBACK = int(Reason.DECIDER_FALLBACK)


class Clock(Protocol):
    def now_ns(self) -> int:
        """The time base of the stamps (ROS time; simulation time with use_sim_time)."""

    def monotonic_ns(self) -> int:
        """Wall time that never stands still or jumps (deadlines)."""


class SystemClock:
    """A :class:`Clock` from a ``now_ns`` callable (e.g. a node's ROS clock) and ``time.monotonic_ns``."""

    def __init__(self, now_ns) -> None:
        self.now_ns = now_ns
        self.monotonic_ns = time.monotonic_ns


def stamp_problem(sec: int, nanosec: int, now_ns: int, max_future_ns: int) -> str | None:
    """Why a header stamp is unusable (nanosec out of range, or more than ``max_future_ns`` ahead of now).

    Input messages are screened with this *before* they reach the synchronizer, so one message
    stamped far in the future can never become its newest stamp and freeze it.
    """
    if not 0 <= nanosec < NS:
        return f"stamp nanosec {nanosec} is not in [0, 1e9)"
    ahead = sec * NS + nanosec - now_ns
    if ahead > max_future_ns:
        return f"stamped {ahead / NS:.3f} s in the future (max {max_future_ns / NS} s)"
    return None


@dataclass(frozen=True)
class GateConfig:
    """Timing of the gate's supervision ([s]; the node's parameters of the same names)."""

    watchdog_timeout: float = 0.2  # object lists unanswered this long -> KEEP for them
    input_timeout: float = 3.0  # no complete input set this long -> reported (a KEEP only if the newest has none)
    proposal_wait: float = 0.05  # a proposal newer than the newest object lists waits this long for them
    liveliness_grace: float = 0.05  # a liveliness loss counts once it lasted this long
    sync_tolerance: float = 0.01  # a deferred proposal is released by object lists stamped up to this after it
    answered_memory: int = 256  # answered set stamps remembered (duplicates and late proposals are dropped)


@dataclass(frozen=True)
class ProposalIn:
    """A proposal message as the supervisor sees it (fields of LaneChangeCommand)."""

    stamp_ns: int
    action: int
    q_values: tuple[float, ...] = ()
    confidence: float = 0.0
    reason: int = 0
    reason_text: str = ""
    received_s: float = field(default_factory=time.perf_counter)  # [s] perf_counter at receipt (latency)
    stamp_problem: str | None = None  # the header stamp was unusable (e.g. nanosec >= 1e9): rejected


@dataclass(frozen=True)
class GateCommand:
    """One command to publish: ``action`` (the proposal's when approved, else KEEP) for ``stamp_ns``."""

    action: int
    stamp_ns: int
    result: GateResult
    proposal: ProposalIn | None = None


@dataclass
class _Newest:
    stamp_ns: int | None = None
    #: the Scene with its stamp moved to 0.0: the gate checks in times relative to ``stamp_ns`` (integer
    #: nanoseconds subtracted before the conversion to float seconds, so a Unix-time stamp loses no precision)
    scene: Scene | None = None
    error: str | None = None  # the newest object lists were invalid: why
    ego_age: float = 0.0  # [s] how much earlier the ego state was stamped than the vehicles (MatchedSet.ages_ns)
    map_age: float = 0.0  # [s] the same for the lane list (latest_map: up to map_max_age)


class GateSupervisor:
    """The gate's state machine (see the module docstring); ``params`` may be replaced at any time."""

    def __init__(self, params: RssParams, config: GateConfig, clock: Clock) -> None:
        self.params, self.config, self.clock = params, config, clock
        self.newest = _Newest()
        self.pending: OrderedDict[int, int] = OrderedDict()  # scene stamp -> monotonic receipt, awaiting a proposal
        self.deferred: OrderedDict[int, tuple[ProposalIn, int]] = OrderedDict()  # proposal -> monotonic receipt
        self._answered: deque[int] = deque()  # stamps of input sets with a command (their own or a newer set's)
        self._answered_set: set[int] = set()
        self._unmatched: deque[int] = deque()  # stamps of proposals no set had (kept apart: they never evict a set)
        self._unmatched_set: set[int] = set()
        self.last_change_ns: int | None = None
        self.decider_seen = False
        self.decider_alive = False
        self._lost_since: int | None = None  # monotonic: liveliness lost, not yet confirmed
        self._last_input_mono = clock.monotonic_ns()
        self._silence_reported = False
        self.counts: dict[str, int] = {r.name.lower(): 0 for r in Reason}
        self.counts.update({"approved_changes": 0, "late_proposals": 0, "reordered_inputs": 0,
                            "screened_inputs": 0, "no_input_keeps": 0, "input_silences": 0, "liveliness_blips": 0,
                            "input_restarts": 0})
        self.last_event = ""

    # ------------------------------------------------------------------ inputs
    def screen(self, topic: str, sec: int, nanosec: int) -> bool:
        """False (counted, noted) for an input message whose stamp is unusable; call before the synchronizer."""
        problem = stamp_problem(sec, nanosec, self.clock.now_ns(), round(self.params.max_future_stamp * NS))
        if problem is None:
            return True
        self.counts["screened_inputs"] += 1
        self.last_event = f"{topic} dropped: {problem}"
        return False

    def on_input_set(self, stamp_ns: int, scene: Scene | None, error: str | None = None, *,
                     reordered: bool = False, previous_ns: int | None = None,
                     ages_ns: Mapping[str, int] | None = None, restarted: bool = False) -> list[GateCommand]:
        """A complete set of object lists: its Scene, or ``error`` when it was invalid.

        ``restarted`` (with ``reordered``): the synchronizer saw the inputs restart (stamps and clock jumped
        back, ``SceneSynchronizer.restart_jump_ns``): everything remembered of the old time line is dropped
        (newest scene, pending sets, deferred proposals, answered stamps) and the wait between changes
        restarts now; the restarting set itself is not answered, later sets are checked as usual.

        ``ages_ns``: the synchronizer's ``MatchedSet.ages_ns`` (``stamp_ns`` minus each topic's stamp); the
        ego's and the lane list's count in the checks' ages (:func:`~scene_decider.safety.rss.gate_decision`).
        """
        mono = self.clock.monotonic_ns()
        self._last_input_mono, self._silence_reported = mono, False
        if restarted:
            self._restart(stamp_ns, previous_ns)
            return []
        if reordered:
            self.counts["reordered_inputs"] += 1
            self.last_event = (f"reordered input: stamp {stamp_ns / NS:.9f} s is not newer than "
                               f"{(previous_ns or 0) / NS:.9f} s")
            return []
        ages = ages_ns or {}
        self.newest = _Newest(stamp_ns, replace(scene, stamp=0.0) if scene is not None and error is None else None,
                              error, ages.get("ego", 0) / NS, ages.get("lanes", 0) / NS)
        if self._is_answered(stamp_ns):
            return []
        if self.decider_seen and not self.decider_alive and self._lost_since is None:
            for p_ns in [p for p in self.deferred if p <= stamp_ns]:
                del self.deferred[p_ns]  # the set is answered with KEEP now: a proposal for it must not follow
                self.counts["late_proposals"] += 1
            return [self._watchdog(stamp_ns, "decider liveliness lost: object lists answered with KEEP")]
        self.pending[stamp_ns] = mono
        out: list[GateCommand] = []
        tol = round(self.config.sync_tolerance * NS)
        for p_ns in [p for p in self.deferred if p <= stamp_ns + tol]:
            proposal, _ = self.deferred.pop(p_ns)
            if self._is_answered(p_ns):
                self.counts["late_proposals"] += 1
                continue
            out.append(self._evaluate(proposal))
        return out

    def _restart(self, stamp_ns: int, previous_ns: int | None) -> None:
        self.counts["input_restarts"] += 1
        self.newest = _Newest()
        self.pending.clear()
        self.deferred.clear()
        self._answered.clear()
        self._answered_set.clear()
        self._unmatched.clear()
        self._unmatched_set.clear()
        if self.last_change_ns is not None:
            self.last_change_ns = self.clock.now_ns()  # as for a backward clock jump: the wait restarts here
        self.last_event = (f"inputs restarted: stamp {stamp_ns / NS:.9f} s after {(previous_ns or 0) / NS:.9f} s "
                           "with the clock gone back too (simulation restart, bag loop): old scenes forgotten")

    # ------------------------------------------------------------------ proposals
    def on_proposal(self, p: ProposalIn) -> list[GateCommand]:
        self._alive_evidence()
        if self._is_answered(p.stamp_ns) or p.stamp_ns in self.deferred:
            self.counts["late_proposals"] += 1
            return []
        newest = self.newest.stamp_ns
        tol = round(self.config.sync_tolerance * NS)
        if (newest is None or p.stamp_ns > newest + tol) and p.action != KEEP and self.config.proposal_wait > 0:
            self.deferred[p.stamp_ns] = (p, self.clock.monotonic_ns())  # its object lists have not arrived yet
            return []
        return [self._evaluate(p)]

    def _evaluate(self, p: ProposalIn) -> GateCommand:
        now_ns = self.clock.now_ns()
        if self.last_change_ns is not None and now_ns < self.last_change_ns:  # the clock jumped back (replay)
            self.last_change_ns = now_ns  # restart the wait: min_time_between_changes of the new clock from here
        base_ns = self.newest.stamp_ns or 0  # every time relative to the newest object lists' stamp (exact in ns)
        proposal = Proposal(action=p.action, stamp=(p.stamp_ns - base_ns) / NS, q_values=tuple(p.q_values),
                            confidence=p.confidence, fallback=p.reason == DECIDER_FALLBACK, text=p.reason_text)
        last = None if self.last_change_ns is None else (self.last_change_ns - base_ns) / NS
        now = (now_ns - base_ns) / NS
        known = p.stamp_ns in self.pending or p.stamp_ns == self.newest.stamp_ns
        if p.stamp_problem is not None:
            result = GateResult(False, Reason.INVALID_INPUT, f"proposal {p.stamp_problem}")
        elif self.newest.error is not None and p.action != KEEP:
            result = gate_decision(None, proposal, now, self.params, last_change_stamp=last)
            if result.reason not in (Reason.INVALID_INPUT, Reason.STALE_PROPOSAL):
                result = GateResult(False, Reason.INVALID_INPUT, f"newest object lists are invalid: {self.newest.error}")
        else:
            result = gate_decision(self.newest.scene, proposal, now, self.params, last_change_stamp=last,
                                   ego_age=self.newest.ego_age, map_age=self.newest.map_age)
        if result.approved and p.action != KEEP and not known:
            # a decider stamps its proposal with its object lists' stamp; a change for a stamp no input set had
            # answers none of them (the sets keep waiting for their own answer or watchdog KEEP)
            result = GateResult(False, Reason.INVALID_INPUT,
                                f"proposal stamped {p.stamp_ns / NS:.9f} s answers no input set the gate has "
                                f"(newest {(self.newest.stamp_ns or 0) / NS:.9f} s)")
        action = p.action if result.approved else KEEP
        if result.approved and action != KEEP:
            self.last_change_ns = now_ns
            self.counts["approved_changes"] += 1
        if known:
            self._mark_answered(p.stamp_ns)
        elif p.reason != DECIDER_FALLBACK:  # a fallback for no scene here does not use up a scene's stamp
            self._mark_answered(p.stamp_ns, older_pending=False)  # a repeat is late; the sets still wait
        return self._command(action, p.stamp_ns, result, p)

    # ------------------------------------------------------------------ liveliness
    def on_liveliness(self, alive_count: int) -> list[GateCommand]:
        """The decider's proposal publishers alive now (DDS liveliness changed)."""
        if alive_count > 0:
            self._alive_evidence()
            return []
        if self.decider_alive and self._lost_since is None:
            self._lost_since = self.clock.monotonic_ns()
            if self.config.liveliness_grace <= 0:
                return self._confirm_loss()
        return []

    def _alive_evidence(self) -> None:
        if self._lost_since is not None:
            self.counts["liveliness_blips"] += 1
            self.last_event = "decider liveliness lost and regained within liveliness_grace"
        self.decider_seen = self.decider_alive = True
        self._lost_since = None

    def _confirm_loss(self) -> list[GateCommand]:
        self._lost_since = None
        self.decider_alive = False
        text = "decider liveliness lost (no proposal publisher alive)"
        if self.pending:
            return [self._watchdog(s, text) for s in list(self.pending)]
        return self._unanswered_keep(self.clock.now_ns(), text)

    # ------------------------------------------------------------------ time
    def tick(self) -> list[GateCommand]:
        mono = self.clock.monotonic_ns()
        cfg = self.config
        out: list[GateCommand] = []
        if self._lost_since is not None and mono - self._lost_since >= cfg.liveliness_grace * NS:
            out += self._confirm_loss()
        timeout_ns = cfg.watchdog_timeout * NS
        for s, t_recv in list(self.pending.items()):
            if mono - t_recv > timeout_ns:
                out.append(self._watchdog(s, f"no valid proposal within {cfg.watchdog_timeout:.3f} s of the object "
                                             f"lists stamped {s / NS:.9f} s"))
        for p_ns, (p, t_recv) in list(self.deferred.items()):
            if mono - t_recv > cfg.proposal_wait * NS:
                del self.deferred[p_ns]
                if self._is_answered(p_ns):  # its set got a command meanwhile (e.g. a watchdog KEEP): no second one
                    self.counts["late_proposals"] += 1
                    continue
                out.append(self._evaluate(p))
        if not self._silence_reported and not self.pending and mono - self._last_input_mono > cfg.input_timeout * NS:
            self._silence_reported = True
            self.counts["input_silences"] += 1
            stamp = self.newest.stamp_ns
            text = f"no complete input set for {cfg.input_timeout:.3f} s (the gate's own input timeout)"
            if stamp is not None and self._is_answered(stamp):
                # one command per input set: the newest set has its command, and a second one for its stamp
                # (a KEEP after an approved change) would contradict it for a consumer that acts on the newest
                # command; the silence is reported on /diagnostics and in the log instead
                self.last_event = f"{text} after the set stamped {stamp / NS:.9f} s (answered; no second command)"
            else:
                # no set answered yet (no input ever, or none since a restart): one KEEP, stamped with the newest
                # object lists if any (a stamp from a simulation clock could equal the next scene's)
                out += self._unanswered_keep(stamp if stamp is not None else self.clock.now_ns(), text,
                                             count="no_input_keeps")
        return out

    def _unanswered_keep(self, stamp_ns: int, text: str, count: str | None = None) -> list[GateCommand]:
        """A KEEP that answers no set (the input timeout, a liveliness loss with nothing pending), unless its stamp
        is an answered set's (a gate clock standing still under simulation time): then reported, not sent."""
        self.last_event = text
        if self._is_answered(stamp_ns):
            self.last_event = f"{text} (no command: stamp {stamp_ns / NS:.9f} s is an answered set's)"
            return []
        if count is not None:
            self.counts[count] += 1
        # a set that later arrives with this stamp (a clock standing still) is not answered again: this KEEP stands
        self._remember(stamp_ns, self._unmatched, self._unmatched_set, self.config.answered_memory)
        return [self._watchdog(stamp_ns, text, answer=False)]

    # ------------------------------------------------------------------ helpers
    def _watchdog(self, stamp_ns: int, text: str, answer: bool = True) -> GateCommand:
        if answer:
            self._mark_answered(stamp_ns)
        return self._command(KEEP, stamp_ns, GateResult(False, Reason.WATCHDOG, text), None)

    def _command(self, action: int, stamp_ns: int, result: GateResult, p: ProposalIn | None) -> GateCommand:
        self.counts[result.reason.name.lower()] += 1
        if result.reason != Reason.NONE:
            self.last_event = f"{result.reason.name}: {result.text}"
        return GateCommand(action, stamp_ns, result, p)

    def _is_answered(self, stamp_ns: int) -> bool:
        return stamp_ns in self._answered_set or stamp_ns in self._unmatched_set

    @staticmethod
    def _remember(stamp_ns: int, order: deque[int], members: set[int], size: int) -> None:
        if stamp_ns not in members:
            if len(order) >= size:
                members.discard(order.popleft())
            order.append(stamp_ns)
            members.add(stamp_ns)

    def _mark_answered(self, stamp_ns: int, older_pending: bool = True) -> None:
        """Remember ``stamp_ns`` as answered; ``older_pending``: it also answers the older pending sets (their
        stamps are remembered too, so a late proposal for one is dropped as late). A stamp no set had
        (``older_pending=False`` from :meth:`_evaluate`) goes to a memory of its own: a flood of such proposals
        can never make the gate forget that a set was answered."""
        if not older_pending:
            self._remember(stamp_ns, self._unmatched, self._unmatched_set, self.config.answered_memory)
            return
        for s in [s for s in self.pending if s < stamp_ns]:
            del self.pending[s]
            self._remember(s, self._answered, self._answered_set, self.config.answered_memory)
        self.pending.pop(stamp_ns, None)
        self._remember(stamp_ns, self._answered, self._answered_set, self.config.answered_memory)

    def answered(self, stamp_ns: int) -> bool:
        return self._is_answered(stamp_ns)

    def status(self) -> tuple[str, str]:
        """(level, message) for /diagnostics: ERROR while the decider is dead, WARN on invalid or no input."""
        silent_s = (self.clock.monotonic_ns() - self._last_input_mono) / NS
        if self.decider_seen and not self.decider_alive:
            return "ERROR", "decider not alive: commanding KEEP"
        if self.newest.error is not None:
            return "WARN", f"invalid input: {self.newest.error}"
        if silent_s > self.config.input_timeout and not math.isinf(silent_s):
            return "WARN", f"no complete input set for {silent_s:.1f} s"
        return "OK", "gating"
