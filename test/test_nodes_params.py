"""config/<node>.param.yaml against the parameters each node declares: same names, same types, every value
accepted by the node's descriptors (ranges, read-only at start-up), and every declared parameter documented."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

CONFIG = Path(__file__).resolve().parent.parent / "config"
# parameters every rclpy node declares by itself
IMPLICIT = {"use_sim_time", "start_type_description_service"}
VENV_BIN = Path(sys.executable).parent


def load(name: str) -> dict:
    """The flat parameters the node of config/<name> gets from it (scene_decider.param_files, as rcl reads it)."""
    from scene_decider.param_files import node_parameters, read_sections

    assert [pattern for pattern, _ in read_sections(CONFIG / name)] == ["/**"], "layout: /**: ros__parameters:"
    return node_parameters(CONFIG / name, "/" + name.split(".")[0])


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
    from scene_decider.nodes.common import ParameterError
    from scene_decider.nodes.safety_gate import SafetyGate

    with pytest.raises(ParameterError, match=r"rss\.ego\.brake_min must be a floating-point number in \[0\.01, "
                                             r"20\.0\] \[m/s\^2\], got -1\.0$"):
        SafetyGate(context=ros_context, parameter_overrides=[Parameter("rss.ego.brake_min", value=-1.0)])


# the executables as a user starts them: a refused value is ONE line naming the parameter, what it
# accepts and the value given, exit status 2 (no traceback)
BAD_VALUES = [
    ("decider", "max_objects:=0", "decider: parameter max_objects must be an integer in [1, 1000000], got 0"),
    ("decider", "mask_min_distance:=-1.0",
     "decider: parameter mask_min_distance must be a floating-point number in [0.0, 100.0] [m], got -1.0"),
    # a value that is not one of the choices ends the node at start-up too (it used to fail configure only)
    ("decider", "sync_policy:=newest", "decider: parameter sync_policy must be 'exact' or 'latest_map', got 'newest'"),
    ("decider", "backend:=tensorrt", "decider: parameter backend must be 'torch' or 'onnxruntime', got 'tensorrt'"),
    ("decider", "action_mask:=bogus",
     "decider: parameter action_mask must be one of 'gate', 'gate+lane_end', 'none', got 'bogus'"),
    # a name the node does not declare (rclpy would ignore it silently)
    ("decider", "max_input_agee:=1.0", "decider: unknown parameter max_input_agee (did you mean max_input_age?) given "
     "with -p or --params-file: decider declares no such parameter (--help lists them)"),
    ("safety_gate", "min_time_between_chnages:=1.0", "safety_gate: unknown parameter min_time_between_chnages (did "
     "you mean min_time_between_changes?) given with -p or --params-file: safety_gate declares no such parameter "
     "(--help lists them)"),
    ("safety_gate", "rss.other.brake_max:=0.01",
     "safety_gate: other.brake_max (0.01) must be >= other.brake_min (4.0)"),
    ("safety_gate", "rss.ego.brake_min:=hard",
     "safety_gate: parameter rss.ego.brake_min must be a floating-point number in [0.01, 20.0] [m/s^2], "
     "got 'hard' (a string)"),
    ("sumo_bridge", "n_vehicles:=5000", "sumo_bridge: parameter n_vehicles must be an integer in [1, 143], got 5000"),
    ("sumo_bridge", "mode:=fast", "sumo_bridge: parameter mode must be 'sync' or 'realtime', got 'fast'"),
]


@pytest.mark.parametrize("exe,assignment,line", BAD_VALUES, ids=[b[0] + ":" + b[1] for b in BAD_VALUES])
def test_a_refused_parameter_is_one_line_and_exit_2(exe, assignment, line, ros_env):
    res = subprocess.run([str(VENV_BIN / exe), "--ros-args", "-p", assignment], env=ros_env, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.strip() == line, res.stderr
    assert "Traceback" not in res.stdout + res.stderr


@pytest.mark.parametrize("exe", ["decider", "safety_gate", "sumo_bridge"])
@pytest.mark.parametrize("args,reason", [(["-r", "a:=b c"], "Couldn't parse remap rule: '-r a:=b c'"),
                                         (["--params-file", "/nonexistent/x.yaml"], "Couldn't parse params file")])
def test_unparsable_ros_arguments_are_one_line_and_exit_2(exe, args, reason, ros_env):
    """rcl refuses them at init (RCLError): the node's own line, not a traceback."""
    res = subprocess.run([str(VENV_BIN / exe), "--ros-args", *args], env=ros_env, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    ours = [line for line in res.stderr.splitlines() if line.startswith(f"{exe}: ")]
    assert len(ours) == 1 and ours[0].startswith(f"{exe}: bad ROS arguments after --ros-args: failed to initialize "
                                                 f"rcl: {reason}"), res.stderr
    assert "Traceback" not in res.stdout + res.stderr


def test_a_misspelled_name_in_a_params_file_is_one_line_and_exit_2(ros_env, tmp_path):
    """The shipped decider file with two names misspelled: both named, exit 2, nothing configured."""
    text = (CONFIG / "decider.param.yaml").read_text()
    bad = text.replace("    max_input_age:", "    max_input_agee:").replace("    autostart:", "    auto_start:")
    assert bad != text
    path = tmp_path / "decider.param.yaml"
    path.write_text(bad)
    res = subprocess.run([str(VENV_BIN / "decider"), "--ros-args", "--params-file", str(path)], env=ros_env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.strip() == ("decider: unknown parameters auto_start (did you mean autostart?), max_input_agee "
                                  "(did you mean max_input_age?) given with -p or --params-file: decider declares no "
                                  "such parameter (--help lists them)"), res.stderr
    assert "Traceback" not in res.stdout + res.stderr and "configur" not in res.stdout + res.stderr


def test_the_decider_refuses_bad_choices_and_unknown_names_in_process(ros_context):
    from scene_decider.nodes.common import ParameterError
    from scene_decider.nodes.decider import Decider

    for overrides, text in (({"backend": "tf"}, r"^parameter backend must be 'torch' or 'onnxruntime', got 'tf'$"),
                            ({"sync_tolerence": 0.02}, r"^unknown parameter sync_tolerence \(did you mean sync_tolerance\?\)")):
        with pytest.raises(ParameterError, match=text):
            Decider(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    # the implicit parameters and every declared one are known
    node = Decider(context=ros_context, parameter_overrides=[Parameter("use_sim_time", value=True),
                                                             Parameter("restart_jump", value=0.0)])
    node.destroy_node()


def _declared(kind: str, ros_context) -> dict:
    node = make_node(kind, ros_context, {})
    try:
        return {n: node.describe_parameter(n) for n in node.list_parameters([], 0).names if n not in IMPLICIT}
    finally:
        node.destroy_node()


@pytest.mark.parametrize("exe", ["decider", "safety_gate", "sumo_bridge"])
def test_help_lists_every_parameter_and_the_topics_and_starts_nothing(exe, ros_env, ros_context, tmp_path):
    t0 = time.monotonic()
    cache = tmp_path / "sumo_cache"  # a started simulation would build its SUMO network here
    env = {**ros_env, "SCENE_DECIDER_CACHE": str(cache)}
    res = subprocess.run([str(VENV_BIN / exe), "--help"], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout
    assert out.startswith(f"usage: {exe} "), out
    for name, desc in _declared(exe, ros_context).items():  # name, default, description, range
        line = next((ln for ln in out.splitlines() if ln.startswith(f"  {name} = ")), None)
        assert line is not None, f"{name} missing from --help:\n{out}"
        if desc.integer_range:
            r = desc.integer_range[0]
            assert f"in [{r.from_value}, {r.to_value}]" in line, line
        if desc.floating_point_range:
            r = desc.floating_point_range[0]
            assert f"in [{r.from_value!r}, {r.to_value!r}]" in line, line
        assert desc.description[:40] in out
    topics = out.split("\ntopics:\n", 1)[1]
    for t in ("~/input/vehicles", "~/input/ego") if exe != "sumo_bridge" else ("~/output/vehicles", "~/input/command"):
        assert t in topics, topics
    # each topic with its QoS, as docs/ros.md's table states it
    expected_qos = {"decider": {"~/input/vehicles": "sensor-data QoS", "~/output/proposal": "reliable, depth 10, liveliness lease"},
                    "safety_gate": {"~/input/vehicles": "sensor-data QoS", "~/input/proposal": "reliable, depth 10, liveliness lease 0.1 s",
                                    "~/output/command": "reliable, depth 10"},
                    "sumo_bridge": {"~/output/vehicles": "reliable, depth 5", "~/output/lanes": "reliable, transient-local, depth 1",
                                    "~/input/command": "reliable, depth 10"}}[exe]
    for t, qos in expected_qos.items():
        line = next(ln for ln in topics.splitlines() if f" {t} " in ln)
        assert line.rstrip().endswith(qos), line
    # nothing started: no simulation progress, no configure, and it returns quickly even on a loaded machine
    assert not cache.exists() or not any(cache.iterdir()), "--help started a simulation"
    assert "progress" not in out + res.stderr and "configur" not in res.stderr.lower(), res.stderr
    assert time.monotonic() - t0 < 60


@pytest.mark.parametrize("exe", ["bag_record", "bag_replay", "closed_loop"])
def test_the_tools_help_lists_options_with_defaults_and_topics(exe, ros_env):
    res = subprocess.run([str(VENV_BIN / exe), "--help"], env=ros_env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.startswith(f"usage: {exe}"), res.stdout + res.stderr
    assert "default" in res.stdout
    assert "topic" in res.stdout.lower()


def test_an_unknown_ros_argument_is_one_line_and_exit_2(ros_env):
    res = subprocess.run([str(VENV_BIN / "decider"), "--ros-args", "--no-such-flag"], env=ros_env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.startswith("decider: unknown ROS arguments ['--no-such-flag']"), res.stderr
