"""`scene-decider export-onnx`: a saved policy as an ONNX graph, checked against PyTorch.

The ONNX graph takes the ModelInput tensors of one batch (the adjacency of graph models as a dense
[N, N] A_hat, since ONNX has no sparse matmul) and returns the policy's Q-values [B, 3] (the mean of
the two Q-networks). Object counts (B, vehicles, lanes, nodes) are dynamic axes.

Feeding it: a graph keeps only the inputs its network reads (4 or 5 of the 8 INPUT_NAMES; the
shipped Graph-Q takes static, veh, veh_seg, adj), so feed by name, not by position. ``onnx_feeds(policy,
features_list, session)`` gives the dict for ``session.run(None, feeds)`` (from the same
``models.prepare_features`` the PyTorch policy uses); ``onnx_inputs`` gives all 8 tensors in
INPUT_NAMES order, which is not the session's input order: zipping them with
``session.get_inputs()`` feeds the wrong tensors.

    scene-decider export-onnx scene_decider/policies/deepscene_q_fast_lanes --out /tmp/ds.onnx

    import onnxruntime, scene_decider.policy as P
    from scene_decider.export import onnx_feeds
    pol = P.load("scene_decider/policies/deepscene_q_fast_lanes")
    sess = onnxruntime.InferenceSession("/tmp/ds.onnx", providers=["CPUExecutionProvider"])
    q = sess.run(None, onnx_feeds(pol, [pol.features(scene)], sess))[0]  # [1, 3]
"""
from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

INPUT_NAMES = ("static", "veh", "veh_seg", "lane", "lane_seg", "extra", "cell", "adj")


class _Input:
    """ModelInput look-alike whose adjacency() is a dense tensor (exportable)."""

    def __init__(self, static, veh, veh_seg, lane, lane_seg, extra, cell, adj):
        self.static, self.veh, self.veh_seg, self.lane, self.lane_seg = static, veh, veh_seg, lane, lane_seg
        self.extra, self.cell, self._adj = extra, cell, adj

    @property
    def num_states(self):
        return self.static.shape[0]

    def adjacency(self):
        return self._adj


class OnnxPolicy(nn.Module):
    """Q-values [B, 3] from the flat input tensors (see INPUT_NAMES)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, static, veh, veh_seg, lane, lane_seg, extra, cell, adj):
        return self.model(_Input(static, veh, veh_seg, lane, lane_seg, extra, cell, adj)).mean(0)


def onnx_inputs(policy, features_list) -> tuple[torch.Tensor, ...]:
    """All 8 input tensors for a list of SceneFeatures, in INPUT_NAMES order (dense A_hat for graph models).

    An exported graph takes only some of them: feed it with :func:`onnx_feeds`."""
    from scene_decider.models import prepare_features

    clip = policy.feature_ranges.clip  # the features the policy reads (clipped to its training range)
    x = prepare_features([clip(f) for f in features_list], policy.model_config, policy.feature_config)
    if policy.model_config.uses_graph:
        n = len(x.adj_crow) - 1
        adj = torch.zeros(n, n)
        adj[x.edge_dst, x.edge_src] = x.edge_w
    else:
        adj = torch.zeros(0, 0)
    return (x.static, x.veh, x.veh_seg, x.lane, x.lane_seg, x.extra, x.cell, adj)


def onnx_feeds(policy, features_list, session_or_names) -> dict[str, np.ndarray]:
    """``{input name: array}`` for ``session.run(None, feeds)``: the tensors of :func:`onnx_inputs` by name,
    only those the exported graph takes (``session_or_names``: an onnxruntime InferenceSession or its input
    names)."""
    names = ([i.name for i in session_or_names.get_inputs()] if hasattr(session_or_names, "get_inputs")
             else list(session_or_names))
    unknown = sorted(set(names) - set(INPUT_NAMES))
    if unknown:
        raise ValueError(f"inputs {unknown} are not inputs of an exported policy ({list(INPUT_NAMES)})")
    tensors = dict(zip(INPUT_NAMES, onnx_inputs(policy, features_list)))
    return {k: tensors[k].numpy() for k in names}


def export_onnx(policy, path: str | Path, example=None) -> Path:
    """Write ``policy`` (a loaded Policy) as ONNX to ``path``."""
    from scene_decider.features import scene_features  # noqa: F401  (documented entry point)

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    example = example if example is not None else _example_features(3, seed=0)
    args = onnx_inputs(policy, example)
    module = OnnxPolicy(policy.model).eval()
    dyn = {"static": {0: "B"}, "veh": {0: "Nv"}, "veh_seg": {0: "Nv"}, "lane": {0: "Nl"}, "lane_seg": {0: "Nl"},
           "extra": {0: "B"}, "cell": {0: "Nv"}, "adj": {0: "N", 1: "N"}, "q_values": {0: "B"}}
    # the TorchScript-based exporter (the dynamo exporter needs onnxscript, not a dependency here)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, args, str(path), dynamo=False, input_names=list(INPUT_NAMES),
                          output_names=["q_values"], dynamic_axes=dyn, opset_version=17)
    return path


def _example_features(count: int, seed: int):
    from scene_decider.features import SceneFeatures

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        k = int(rng.integers(3, 20))
        veh = np.c_[rng.uniform(-1, 1, k), rng.normal(0, .3, k), rng.integers(-2, 3, k), rng.uniform(.2, 1.4, k)]
        lanes = np.c_[np.zeros(4), np.ones(4), np.ones(4), np.arange(4) - 1]
        out.append(SceneFeatures(veh.astype(np.float32), lanes.astype(np.float32), rng.uniform(0, 1, 3).astype(np.float32)))
    return out


def check_onnx(policy, path: str | Path, features_list) -> float:
    """Max |Q_onnx - Q_torch| over ``features_list`` (ONNX Runtime on the CPU)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    q_onnx = sess.run(None, onnx_feeds(policy, features_list, sess))[0]
    q_torch = policy.q_values(features_list)
    return float(np.abs(q_onnx - q_torch).max())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="scene-decider export-onnx", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", help="policy directory (policy.json + policy.safetensors)")
    p.add_argument("--out", required=True, help="ONNX file to write")
    p.add_argument("--tolerance", type=float, default=1e-4, help="max |Q_onnx - Q_torch| accepted")
    ns = p.parse_args(argv)
    if not (math.isfinite(ns.tolerance) and ns.tolerance >= 0):
        p.error(f"--tolerance must be a finite number >= 0, got {ns.tolerance!r}")
    out = Path(ns.out)
    if out.is_dir() or (out.parent.exists() and not out.parent.is_dir()):
        p.error(f"--out {ns.out}: {'a directory' if out.is_dir() else 'its parent is not a directory'}; "
                "give the ONNX file to write")
    from scene_decider.policy import PolicyError, load

    try:
        pol = load(ns.policy)
    except PolicyError as exc:
        print(f"scene-decider export-onnx: {exc}", file=sys.stderr)
        return 2
    try:
        path = export_onnx(pol, ns.out)
    except OSError as exc:
        print(f"scene-decider export-onnx: cannot write {ns.out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    err = check_onnx(pol, path, _example_features(8, seed=1))
    print(f"wrote {path}; max |Q_onnx - Q_torch| = {err:.2e} on 8 scenes")
    if err > ns.tolerance:
        print(f"scene-decider export-onnx: max |Q_onnx - Q_torch| = {err:.2e} exceeds --tolerance {ns.tolerance:g}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
