"""scene_decider.param_files (ROS-free) against rcl itself: the parameters a real rclpy node gets from the
same --params-file, for wildcard, node-specific, slash-less and namespaced sections."""
from __future__ import annotations

import textwrap

import pytest

from scene_decider.param_files import ParamFileError, node_parameters

FILES = {
    "wildcard_then_node": """
        /**:
          ros__parameters:
            rss:
              ego: {brake_min: 4.0, accel_max: 2.0}
            max_input_age: 0.5
            names: [a, b]
        /safety_gate:
          ros__parameters:
            rss:
              ego: {brake_min: 3.0}
            watchdog_timeout: 0.3
        /decider:
          ros__parameters:
            max_input_age: 9.0
        """,
    "node_first_then_wildcard": """
        safety_gate:
          ros__parameters:
            a: 1
            flag: true
        /**:
          ros__parameters:
            a: 2
            b: "two"
        """,
    "namespaced": """
        /ns:
          safety_gate:
            ros__parameters:
              a: 3
        /*:
          ros__parameters:
            root_only: 1.5
        /**:
          ros__parameters:
            a: 0
        """,
}


#: node-name forms, each against rcl for several nodes (review s9/install F5: "/: safety_gate:" was dropped)
NAME_FORMS = {
    "root_then_node": "/:\n  safety_gate:\n    ros__parameters:\n      a: 3.7\n",
    "root_then_ns_then_node": "/:\n  ns:\n    safety_gate:\n      ros__parameters:\n        a: 4.5\n",
    "root_then_name": "/:\n  ns:\n    ros__parameters:\n      a: 1.0\n",
    "ns_with_slash_then_node": "/ns/:\n  safety_gate:\n    ros__parameters:\n      a: 5.5\n",
    "ns_then_sub_then_node": "/ns:\n  sub:\n    safety_gate:\n      ros__parameters:\n        a: 1.0\n",
    "root_over_wildcard": "/**:\n  ros__parameters:\n    a: 1.0\n    b: 2\n/:\n  safety_gate:\n"
                          "    ros__parameters:\n      a: 2.0\n",
    # refused by rcl: the file does not load
    "root_itself": "/:\n  ros__parameters:\n    a: 1.5\n",
    "root_then_slash_node": "/:\n  /safety_gate:\n    ros__parameters:\n      a: 2.5\n",
    "ns_then_slash_node": "ns:\n  /safety_gate:\n    ros__parameters:\n      a: 1.0\n",
    "double_slash": "//safety_gate:\n  ros__parameters:\n    a: 1.0\n",
    "trailing_slash": "/safety_gate/:\n  ros__parameters:\n    a: 1.0\n",
    "root_root": "/:\n  /:\n    safety_gate:\n      ros__parameters:\n        a: 1.0\n",
}
NODES = [("safety_gate", "/"), ("safety_gate", "/ns"), ("safety_gate", "/ns/sub"), ("ns", "/")]


def rcl_parameters(path, name: str, namespace: str, ros_context_args) -> dict:
    """What rclpy (rcl's parser and its section precedence) gives a node from ``--params-file path``."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["test", "--ros-args", "--params-file", str(path)], domain_id=ros_context_args)
    try:
        node = rclpy.create_node(name, namespace=namespace, context=ctx, allow_undeclared_parameters=True,
                                 automatically_declare_parameters_from_overrides=True)
        try:
            names = node.list_parameters([], 0).names
            return {n: node.get_parameter(n).value for n in names if n not in ("use_sim_time",
                                                                                 "start_type_description_service")}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def _plain(params: dict) -> dict:
    return {k: list(v) if not isinstance(v, (bool, int, float, str)) else v for k, v in params.items()}


@pytest.mark.parametrize("file_key", sorted(FILES))
@pytest.mark.parametrize("name,namespace", [("safety_gate", "/"), ("decider", "/"), ("safety_gate", "/ns")])
def test_the_parameters_a_node_gets_are_those_rcl_gives_it(file_key, name, namespace, tmp_path, ros_domain):
    path = tmp_path / "params.yaml"
    path.write_text(textwrap.dedent(FILES[file_key]))
    fqn = f"{namespace.rstrip('/')}/{name}"
    assert node_parameters(path, fqn) == _plain(rcl_parameters(path, name, namespace, ros_domain))


@pytest.mark.parametrize("form", sorted(NAME_FORMS))
def test_node_name_forms_apply_as_rcl_applies_them_or_fail_as_rcl_does(form, tmp_path, ros_domain):
    from rclpy.impl.implementation_singleton import rclpy_implementation

    RCLError = rclpy_implementation.RCLError
    path = tmp_path / "params.yaml"
    path.write_text(NAME_FORMS[form])
    for name, namespace in NODES:
        try:
            expected = _plain(rcl_parameters(path, name, namespace, ros_domain))
        except RCLError:
            expected = None  # rcl cannot parse the file
        fqn = f"{namespace.rstrip('/')}/{name}"
        if expected is None:
            with pytest.raises(ParamFileError, match="rcl refuses the file"):
                node_parameters(path, fqn)
        else:
            assert node_parameters(path, fqn) == expected, (form, fqn)


def test_the_safety_gate_section_overrides_the_wildcard_per_parameter(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(textwrap.dedent(FILES["wildcard_then_node"]))
    got = node_parameters(path, "/safety_gate")
    assert got["rss.ego.brake_min"] == 3.0 and got["rss.ego.accel_max"] == 2.0 and got["max_input_age"] == 0.5
    later = tmp_path / "later.yaml"
    later.write_text("/**:\n  ros__parameters:\n    rss:\n      ego:\n        accel_max: 1.0\n")
    assert node_parameters([path, later], "safety_gate")["rss.ego.accel_max"] == 1.0  # later files override


@pytest.mark.parametrize("text,message", [
    ("/**:\n  ros__parameters:\n    a: [1, two]\n", "parameter a: a list must hold one type"),
    ("/**:\n  ros__parameters:\n    a: []\n", "parameter a: an empty list has no type"),
    ("/**:\n  ros__parameters:\n    a: null\n", "parameter a: expected a bool, int, float, string"),
    ("/**:\n  ros__parameters: 3\n", "/**: ros__parameters must be a mapping"),
    ("/**: 3\n", "/**: expected a mapping"),
    ("- a\n", "not a ROS parameter file"),
    ("/**:\n  ros__parameters:\n    a: [\n", "not YAML"),
    ("/safety_*:\n  ros__parameters:\n    a: 1\n", "only the wildcards"),
])
def test_errors_name_the_file_and_the_parameter(text, message, tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParamFileError) as exc:
        node_parameters(path, "/safety_gate")
    assert str(exc.value).startswith(str(path)) and message in str(exc.value), str(exc.value)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(ParamFileError, match="missing.yaml: cannot read"):
        node_parameters(tmp_path / "missing.yaml", "/safety_gate")


def test_yaml_and_encoding_errors_are_one_line_naming_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("/**:\n  ros__parameters:\n    a: [\n")
    with pytest.raises(ParamFileError) as exc:
        node_parameters(path, "/safety_gate")
    assert "\n" not in str(exc.value) and str(exc.value).startswith(f"{path}: not YAML: ") and "line 4" in str(exc.value)
    path.write_bytes(b"\xff\xfe\x00")  # was a UnicodeDecodeError naming no file
    with pytest.raises(ParamFileError, match="bad.yaml: not a text file"):
        node_parameters(path, "/safety_gate")


# ------------------------------------------------------------------ the offline gate reads the file as the node does

def test_offline_gate_params_honour_a_safety_gate_section_per_parameter(tmp_path, ros_context):
    from rclpy.parameter import Parameter

    from scene_decider.evaluation.runner import gate_params
    from scene_decider.nodes.safety_gate import SafetyGate

    path = tmp_path / "gate.yaml"
    path.write_text(textwrap.dedent("""
        /**:
          ros__parameters:
            rss:
              ego: {brake_min: 4.5, accel_max: 2.6}
            watchdog_timeout: 0.2
        /safety_gate:
          ros__parameters:
            rss:
              ego: {brake_min: 3.25}
              other: {response_time: 1.5}
            min_time_between_changes: 4.0
        """))
    offline = gate_params(path)
    assert offline.ego.brake_min == 3.25 and offline.ego.accel_max == 2.6 and offline.other.response_time == 1.5
    assert offline.min_time_between_changes == 4.0
    # the node, given the same parameters, computes the same RssParams
    overrides = [Parameter(k, value=v) for k, v in node_parameters(path, "/safety_gate").items()]
    node = SafetyGate(context=ros_context, parameter_overrides=overrides)
    try:
        assert node.params == offline
    finally:
        node.destroy_node()


@pytest.mark.parametrize("body,message", [
    ("rss:\n      ego:\n        brake_min: 3", "parameter rss.ego.brake_min must be a floating-point number"),
    ("rss:\n      ego:\n        brake_mn: 3.0", "parameter rss.ego.brake_mn is not a safety-gate parameter"),
    ("rss:\n      ego:\n        brake_min: -1.0", "invalid safety-gate parameter"),
])
def test_offline_gate_params_refuse_what_the_node_refuses(body, message, tmp_path):
    from scene_decider.evaluation.runner import gate_params

    path = tmp_path / "gate.yaml"
    path.write_text("/safety_gate:\n  ros__parameters:\n    " + body + "\n")
    with pytest.raises(ValueError) as exc:
        gate_params(path)
    assert str(exc.value).startswith(str(path)) and message in str(exc.value), str(exc.value)


@pytest.mark.parametrize("value", ["3.7", "3"])
def test_a_root_namespace_section_counts_offline_as_for_the_real_gate(value, tmp_path, ros_domain):
    """'/: safety_gate:' was dropped offline (review s9/install F5): the node used brake_min 3.7, evaluate
    --gate-params and the decider's action mask 4.0; with 3 (an integer) the node refused, offline said nothing."""
    import rclpy

    from scene_decider.evaluation.runner import gate_params
    from scene_decider.nodes.safety_gate import SafetyGate

    path = tmp_path / "gate.yaml"
    path.write_text(f"/:\n  safety_gate:\n    ros__parameters:\n      rss:\n        ego: {{brake_min: {value}}}\n")
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["test", "--ros-args", "--params-file", str(path)], domain_id=ros_domain)
    try:
        try:
            node = SafetyGate(context=ctx)
        except ValueError as exc:
            node_error = str(exc)
        else:
            node_error = None
            node_params = node.params
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    if value == "3":
        assert node_error is not None and "rss.ego.brake_min" in node_error, node_error
        with pytest.raises(ValueError, match="parameter rss.ego.brake_min must be a floating-point number"):
            gate_params(path)
    else:
        assert node_error is None and node_params.ego.brake_min == 3.7
        assert gate_params(path) == node_params
