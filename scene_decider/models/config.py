"""Typed configuration of every network.

``ModelConfig.paper(arch)`` gives the sizes of the paper's architecture table; ``sample_config``
draws one configuration from a restricted part of the random-search space (method.md, Learning);
its docstring lists the restrictions.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from scene_decider.dataclass_dict import check_field_types, from_dict
from scene_decider.graphs import GraphConfig

ARCHS = ("deepsets", "gcn", "scene_sets", "scene_graphs", "vbin", "social_cnn")


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of one Q-network. Tuples list hidden/output widths layer by layer (all ReLU)."""

    arch: str = "scene_sets"  # one of ARCHS
    vehicle_features: int = 4  # 3: (dr, dv, dl) DeepSet-Q Highway features; 4: + length
    phi: tuple[int, ...] = (20, 80, 80)  # per-object encoder (scene_*: per object type)
    shared_last: bool = True  # scene_sets/scene_graphs: last encoder layer shared by all object types
    rho: tuple[int, ...] = (80, 80)  # after the sum; () = no rho network
    multi_rho: bool = False  # scene_sets: one rho per object type, outputs concatenated
    gcn: tuple[int, ...] = (80,)  # GCN layer widths (gcn, scene_graphs)
    head: tuple[int, ...] = (100, 100)  # Q head hidden layers, then Linear(3)
    closest_lanes: bool = False  # deepsets: add own/left/right lane features (12) to x_static
    all_lanes: bool = False  # deepsets: add every lane's features at relative index -3..3 (28, zeros where none)
    graph: GraphConfig = field(default_factory=GraphConfig)
    # Social-CNN
    grid_cells: int = 80  # longitudinal cells over [-d_max, d_max]
    grid_lanes: int = 5  # relative lanes -2..2
    cnn_filters: tuple[int, ...] = (16, 32)
    cnn_kernels: tuple[tuple[int, int], ...] = ((3, 1), (3, 1))
    cnn_strides: tuple[tuple[int, int], ...] = ((2, 1), (2, 1))

    def __post_init__(self) -> None:
        check_field_types(self)
        if self.arch not in ARCHS:
            raise ValueError(f"ModelConfig.arch must be one of {ARCHS}, got {self.arch!r}")
        if self.vehicle_features not in (3, 4):
            raise ValueError("ModelConfig.vehicle_features must be 3 or 4")
        if not self.phi or any(d <= 0 for d in self.phi + self.rho + self.gcn + self.head):
            raise ValueError("ModelConfig: layer widths must be positive and phi non-empty")
        if self.closest_lanes and self.all_lanes:
            raise ValueError("ModelConfig: closest_lanes and all_lanes exclude each other (pick one lane input)")
        if (self.closest_lanes or self.all_lanes) and self.arch != "deepsets":
            raise ValueError(f"ModelConfig: closest_lanes / all_lanes are inputs of deepsets only, not {self.arch}")
        if self.arch in ("gcn", "scene_graphs") and not self.gcn:
            raise ValueError(f"ModelConfig: {self.arch} needs at least one GCN layer")
        if self.arch in ("scene_sets", "scene_graphs") and self.shared_last and len(self.phi) == 1 \
                and self.vehicle_features != 4:
            raise ValueError("ModelConfig: a shared single encoder layer needs equal vehicle/lane widths (4)")
        if self.arch == "social_cnn" and not (len(self.cnn_filters) == len(self.cnn_kernels) == len(self.cnn_strides)):
            raise ValueError("ModelConfig: cnn_filters, cnn_kernels and cnn_strides need equal lengths")
        if self.arch in ("gcn", "scene_graphs") and self.graph.lane_nodes != (self.arch == "scene_graphs"):
            object.__setattr__(self, "graph", dataclasses.replace(self.graph, lane_nodes=self.arch == "scene_graphs"))

    @property
    def uses_lanes(self) -> bool:
        return self.arch in ("scene_sets", "scene_graphs") or (
            self.arch == "deepsets" and (self.closest_lanes or self.all_lanes))

    @property
    def uses_graph(self) -> bool:
        return self.arch in ("gcn", "scene_graphs")

    @classmethod
    def paper(cls, arch: str, **overrides) -> "ModelConfig":
        """The paper's sizes (method.md, Networks) for ``arch``; keywords override fields."""
        base = {
            "deepsets": dict(phi=(20, 80), rho=(80, 80)),
            "gcn": dict(phi=(20, 80), rho=(), gcn=(80,)),
            "scene_sets": dict(phi=(20, 80, 80), rho=(80, 80)),
            "scene_graphs": dict(phi=(20, 80, 80), rho=(), gcn=(80,)),
            "vbin": dict(phi=(20, 80), rho=(80, 20), head=(200, 100)),
            "social_cnn": dict(phi=(20, 80), rho=()),
        }[arch]
        base.update(overrides)
        return cls(arch=arch, **base)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """Inverse of to_dict (JSON lists back to tuples); unknown keys raise ValueError."""
        return from_dict(cls, d)


def sample_config(arch: str, rng: np.random.Generator, vehicle_features: int = 4) -> ModelConfig:
    """One draw for ``arch`` from a restricted part of method.md's random-search space.

    Each sampled stack (phi, rho, GCN) draws a layer count and ONE width shared by all its layers
    (phi (80, 80), never (20, 80)). Fields not listed keep ``ModelConfig.paper(arch)``'s value: the
    Q head (100, 100) of every arch but vbin, no rho for gcn and social_cnn, the 80 x 5 grid, ``multi_rho``,
    ``closest_lanes``, ``all_lanes`` and the graph's edge strategy (the experiment's variants force those).

    - deepsets: phi 1-3 layers x {5, 20, 80, 100}; rho 1-3 layers x {5, 20, 100}.
    - gcn: phi as above; GCN 1-3 layers x {20, 80}; edge weights on/off.
    - scene_sets: phi as above, but a 1-layer phi becomes 2 layers of that width; rho as above
      with its last width replaced by the rho output {20, 80}; ``shared_last`` on/off.
    - scene_graphs: phi as for scene_sets; GCN 1-3 layers x {20, 80}; rho on/off (when on, as for
      scene_sets); ``shared_last`` on/off. Edge weights are never sampled (they stay off); the code
      records no reason.
    - vbin: phi (20, {20, 80}), rho ({20, 80, 160, 200}, 20), head ({100, 200}, 100).
    - social_cnn: phi as above; 2 or 3 conv layers, each with its own kernel ({7, 3, 2} x {2, 1})
      and filters {8, 16, 32}. Strides are fixed at (2, 1) in every layer, although method.md lists
      strides ([2, 1], [2, 1]) as searched; the paper's architecture table says "The CNN uses
      strides of (2 x 1)", and the code records no other reason.

    The phi doubling for scene_sets/scene_graphs is applied whether ``shared_last`` is drawn on or
    off. ``shared_last`` shares the last encoder layer. A second layer keeps one layer per object
    type in front of it, as in the paper's FC(20), FC(80), FC(80)** encoders. ``ModelConfig``
    refuses a shared single layer with 3 vehicle features against the lanes' 4.
    """
    def layers(counts, dims):
        return tuple([int(rng.choice(dims))] * int(rng.choice(counts)))

    c = ModelConfig.paper(arch, vehicle_features=vehicle_features)
    phi = layers((1, 2, 3), (5, 20, 80, 100))
    rho = layers((1, 2, 3), (5, 20, 100))
    if arch == "deepsets":
        return dataclasses.replace(c, phi=phi, rho=rho)
    if arch == "gcn":
        g = dataclasses.replace(c.graph, edge_weights=bool(rng.integers(2)))
        return dataclasses.replace(c, phi=phi, gcn=layers((1, 2, 3), (20, 80)), graph=g)
    if arch == "scene_sets":
        phi = phi if len(phi) > 1 else phi * 2
        return dataclasses.replace(c, phi=phi, rho=rho[:-1] + (int(rng.choice((20, 80))),),
                                   shared_last=bool(rng.integers(2)))
    if arch == "scene_graphs":
        phi = phi if len(phi) > 1 else phi * 2
        use_rho = bool(rng.integers(2))
        return dataclasses.replace(c, phi=phi, gcn=layers((1, 2, 3), (20, 80)),
                                   rho=(rho[:-1] + (int(rng.choice((20, 80))),)) if use_rho else (),
                                   shared_last=bool(rng.integers(2)))
    if arch == "vbin":
        return dataclasses.replace(c, phi=(20, int(rng.choice((20, 80)))),
                                   rho=(int(rng.choice((20, 80, 160, 200))), 20),
                                   head=(int(rng.choice((100, 200))), 100))
    if arch == "social_cnn":
        n = int(rng.choice((2, 3)))
        kernels = tuple((int(rng.choice((7, 3, 2))), int(rng.choice((2, 1)))) for _ in range(n))
        strides = tuple((2, 1) for _ in range(n))
        filters = tuple(int(rng.choice((8, 16, 32))) for _ in range(n))
        return dataclasses.replace(c, phi=phi, cnn_filters=filters, cnn_kernels=kernels, cnn_strides=strides)
    raise ValueError(arch)
