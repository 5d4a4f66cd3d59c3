"""config/<node>.param.yaml against the parameters each node declares: same names, same types, every value
accepted by the node's descriptors (ranges, read-only at start-up), and every declared parameter documented."""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from rclpy.parameter import Parameter

CONFIG = Path(__file__).resolve().parent.parent / "config"
# parameters every rclpy node declares by itself
IMPLICIT = {"use_sim_time", "start_type_description_service"}


def flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def load(name: str) -> dict:
    doc = yaml.safe_load((CONFIG / name).read_text())
    assert list(doc) == ["/**"] and list(doc["/**"]) == ["ros__parameters"], "layout: /**: ros__parameters:"
    return flatten(doc["/**"]["ros__parameters"])


def make_node(kind: str, context, overrides: dict):
    params = [Parameter(k, value=v) for k, v in overrides.items()]
    if kind == "decider":
        from scene_decider.nodes.decider import Decider

        return Decider(context=context, parameter_overrides=params)
    if kind == "safety_gate":
        from scene_decider.nodes.safety_gate import SafetyGate

        return SafetyGate(context=context, parameter_overrides=params)
    from sumo_bridge.node import SumoBridge

    return SumoBridge(context=context, parameter_overrides=params)


@pytest.mark.parametrize("kind", ["decider", "safety_gate", "sumo_bridge"])
def test_parameter_file_matches_the_declared_parameters(kind, ros_context):
    values = load(f"{kind}.param.yaml")
    node = make_node(kind, ros_context, values)
    try:
        names = node.list_parameters([], 0).names
        declared = {name: node.get_parameter(name) for name in names if name not in IMPLICIT}
        assert set(values) == set(declared), (set(values) ^ set(declared))
        for name, value in values.items():
            p = declared[name]
            assert type(p.value) is type(value), f"{name}: file has {type(value).__name__}, node {p.type_}"
            assert p.value == value
            desc = node.describe_parameter(name)
            assert desc.description, f"{name} has no description"
        text = (CONFIG / f"{kind}.param.yaml").read_text()
        for line in text.splitlines():  # every scalar has a comment (units where it has one)
            if ":" in line and not line.strip().startswith("#") and not line.rstrip().endswith(":"):
                assert "#" in line, f"{kind}.param.yaml: no comment on {line.strip()!r}"
    finally:
        node.destroy_node()


def test_out_of_range_values_are_refused_at_start(ros_context):
    from rclpy.exceptions import InvalidParameterValueException

    from scene_decider.nodes.safety_gate import SafetyGate

    with pytest.raises(InvalidParameterValueException):
        SafetyGate(context=ros_context, parameter_overrides=[Parameter("rss.ego.brake_min", value=-1.0)])
