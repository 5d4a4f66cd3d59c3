"""The safety gate's parameters (RssParams) from the ``safety_gate`` node's ROS parameter file.

One loader for everything that needs the deployed gate's values outside the gate node: the offline
evaluation (``scene-decider evaluate --gate-params``), the decider's gate-check action mask
(``gate_params_file``), scripts. The file is read like rcl reads it (:mod:`scene_decider.param_files`).
No rclpy.
"""
from __future__ import annotations

from pathlib import Path

#: the shipped parameter file in the source tree (a colcon install has it in the package's share directory)
DEFAULT_GATE_PARAMS = Path(__file__).resolve().parents[2] / "config" / "safety_gate.param.yaml"


def default_gate_params_file() -> Path | None:
    """The shipped ``config/safety_gate.param.yaml``: source tree, else the ament share directory, else None."""
    if DEFAULT_GATE_PARAMS.is_file():
        return DEFAULT_GATE_PARAMS
    try:
        from ament_index_python.packages import get_package_share_directory

        cand = Path(get_package_share_directory("scene_decider")) / "config" / "safety_gate.param.yaml"
        return cand if cand.is_file() else None
    except Exception:  # noqa: BLE001 - not installed with colcon: no shipped file
        return None


def gate_params(path: str | Path | None = None, node: str = "/safety_gate"):
    """RssParams from the safety_gate node's parameter file (the deployed gate's values).

    ``path`` None: the shipped ``config/safety_gate.param.yaml`` (:func:`default_gate_params_file`), else the
    RssParams defaults (ad-rss-lib reference values). The file is read like the node reads it
    (:func:`scene_decider.param_files.node_parameters`: every section rcl applies to ``node``, ``/**``,
    wildcards such as ``/**/safety_gate`` and ``node``-specific ones, merged per parameter in rcl's order):
    ``rss.ego.<field>`` / ``rss.other.<field>`` are the LongitudinalDynamics fields,
    ``rss.<field>`` or ``<field>`` the other RssParams fields; parameters of the node that are not
    RssParams fields are skipped, an unknown ``rss.*`` name is an error. Values must be floats, as
    the node declares them. Raises ValueError naming the file and the parameter.
    """
    import dataclasses

    from scene_decider.param_files import node_parameters
    from scene_decider.safety.rss import LongitudinalDynamics, RssParams

    if path is None:
        path = default_gate_params_file()
        if path is None:
            return RssParams()
    path = Path(path)
    params = node_parameters(path, node)  # ParamFileError (a ValueError) names the file and parameter
    dyn_fields = {f.name for f in dataclasses.fields(LongitudinalDynamics)}
    top_fields = {f.name for f in dataclasses.fields(RssParams)} - {"ego", "other"}
    dyn: dict[str, dict[str, float]] = {"ego": {}, "other": {}}
    top: dict[str, float] = {}
    for name, value in params.items():
        parts = name.split(".")
        if parts[0] == "rss" and len(parts) == 3 and parts[1] in dyn and parts[2] in dyn_fields:
            target, key = dyn[parts[1]], parts[2]
        elif parts[0] == "rss" and len(parts) == 2 and parts[1] in top_fields:
            target, key = top, parts[1]
        elif len(parts) == 1 and parts[0] in top_fields:
            target, key = top, parts[0]
        elif parts[0] == "rss":
            raise ValueError(f"{path}: {node}: parameter {name} is not a safety-gate parameter")
        else:
            continue  # a node parameter that is not part of RssParams (watchdog_timeout, frame_id, ...)
        if isinstance(value, bool) or not isinstance(value, float):
            raise ValueError(f"{path}: {node}: parameter {name} must be a floating-point number (like the node "
                             f"declares it; write {value}.0 for an integer), got {value!r}")
        target[key] = value
    defaults = RssParams()
    try:
        out = RssParams(ego=dataclasses.replace(defaults.ego, **dyn["ego"]),
                        other=dataclasses.replace(defaults.other, **dyn["other"]), **top)
        out.validate()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {node}: invalid safety-gate parameter: {exc}") from exc
    return out
