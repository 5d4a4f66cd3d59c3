"""The policy as the decider runs it (no rclpy): the shipped default, loading with a probe check, the
optional ONNX Runtime forward pass, and the confidence a proposal carries.

``scene_decider.nodes.decider`` re-exports every name here (closed_loop and bench/latency.py import
them from there).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from scene_decider.scene import EgoState as SceneEgo
from scene_decider.scene import Lane as SceneLane
from scene_decider.scene import Scene

#: the policy the decider loads when ``policy_path`` is empty
DEFAULT_POLICY = "deepscene_q_fast_lanes"
#: the shipped policy trained for each SUMO scenario (closed_loop --scenario picks it unless --policy)
SCENARIO_POLICIES = {"fast_lanes": "deepscene_q_fast_lanes", "highway": "graph_q_highway"}


def shipped_policy(name: str = DEFAULT_POLICY) -> Path:
    """Directory of a policy shipped in ``scene_decider/policies/``."""
    return Path(__file__).resolve().parent / "policies" / name


def probe_scene() -> Scene:
    """A plain three-lane scene used to check a freshly loaded policy."""
    return Scene(stamp=0.0, ego=SceneEgo(s=0.0, lane_index=1, speed=8.0, desired_speed=10.0),
                 lanes=tuple(SceneLane(index=i, passable=True) for i in range(3)))


def load_checked_policy(path: str | Path):
    """``scene_decider.policy.load(path)`` plus a call on every probe scene (:func:`probe_scenes`: one
    without vehicles, two with traffic); raises ValueError naming the file."""
    from scene_decider import policy as policy_mod

    path = Path(path)
    if not path.exists():
        raise ValueError(f"policy {path}: no such file or directory")
    pol = policy_mod.load(path)  # PolicyError (a ValueError) names the bad file; load probes too
    for i, scene in enumerate(probe_scenes()):
        action, q = pol(scene)
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (3,) or not np.all(np.isfinite(q)) or int(action) not in (0, 1, 2):
            raise ValueError(f"policy {path}: probe scene {i} ({len(scene.vehicles)} vehicles) gave action "
                             f"{action!r} and Q-values {q.tolist()} (need 3 finite values and an action in 0..2)")
    pol.last_outside = {}
    return pol


class OnnxRuntimePolicy:
    """A loaded policy whose network runs in ONNX Runtime (``backend:=onnxruntime``).

    Features and input preparation are the policy's own (:func:`scene_decider.export.onnx_feeds`,
    i.e. ``scene_features`` + ``prepare_features``); only the forward pass moves to ONNX Runtime,
    exported by :func:`scene_decider.export.export_onnx` at configure time and checked against
    PyTorch on probe scenes.
    """

    def __init__(self, policy, threads: int = 1, tolerance: float = 1e-4) -> None:
        import tempfile

        import onnxruntime as ort

        from scene_decider.export import export_onnx, onnx_feeds

        self.policy, self._feeds = policy, onnx_feeds
        with tempfile.TemporaryDirectory() as tmp:
            path = export_onnx(policy, Path(tmp) / "policy.onnx")
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = opts.inter_op_num_threads = threads
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        self._names = [i.name for i in self.session.get_inputs()]
        self.source = policy.source
        self.last_outside: dict[str, int] = {}
        for scene in probe_scenes():
            _, q_ort = self(scene)
            _, q_torch = policy(scene)
            err = float(np.abs(np.asarray(q_ort) - np.asarray(q_torch)).max())
            if not err <= tolerance:
                raise ValueError(f"policy {policy.source}: ONNX Runtime Q-values differ from PyTorch by {err:.2e} "
                                 f"(> {tolerance})")

    def __call__(self, scene: Scene, *, validated: bool = False):
        """As :meth:`scene_decider.policy.Policy.__call__` (the same scene check, skipped with ``validated``)."""
        f, self.last_outside = self.policy.read(scene, validated=validated)  # as Policy.__call__
        q = self.session.run(None, self._feeds(self.policy, [f], self._names))[0][0]
        return int(np.argmax(q)), q

    def __repr__(self) -> str:
        return f"OnnxRuntimePolicy({self.policy!r})"


def probe_scenes() -> list[Scene]:
    """The probe scene plus two with traffic, for checking a backend against PyTorch."""
    from scene_decider.scene import Vehicle, VehicleClass

    base = probe_scene()
    cars = tuple(Vehicle(f"p{i}", VehicleClass(1 + i % 3), s, lane, speed, 4.5 + 3 * (i % 2))
                 for i, (s, lane, speed) in enumerate(((25.0, 1, 6.0), (-12.0, 2, 9.5), (40.0, 0, 3.0),
                                                       (-60.0, 1, 10.0), (5.0, 2, 8.0))))
    return [base, Scene(stamp=0.0, ego=base.ego, vehicles=cars, lanes=base.lanes),
            Scene(stamp=0.0, ego=base.ego, vehicles=cars[:2], lanes=base.lanes[:2])]


def softmax_confidence(q: np.ndarray, action: int) -> float:
    z = np.exp(q - np.max(q))
    return float(z[action] / z.sum())


__all__ = ["DEFAULT_POLICY", "OnnxRuntimePolicy", "load_checked_policy", "probe_scene", "probe_scenes",
           "shipped_policy", "softmax_confidence"]
