"""The six driver types of method.md (Scenarios) and their a-priori sampling from a seed.

| type        | maxSpeed [m/s] | lcCooperative | accel/decel [m/s^2] | length [m]   | lcSpeedGain |
|-------------|----------------|---------------|---------------------|--------------|-------------|
| agent       | 10             | -             | 2.6/4.5             | 4.5          | -           |
| passenger 1 | U(8,12)        | 0.2           | 2.6/4.5             | U(4,5)       | U(5,10)     |
| passenger 2 | U(5,9)         | 1.0           | 2.6/4.5             | U(4,5)       | U(5,10)     |
| passenger 3 | U(3,7)         | 0.8           | 2.6/4.5             | U(4,5)       | U(5,10)     |
| truck       | U(2,4)         | 0.4           | 1.3/2.25            | U(9.5,14.5)  | U(0,3)      |
| motorcycle  | U(7,11)        | 0.2           | 3.0/5.0             | U(2,3)       | U(15,20)    |

Every vehicle gets its own values, drawn once per scenario from the scenario's seed (so the same
seed gives the same traffic for every agent). Common to all types (method.md): desired time
headway ``tau`` 0.5 s, ``minGap`` 2 m, ``lcKeepRight`` 0, LC2013 lane-change model,
``speedFactor`` 1 and ``speedDev`` 0 so that the sampled maxSpeed is the desired speed.
Not given by the paper, chosen here: widths (SUMO's defaults per class: 1.8 m car, 2.55 m truck,
0.9 m motorcycle) and the Krauss driver imperfection ``sigma`` (SUMO's default 0.5 for traffic,
0 for the agent, whose longitudinal control is a fixed deterministic low-level controller).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from scene_decider.scene import VehicleClass

TAU = 0.5  # [s] desired time headway of every vehicle
MIN_GAP = 2.0  # [m] standstill gap of every vehicle
LC_KEEP_RIGHT = 0.0  # LC2013 keep-right eagerness of every vehicle
TRAFFIC_SIGMA = 0.5  # Krauss driver imperfection of the traffic (SUMO default)
AGENT_SIGMA = 0.0  # the agent's longitudinal control is deterministic


@dataclass(frozen=True)
class DriverType:
    """A driver type: fixed values or (low, high) ranges sampled uniformly per vehicle."""

    name: str
    vehicle_class: VehicleClass
    sumo_vclass: str  # SUMO vClass
    max_speed: tuple[float, float]  # [m/s]
    accel: float  # [m/s^2]
    decel: float  # [m/s^2]
    length: tuple[float, float]  # [m]
    width: float  # [m]
    lc_cooperative: float | None  # LC2013 lcCooperative in [0, 1]; None: SUMO default (agent)
    lc_speed_gain: tuple[float, float] | None  # LC2013 lcSpeedGain; None: SUMO default (agent)
    sigma: float = TRAFFIC_SIGMA


AGENT = DriverType("agent", VehicleClass.CAR, "passenger", (10.0, 10.0), 2.6, 4.5, (4.5, 4.5), 1.8,
                   None, None, sigma=AGENT_SIGMA)
PASSENGER_1 = DriverType("passenger1", VehicleClass.CAR, "passenger", (8.0, 12.0), 2.6, 4.5, (4.0, 5.0), 1.8,
                         0.2, (5.0, 10.0))
PASSENGER_2 = DriverType("passenger2", VehicleClass.CAR, "passenger", (5.0, 9.0), 2.6, 4.5, (4.0, 5.0), 1.8,
                         1.0, (5.0, 10.0))
PASSENGER_3 = DriverType("passenger3", VehicleClass.CAR, "passenger", (3.0, 7.0), 2.6, 4.5, (4.0, 5.0), 1.8,
                         0.8, (5.0, 10.0))
TRUCK = DriverType("truck", VehicleClass.TRUCK, "truck", (2.0, 4.0), 1.3, 2.25, (9.5, 14.5), 2.55,
                   0.4, (0.0, 3.0))
MOTORCYCLE = DriverType("motorcycle", VehicleClass.MOTORCYCLE, "motorcycle", (7.0, 11.0), 3.0, 5.0, (2.0, 3.0),
                        0.9, 0.2, (15.0, 20.0))

#: name -> type, the agent first
DRIVER_TYPES: dict[str, DriverType] = {t.name: t for t in (AGENT, PASSENGER_1, PASSENGER_2, PASSENGER_3,
                                                              TRUCK, MOTORCYCLE)}
PASSENGER_TYPES = ("passenger1", "passenger2", "passenger3")
MAX_VEHICLE_LENGTH = max(t.length[1] for t in DRIVER_TYPES.values())  # [m]


@dataclass(frozen=True)
class TrafficMix:
    """Shares of trucks and motorcycles; the rest is split uniformly over the three passenger types."""

    truck: float = 0.0
    motorcycle: float = 0.0

    def __post_init__(self) -> None:
        if self.truck < 0 or self.motorcycle < 0 or self.truck + self.motorcycle > 1:
            raise ValueError(f"TrafficMix shares must be >= 0 and sum to <= 1, got {self}")

    def probabilities(self) -> dict[str, float]:
        """Type name -> probability of a traffic vehicle (the agent excluded)."""
        rest = (1.0 - self.truck - self.motorcycle) / len(PASSENGER_TYPES)
        probs = {name: rest for name in PASSENGER_TYPES}
        probs["truck"] = self.truck
        probs["motorcycle"] = self.motorcycle
        return probs


HIGHWAY_MIX = TrafficMix()  # passenger cars only
FAST_LANES_MIX = TrafficMix(truck=0.10, motorcycle=0.05)


@dataclass(frozen=True)
class VehicleParams:
    """The values of one vehicle, as written into its own SUMO vType."""

    driver_type: str
    vehicle_class: VehicleClass
    sumo_vclass: str
    max_speed: float  # [m/s], also the desired speed
    accel: float  # [m/s^2]
    decel: float  # [m/s^2]
    length: float  # [m]
    width: float  # [m]
    lc_cooperative: float | None
    lc_speed_gain: float | None
    sigma: float


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    lo, hi = bounds
    return lo if lo == hi else float(rng.uniform(lo, hi))


def sample_vehicle(rng: np.random.Generator, driver_type: str | DriverType) -> VehicleParams:
    """Draw one vehicle of the given type (uniform ranges of method.md)."""
    t = DRIVER_TYPES[driver_type] if isinstance(driver_type, str) else driver_type
    return VehicleParams(
        driver_type=t.name, vehicle_class=t.vehicle_class, sumo_vclass=t.sumo_vclass,
        max_speed=_uniform(rng, t.max_speed), accel=t.accel, decel=t.decel,
        length=_uniform(rng, t.length), width=t.width, lc_cooperative=t.lc_cooperative,
        lc_speed_gain=None if t.lc_speed_gain is None else _uniform(rng, t.lc_speed_gain),
        sigma=t.sigma)


def sample_traffic(rng: np.random.Generator, n: int, mix: TrafficMix) -> list[VehicleParams]:
    """``n`` traffic vehicles, one after the other (type, then its values).

    Sequential draws make the result prefix-stable: the first k vehicles for ``n`` are the
    vehicles drawn for ``k`` from the same generator state.
    """
    names, p = _mix_table(mix)
    out = []
    for _ in range(n):
        name = names[min(int(np.searchsorted(p, rng.uniform(), side="right")), len(names) - 1)]
        out.append(sample_vehicle(rng, name))
    return out


def _mix_table(mix: TrafficMix) -> tuple[list[str], np.ndarray]:
    """Type names with a non-zero share and their cumulative probabilities."""
    probs = {k: v for k, v in mix.probabilities().items() if v > 0}
    return list(probs), np.cumsum(list(probs.values()))


def vtype_xml(type_id: str, p: VehicleParams) -> str:
    """The SUMO ``<vType>`` element of one vehicle (LC2013, Krauss, method.md's common settings)."""
    attrs = [
        f'id="{type_id}"', f'vClass="{p.sumo_vclass}"', f'maxSpeed="{p.max_speed:.6f}"',
        f'accel="{p.accel}"', f'decel="{p.decel}"', f'length="{p.length:.6f}"', f'width="{p.width}"',
        f'minGap="{MIN_GAP}"', f'tau="{TAU}"', f'sigma="{p.sigma}"', 'speedFactor="1"', 'speedDev="0"',
        'carFollowModel="Krauss"', 'laneChangeModel="LC2013"', f'lcKeepRight="{LC_KEEP_RIGHT}"',
    ]
    if p.lc_cooperative is not None:
        attrs.append(f'lcCooperative="{p.lc_cooperative}"')
    if p.lc_speed_gain is not None:
        attrs.append(f'lcSpeedGain="{p.lc_speed_gain:.6f}"')
    return "<vType " + " ".join(attrs) + "/>"


def type_counts(params: Sequence[VehicleParams]) -> dict[str, int]:
    """Number of vehicles per driver type (for reports and tests)."""
    out = {name: 0 for name in DRIVER_TYPES}
    for p in params:
        out[p.driver_type] += 1
    return out
