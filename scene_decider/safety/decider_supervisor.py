"""The decider's fallback bookkeeping as a plain, clock-driven class (the counterpart of the gate's supervisor).

:class:`DeciderSupervisor` decides, for every complete input set, whether the decider may run
its policy or must fall back to KEEP (reordered, stale or future-stamped inputs), times out
missing inputs, counts decisions and fallbacks, and says what /diagnostics reports. The
``decider`` node converts messages, runs the policy and publishes; this class holds the rest.

Time bases (see :mod:`scene_decider.safety.supervisor`): ``clock.now_ns()`` (ROS clock, the time
base of the stamps) for the age of inputs; ``clock.monotonic_ns()`` for ``input_timeout``, so that
a jump of the simulation clock (a decision period longer than ``input_timeout`` with
``use_sim_time``) never counts as missing input, while inputs that stop for ``input_timeout`` of
wall time always do.

Diagnostics stay WARN while the newest outcome is a fallback or inputs are missing, and return to
OK only with the next decision made on fresh input.
"""
from __future__ import annotations

from dataclasses import dataclass

from scene_decider.safety.supervisor import NS, Clock, stamp_problem

FALLBACK_KINDS = ("invalid_input", "stale_input", "reordered_input", "missing_input", "policy_error")


@dataclass(frozen=True)
class DeciderConfig:
    """[s] the decider node's parameters of the same names."""

    max_input_age: float = 0.5  # inputs older than this (ROS clock) -> KEEP fallback; 0 disables
    input_timeout: float = 3.0  # no complete input set for this long (wall time) -> KEEP fallback
    max_future_stamp: float = 0.05  # inputs stamped further ahead of the clock are dropped before matching


@dataclass(frozen=True)
class Fallback:
    """A KEEP fallback to publish: ``kind`` (one of FALLBACK_KINDS), stamped ``stamp_ns``."""

    kind: str
    stamp_ns: int
    text: str


class DeciderSupervisor:
    def __init__(self, config: DeciderConfig, clock: Clock) -> None:
        self.config, self.clock = config, clock
        self.active = False
        self.decisions = 0
        self.fallbacks = {k: 0 for k in FALLBACK_KINDS}
        self.screened_inputs = 0
        self.clamped_speeds = 0
        self.last_fallback = ""
        self.last_screened = ""
        self._last_outcome_fallback = False
        self._last_complete_mono = clock.monotonic_ns()
        self._last_missing_report: int | None = None

    def activate(self) -> None:
        self.active = True
        self._last_complete_mono = self.clock.monotonic_ns()
        self._last_missing_report = None

    def deactivate(self) -> None:
        self.active = False

    def screen(self, topic: str, sec: int, nanosec: int) -> bool:
        """False (counted) for an input message with an unusable stamp; call before the synchronizer."""
        problem = stamp_problem(sec, nanosec, self.clock.now_ns(), round(self.config.max_future_stamp * NS))
        if problem is None:
            return True
        self.screened_inputs += 1
        self.last_screened = f"{topic} dropped: {problem}"
        return False

    def on_matched(self, stamp_ns: int, reordered: bool, previous_ns: int | None) -> Fallback | None:
        """A complete input set arrived: None to decide it, else the fallback to publish for it."""
        self._last_complete_mono = self.clock.monotonic_ns()
        self._last_missing_report = None
        if reordered:
            return self.fallback("reordered_input", stamp_ns,
                                 f"input stamp {stamp_ns / NS:.9f} s is not newer than the previous scene's "
                                 f"{(previous_ns or 0) / NS:.9f} s")
        age = (self.clock.now_ns() - stamp_ns) / NS
        if age < -self.config.max_future_stamp:
            return self.fallback("stale_input", stamp_ns, f"inputs are stamped {-age:.3f} s in the future")
        max_age = self.config.max_input_age
        if max_age > 0 and age > max_age:
            return self.fallback("stale_input", stamp_ns, f"inputs are {age:.3f} s old (max_input_age {max_age} s)")
        return None

    def fallback(self, kind: str, stamp_ns: int, text: str) -> Fallback:
        """Book a fallback (also for conversion and policy errors the node finds)."""
        self.fallbacks[kind] += 1
        self.last_fallback = f"{kind}: {text}"
        self._last_outcome_fallback = True
        return Fallback(kind, stamp_ns, text)

    def decided(self) -> None:
        self.decisions += 1
        self._last_outcome_fallback = False

    def inputs_missing_for(self) -> float:
        """[s] of wall time since the last complete input set."""
        return (self.clock.monotonic_ns() - self._last_complete_mono) / NS

    def tick(self, detail: str = "") -> Fallback | None:
        """The missing-input fallback, once per ``input_timeout`` while no complete set arrives."""
        if not self.active:
            return None
        mono = self.clock.monotonic_ns()
        timeout_ns = self.config.input_timeout * NS
        if mono - self._last_complete_mono <= timeout_ns:
            return None
        if self._last_missing_report is not None and mono - self._last_missing_report <= timeout_ns:
            return None
        self._last_missing_report = mono
        return self.fallback("missing_input", self.clock.now_ns(),
                             f"no complete input set for {(mono - self._last_complete_mono) / NS:.2f} s"
                             + (f" ({detail})" if detail else ""))

    def status(self) -> tuple[str, str]:
        """(level, message) for /diagnostics: WARN while inactive, inputs missing, or the newest outcome a fallback."""
        if not self.active:
            return "WARN", "inactive"
        missing = self.inputs_missing_for()
        if missing > self.config.input_timeout:
            return "WARN", f"no complete input set for {missing:.1f} s; {self.last_fallback}"
        if self._last_outcome_fallback:
            return "WARN", self.last_fallback
        return "OK", "deciding"
