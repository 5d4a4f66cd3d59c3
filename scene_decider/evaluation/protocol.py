"""The evaluation protocol (method.md, Evaluation): traffic levels, fixed scenario seeds, episode length.

For every traffic level n = 30, 35, ..., 90 vehicles the protocol holds 20 scenarios. A scenario is
(scenario name, n, index k) and its seed is fixed *a priori* by a formula, never drawn at run time::

    seed(n, k) = EVAL_SEED_BASE + 100 * n + k          (k = 0 .. 19)

so every agent — a saved policy, the rule-based LC2013 controller, keep-lane, random — meets exactly
the same initial positions and driver types. The seeds lie in [903,000, 909,100): clear of the
training data, whose episode seeds count up from ``scene-decider collect``'s base seed (1,000,000 by
default, or 0; 500,000 transitions are a few thousand episodes). The same formula is used for
Highway and Fast Lanes (different scenarios, so sharing seeds between them is harmless).

Validation: selecting among trained policies (a training step budget, the best training run to ship)
must not look at these seeds. ``EvaluationProtocol.validation(...)`` gives the same protocol on
``VALIDATION_SEED_BASE`` = 700,000 (seeds in [703,000, 709,100)), disjoint from the evaluation seeds
and from the training data's; the learning curves and the policy selection use it.

Episode length (the paper does not give one): ``episode_steps = 150`` decisions of 2 s, i.e. 300 s of
simulated driving after the environment's own warm-up. At the agent's desired 10 m/s that is three
laps of the 1000 m ring: long enough for the agent to reach and use (or miss) the fast-lane
sections of Fast Lanes several times and for slow leaders to matter, short enough that the full
protocol (13 x 20 = 260 episodes per agent, 39,000 decisions) runs in minutes per agent on two
cores. Episodes end early only on a collision (if the environment terminates on one).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Iterator

from sumo_bridge.registration import ENV_IDS as _REGISTERED_IDS

#: scenario name -> Gymnasium environment id (the inverse of sumo_bridge.registration.ENV_IDS, where
#: the ids are defined and registered on ``import sumo_bridge``)
ENV_IDS: dict[str, str] = {scenario: env_id for env_id, scenario in _REGISTERED_IDS.items()}

#: method.md: n = 30, 35, ..., 90
PAPER_VEHICLE_COUNTS: tuple[int, ...] = tuple(range(30, 95, 5))
#: method.md: 20 scenarios per traffic level
PAPER_SCENARIOS_PER_COUNT = 20
#: documented choice (see the module docstring): 150 decisions x 2 s = 300 s per episode
DEFAULT_EPISODE_STEPS = 150
#: first evaluation seed; training collection counts episode seeds up from 0 or 1,000,000
EVAL_SEED_BASE = 900_000
#: first seed of the validation protocol (selection of budgets and of policies to ship), disjoint from the above
VALIDATION_SEED_BASE = 700_000
#: k must stay below this so seeds of different n never collide
MAX_SCENARIOS_PER_COUNT = 100
DECISION_PERIOD_S = 2.0  # [s] one action every 2 s (4 SUMO steps of 0.5 s)


class ProtocolError(ValueError):
    """An evaluation protocol is inconsistent; the message names the field."""


def scenario_seed(n_vehicles: int, index: int, base: int = EVAL_SEED_BASE) -> int:
    """The a-priori fixed seed of scenario ``index`` at ``n_vehicles`` (independent of the agent)."""
    if not 0 <= index < MAX_SCENARIOS_PER_COUNT:
        raise ProtocolError(f"scenario index must be in [0, {MAX_SCENARIOS_PER_COUNT}), got {index}")
    if n_vehicles < 1:
        raise ProtocolError(f"n_vehicles must be >= 1, got {n_vehicles}")
    return base + 100 * n_vehicles + index


@dataclass(frozen=True)
class EvaluationScenario:
    """One evaluation episode's traffic: which scenario, how many vehicles, which seed."""

    scenario: str  # "highway" or "fast_lanes"
    n_vehicles: int  # number of vehicles on the ring besides the ego
    index: int  # k = 0 .. scenarios_per_count - 1
    seed: int  # scenario_seed(n_vehicles, index)

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.scenario, self.n_vehicles, self.index)


@dataclass(frozen=True)
class EvaluationProtocol:
    """Which scenarios every agent is evaluated on, and for how long.

    The default is the paper's full protocol. :meth:`reduced` gives a labelled reduced one for quick
    checks; ``is_full`` tells a report which of the two produced a table.
    """

    scenario: str = "fast_lanes"
    vehicle_counts: tuple[int, ...] = PAPER_VEHICLE_COUNTS
    scenarios_per_count: int = PAPER_SCENARIOS_PER_COUNT
    episode_steps: int = DEFAULT_EPISODE_STEPS  # decisions of DECISION_PERIOD_S per episode
    seed_base: int = EVAL_SEED_BASE  # seeds seed_base + 100 n + k; VALIDATION_SEED_BASE for selection

    def __post_init__(self) -> None:
        if self.scenario not in ENV_IDS:
            raise ProtocolError(f"scenario must be one of {sorted(ENV_IDS)}, got {self.scenario!r}")
        if not self.vehicle_counts or any(int(n) != n or n < 1 for n in self.vehicle_counts):
            raise ProtocolError(f"vehicle_counts must be positive integers, got {self.vehicle_counts!r}")
        if len(set(self.vehicle_counts)) != len(self.vehicle_counts):
            raise ProtocolError(f"vehicle_counts has duplicates: {self.vehicle_counts!r}")
        if not 1 <= self.scenarios_per_count <= MAX_SCENARIOS_PER_COUNT:
            raise ProtocolError(f"scenarios_per_count must be in [1, {MAX_SCENARIOS_PER_COUNT}], "
                                f"got {self.scenarios_per_count}")
        if self.episode_steps < 1:
            raise ProtocolError(f"episode_steps must be >= 1, got {self.episode_steps}")
        if self.seed_base not in (EVAL_SEED_BASE, VALIDATION_SEED_BASE):
            raise ProtocolError(f"seed_base must be {EVAL_SEED_BASE} (evaluation) or {VALIDATION_SEED_BASE} "
                                f"(validation), got {self.seed_base!r}")
        object.__setattr__(self, "vehicle_counts", tuple(sorted(int(n) for n in self.vehicle_counts)))

    @property
    def env_id(self) -> str:
        return ENV_IDS[self.scenario]

    @property
    def episode_duration_s(self) -> float:
        """[s] simulated time per episode (after the environment's warm-up)."""
        return self.episode_steps * DECISION_PERIOD_S

    @property
    def is_full(self) -> bool:
        """True for the paper's full protocol (all n, 20 scenarios each, the documented length)."""
        return (self.vehicle_counts == PAPER_VEHICLE_COUNTS
                and self.scenarios_per_count == PAPER_SCENARIOS_PER_COUNT
                and self.episode_steps == DEFAULT_EPISODE_STEPS and self.seed_base == EVAL_SEED_BASE)

    @classmethod
    def validation(cls, scenario: str, vehicle_counts: tuple[int, ...] = (30, 40, 50, 60, 70, 80, 90),
                   scenarios_per_count: int = 4, episode_steps: int = DEFAULT_EPISODE_STEPS) -> "EvaluationProtocol":
        """A protocol on the validation seeds (VALIDATION_SEED_BASE), for choosing among policies."""
        return cls(scenario, tuple(vehicle_counts), scenarios_per_count, episode_steps, VALIDATION_SEED_BASE)

    def scenarios(self) -> Iterator[EvaluationScenario]:
        """All scenarios, by n then k; the same sequence for every agent."""
        for n in self.vehicle_counts:
            for k in range(self.scenarios_per_count):
                yield EvaluationScenario(self.scenario, n, k, scenario_seed(n, k, self.seed_base))

    def __len__(self) -> int:
        return len(self.vehicle_counts) * self.scenarios_per_count

    def reduced(self, vehicle_counts: tuple[int, ...] | None = None, scenarios_per_count: int | None = None,
                episode_steps: int | None = None) -> "EvaluationProtocol":
        """A smaller protocol with the same seeds for the scenarios it keeps (k < scenarios_per_count)."""
        return replace(self,
                       vehicle_counts=self.vehicle_counts if vehicle_counts is None else tuple(vehicle_counts),
                       scenarios_per_count=(self.scenarios_per_count if scenarios_per_count is None
                                            else scenarios_per_count),
                       episode_steps=self.episode_steps if episode_steps is None else episode_steps)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["vehicle_counts"] = list(self.vehicle_counts)
        d.update(env_id=self.env_id, episode_duration_s=self.episode_duration_s, is_full=self.is_full,
                 seed_formula=f"{self.seed_base} + 100 * n_vehicles + index")
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EvaluationProtocol":
        try:
            return cls(scenario=d["scenario"], vehicle_counts=tuple(d["vehicle_counts"]),
                       scenarios_per_count=int(d["scenarios_per_count"]), episode_steps=int(d["episode_steps"]),
                       seed_base=int(d.get("seed_base", EVAL_SEED_BASE)))  # older manifests: the evaluation seeds
        except KeyError as exc:
            raise ProtocolError(f"protocol is missing field {exc}") from exc
