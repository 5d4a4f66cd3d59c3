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
    # refused by rcl: a namespace or node name other than '*', '**' or letters, digits and '_' (not first a digit)
    "partial_wildcard": "/safety_*:\n  ros__parameters:\n    a: 1.0\n",
    "question_mark": "/safety_gat?:\n  ros__parameters:\n    a: 1.0\n",
    "digit_namespace": "/1ns/safety_gate:\n  ros__parameters:\n    a: 1.0\n",
    "dash_namespace": "/ns-x/safety_gate:\n  ros__parameters:\n    a: 1.0\n",
    "partial_wildcard_namespace": "/**x/safety_gate:\n  ros__parameters:\n    a: 1.0\n",
    "triple_star": "/***:\n  ros__parameters:\n    a: 1.0\n",
}


def _section(name: str, **params) -> str:
    return f"{name}:\n  ros__parameters:\n" + "".join(f"    {k}: {v}\n" for k, v in params.items())


#: wildcard sections (rcl takes them; they were refused here) alone and against /**, /safety_gate, safety_gate and
#: each other in both orders: rcl applies every matching entry in order of first appearance, later ones winning
WILDCARD_FORMS = {
    "any_ns_node": _section("/**/safety_gate", a=1.0, b=1),
    "nested_any_ns_node": "/**:\n  safety_gate:\n    ros__parameters:\n      a: 1.5\n",
    "any_ns_node_then_node": _section("/**/safety_gate", a=1.0, b=1) + _section("/safety_gate", a=2.0),
    "node_then_any_ns_node": _section("/safety_gate", a=2.0, c=3) + _section("/**/safety_gate", a=1.0),
    "all_then_any_ns_node": _section("/**", a=0.5, b=0) + _section("/**/safety_gate", a=1.0),
    "any_ns_node_then_all": _section("/**/safety_gate", a=1.0, b=1) + _section("/**", a=0.5),
    "nested_then_slashless": "/**:\n  safety_gate:\n    ros__parameters:\n      a: 5.0\n" + _section("safety_gate", a=6.0),
    "slash_all_slashless": _section("/safety_gate", a=1.0) + _section("/**", a=2.0) + _section("safety_gate", a=3.0),
    "same_entry_nested_later": (_section("/safety_gate", a=1.0, b=1) + _section("/**", a=2.0)
                                + "/:\n  safety_gate:\n    ros__parameters:\n      a: 3.0\n      b: 4\n"),
    "one_level_node": _section("/*/safety_gate", a=3.0),
    "one_level_then_all": _section("/*", a=3.0) + _section("/**", b=1),
    "node_then_any": _section("/safety_gate/**", a=3.0),
    "ns_then_any": _section("/ns/**", a=3.0),
    "ns_then_one": _section("/ns/*", a=3.0),
    "ns_any_node": _section("/ns/**/safety_gate", a=3.0),
    "any_any": _section("/**/**", a=4.0),
    "any_node_any": _section("/**/safety_gate/**", a=4.0),
    "ns_nested_any": "/ns:\n  '**':\n    ros__parameters:\n      a: 1.0\n",
    "slashless_any": _section("'**'", a=1.0) + _section("safety_gate", a=2.0),
}
NODES = [("safety_gate", "/"), ("safety_gate", "/ns"), ("safety_gate", "/ns/sub"), ("ns", "/")]


def rcl_parameters(path, name: str, namespace: str, ros_context_args) -> dict:
    """What rclpy (rcl's parser and its section precedence) gives a node from ``--params-file path`` (a list:
    one ``--params-file`` each, in order)."""
    import rclpy

    files = [a for p in (path if isinstance(path, list) else [path]) for a in ("--params-file", str(p))]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["test", "--ros-args", *files], domain_id=ros_context_args)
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


#: a section or parameter given twice (PyYAML alone keeps only the last mapping: the first section's other
#: parameters were lost), and a parameter set with two types in one entry: rcl keeps one value per type and
#: rclpy takes the first type set in the order bool, integer, double, string, then arrays of them likewise
DUPLICATE_FORMS = {
    "section_twice": _section("/**", a=1, b=1) + _section("/**", a=2),
    "section_twice_around_node": _section("/**", a=1, b=1) + _section("/safety_gate", a=5) + _section("/**", a=2, c=3),
    "nested_twice": "/**:\n  ros__parameters:\n    rss:\n      x: 1\n      y: 1\n    rss:\n      x: 2\n",
    "namespace_twice": ("/ns:\n  safety_gate:\n    ros__parameters:\n      a: 1\n"
                        "/ns:\n  sub:\n    safety_gate:\n      ros__parameters:\n        b: 1\n"),
    "parameter_twice": "/**:\n  ros__parameters:\n    a: 1\n    a: 2\n",
    "int_then_string": "/**:\n  ros__parameters:\n    a: 1\n    a: x\n",
    "double_then_int": _section("/**", a=1.5) + _section("/**", a=2),
    "int_then_bool": _section("/**", a=1) + _section("/**", a="true"),
    "array_then_int": _section("/**", a="[1, 2]") + _section("/**", a=3),
    "strings_then_doubles": _section("/**", a="[x]") + _section("/**", a="[1.5]"),
    "types_in_two_entries": _section("/**", a=1) + _section("/safety_gate", a="x"),  # entries: the later one
    # refused by rcl
    "alias": "/**:\n  ros__parameters:\n    a: &x 1.0\n    b: *x\n",
    "params_key_twice": "/**:\n  ros__parameters:\n    a: 1\n  ros__parameters:\n    b: 2\n",
}
FORMS = {**NAME_FORMS, **WILDCARD_FORMS, **DUPLICATE_FORMS}


@pytest.mark.parametrize("form", sorted(FORMS))
def test_node_name_forms_apply_as_rcl_applies_them_or_fail_as_rcl_does(form, tmp_path, ros_domain):
    from rclpy.impl.implementation_singleton import rclpy_implementation

    RCLError = rclpy_implementation.RCLError
    path = tmp_path / "params.yaml"
    path.write_text(FORMS[form])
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


#: several --params-file: rcl keeps one entry per section name over all files, in order of first appearance
MULTI_FILE_FORMS = {
    "node_all_then_node": [_section("/safety_gate", a=1.0) + _section("/**", a=2.0), _section("/safety_gate", a=3.0)],
    "any_ns_node_then_node": [_section("/**/safety_gate", a=1.0), _section("/safety_gate", a=3.0, b=1)],
    "node_then_any_ns_node": [_section("/safety_gate", a=3.0), _section("/**/safety_gate", a=1.0)],
    "all_then_any_ns_node_then_all": [_section("/**", a=0.5) + _section("/**/safety_gate", a=1.0),
                                      _section("/**", a=2.0, b=2)],
    "int_then_string": [_section("/**", a=1), _section("/**", a="x")],  # one entry: the integer stays
    "string_then_int": [_section("/**", a="x"), _section("/**", a=1)],
    "double_then_int": [_section("/safety_gate", a=1.5), _section("/safety_gate", a=2)],
}


@pytest.mark.parametrize("form", sorted(MULTI_FILE_FORMS))
def test_several_files_apply_as_rcl_applies_them(form, tmp_path, ros_domain):
    paths = []
    for k, text in enumerate(MULTI_FILE_FORMS[form]):
        paths.append(tmp_path / f"p{k}.yaml")
        paths[-1].write_text(text)
    for name, namespace in NODES:
        fqn = f"{namespace.rstrip('/')}/{name}"
        assert node_parameters(paths, fqn) == _plain(rcl_parameters(paths, name, namespace, ros_domain)), (form, fqn)


def test_wildcard_sections_and_precedence_as_written_out(tmp_path):
    """The rule itself (the rcl comparisons above are the oracle; this pins what they found): entries in order of
    first appearance over all files, every matching one applied, a later one winning per parameter."""
    import itertools

    count = itertools.count()

    def params(*texts, node="/safety_gate"):
        paths = [tmp_path / f"{next(count)}.yaml" for _ in texts]
        for path, text in zip(paths, texts):
            path.write_text(text)
        return node_parameters(paths, node)

    assert params(WILDCARD_FORMS["any_ns_node_then_node"]) == {"a": 2.0, "b": 1}
    assert params(WILDCARD_FORMS["node_then_any_ns_node"]) == {"a": 1.0, "c": 3}  # specificity counts for nothing
    assert params(WILDCARD_FORMS["slash_all_slashless"]) == {"a": 3.0}  # 'safety_gate' is an entry of its own
    assert params(WILDCARD_FORMS["same_entry_nested_later"]) == {"a": 2.0, "b": 4}  # '/: safety_gate:' updates
    assert params(*MULTI_FILE_FORMS["node_all_then_node"]) == {"a": 2.0}  # the first '/safety_gate', in its place
    assert params(WILDCARD_FORMS["one_level_node"]) == {}
    assert params(WILDCARD_FORMS["one_level_node"], node="/ns/safety_gate") == {"a": 3.0}
    assert params(WILDCARD_FORMS["ns_then_any"], node="/ns") == {"a": 3.0}  # '/**' also matches no level
    assert params(DUPLICATE_FORMS["section_twice"]) == {"a": 2, "b": 1}  # one entry, updated per parameter
    assert params(*MULTI_FILE_FORMS["int_then_string"]) == {"a": 1}  # both kept, rclpy takes the integer
    assert params(DUPLICATE_FORMS["types_in_two_entries"]) == {"a": "x"}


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
    ("/safety_*:\n  ros__parameters:\n    a: 1\n", "/safety_*: the node name 'safety_*' is not '*', '**' or "),
    ("/1ns/safety_gate:\n  ros__parameters:\n    a: 1\n", "the namespace '1ns' is not '*', '**' or letters"),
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


def _real_gate(path, domain: int):
    """(RssParams, None) of the real safety_gate node started with ``--params-file path``, or (None, its error)."""
    import rclpy

    from scene_decider.nodes.safety_gate import SafetyGate

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["test", "--ros-args", "--params-file", str(path)], domain_id=domain)
    try:
        try:
            node = SafetyGate(context=ctx)
        except ValueError as exc:
            return None, str(exc)
        try:
            return node.params, None
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def _rss(name: str, **ego) -> str:
    return f"{name}:\n  ros__parameters:\n    rss:\n      ego:\n" + "".join(f"        {k}: {v}\n" for k, v in ego.items())


#: wildcard sections for the real gate: the value each file gives brake_min / accel_max, worked out by hand from
#: rcl's rule (every matching section in order of first appearance, later ones winning per parameter)
GATE_WILDCARDS = {
    "any_ns_gate": (_rss("/**/safety_gate", brake_min=3.5), 3.5, None),
    "nested_any_ns_gate": ("/**:\n  safety_gate:\n    ros__parameters:\n      rss:\n        ego: {brake_min: 3.25}\n",
                           3.25, None),
    "all_then_any_ns_gate": (_rss("/**", brake_min=4.5, accel_max=2.5) + _rss("/**/safety_gate", brake_min=3.5),
                             3.5, 2.5),
    "gate_then_any_ns_gate": (_rss("/safety_gate", brake_min=3.0) + _rss("/**/safety_gate", brake_min=3.5), 3.5, None),
    "any_ns_gate_then_gate": (_rss("/**/safety_gate", brake_min=3.5, accel_max=2.25) + _rss("safety_gate", brake_min=3.0),
                              3.0, 2.25),
    "gate_then_all": (_rss("/safety_gate", brake_min=3.0, accel_max=2.25) + _rss("/**", brake_min=4.5), 4.5, 2.25),
    "one_level_gate": (_rss("/*/safety_gate", brake_min=3.5), None, None),  # /ns/safety_gate, not /safety_gate
}


@pytest.mark.parametrize("form", sorted(GATE_WILDCARDS))
def test_wildcard_sections_count_offline_as_for_the_real_gate(form, tmp_path, ros_domain):
    """`/**/safety_gate:` and `/**: safety_gate:` were refused offline (evaluate --gate-params, the decider's action
    mask) though the gate node applies them; now gate_params gives the node's RssParams."""
    from scene_decider.evaluation.runner import gate_params
    from scene_decider.safety.rss import RssParams

    text, brake_min, accel_max = GATE_WILDCARDS[form]
    path = tmp_path / "gate.yaml"
    path.write_text(text)
    node_params, node_error = _real_gate(path, ros_domain)
    assert node_error is None, node_error
    default = RssParams().ego
    assert node_params.ego.brake_min == (default.brake_min if brake_min is None else brake_min)
    assert node_params.ego.accel_max == (default.accel_max if accel_max is None else accel_max)
    assert gate_params(path) == node_params


@pytest.mark.parametrize("value", ["3.7", "3"])
def test_a_root_namespace_section_counts_offline_as_for_the_real_gate(value, tmp_path, ros_domain):
    """'/: safety_gate:' was dropped offline (review s9/install F5): the node used brake_min 3.7, evaluate
    --gate-params and the decider's action mask 4.0; with 3 (an integer) the node refused, offline said nothing."""
    from scene_decider.evaluation.runner import gate_params

    path = tmp_path / "gate.yaml"
    path.write_text(f"/:\n  safety_gate:\n    ros__parameters:\n      rss:\n        ego: {{brake_min: {value}}}\n")
    node_params, node_error = _real_gate(path, ros_domain)
    if value == "3":
        assert node_error is not None and "rss.ego.brake_min" in node_error, node_error
        with pytest.raises(ValueError, match="parameter rss.ego.brake_min must be a floating-point number"):
            gate_params(path)
    else:
        assert node_error is None and node_params.ego.brake_min == 3.7
        assert gate_params(path) == node_params
