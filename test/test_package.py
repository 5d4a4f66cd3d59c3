"""Package metadata: package.xml files, setup.cfg, the reserved executables; opt-in colcon build."""
from __future__ import annotations

import importlib.metadata
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
EXECUTABLES = ("decider", "safety_gate", "sumo_bridge", "closed_loop", "bag_record", "bag_replay", "scene-decider")


def test_package_xml_files_parse_as_format_3():
    from catkin_pkg.package import parse_package

    root = parse_package(REPO / "package.xml")
    assert (root.name, root.package_format) == ("scene_decider", 3)
    assert root.get_build_type() == "ament_python"
    assert "scene_decider_msgs" in {d.name for d in root.build_depends + root.exec_depends}
    msgs = parse_package(REPO / "msg_defs" / "package.xml")
    assert (msgs.name, msgs.package_format) == ("scene_decider_msgs", 3)
    assert msgs.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in [g.name for g in msgs.member_of_groups]


def test_ament_python_layout():
    cfg = (REPO / "setup.cfg").read_text()
    assert "install_scripts=$base/lib/scene_decider" in cfg
    assert (REPO / "resource" / "scene_decider").is_file()
    assert (REPO / "pyproject.toml").is_file() and (REPO / "msg_defs" / "pyproject.toml").is_file()
    cmake = (REPO / "msg_defs" / "CMakeLists.txt").read_text()
    for msg in sorted((REPO / "msg_defs" / "msg").glob("*.msg")):
        assert f'"msg/{msg.name}"' in cmake, f"{msg.name} is not generated"


def test_reserved_executables_resolve():
    eps = {ep.name: ep for ep in importlib.metadata.entry_points(group="console_scripts")
           if ep.dist is not None and ep.dist.name == "scene_decider"}
    assert set(EXECUTABLES) <= set(eps)
    for name in EXECUTABLES:
        assert callable(eps[name].load()), name
        assert (Path(sys.executable).parent / name).exists(), f"{name} not on the venv PATH"


def test_offline_cli_help_lists_subcommands():
    out = subprocess.run([str(Path(sys.executable).parent / "scene-decider"), "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for sub in ("collect", "train", "evaluate", "experiment", "report"):
        assert sub in out.stdout
    bad = subprocess.run([str(Path(sys.executable).parent / "scene-decider"), "no-such-command"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


@pytest.mark.colcon
def test_colcon_builds_both_packages(tmp_path):
    """colcon (colcon-common-extensions from PyPI) builds both packages from a copy of the repo."""
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.fail("colcon is not installed in .venv (requirements.txt installs colcon-common-extensions)")
    src = tmp_path / "ws" / "src" / "scene_decider"
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    for rel in files:
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    prefix = sys.prefix
    import numpy

    env = dict(os.environ, AMENT_PREFIX_PATH=prefix, CMAKE_PREFIX_PATH=prefix,
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    includes = f"{sysconfig.get_paths()['include']};{numpy.get_include()}"
    cmd = [str(colcon), "build", "--paths", str(src / "msg_defs"), str(src),
           "--cmake-args", f"-DCMAKE_PROJECT_INCLUDE={src / 'msg_defs/cmake/fix_wheel_python_includes.cmake'}",
           f"-DSCENE_DECIDER_PYTHON_INCLUDES={includes}", "-DBUILD_TESTING=OFF", f"-DPython3_EXECUTABLE={sys.executable}"]
    ws = tmp_path / "ws"
    result = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-4000:]
    install = ws / "install"
    for exe in EXECUTABLES:
        assert (install / "scene_decider" / "lib" / "scene_decider" / exe).exists(), exe  # ros2 run location
    assert (install / "scene_decider" / "share" / "ament_index" / "resource_index" / "packages" / "scene_decider").exists()
    share = install / "scene_decider" / "share" / "scene_decider"
    assert (share / "config" / "fastdds_localhost.xml").is_file() and (share / "launch" / "scene_decider.launch.py").is_file()
    assert {p.name for p in (share / "config").iterdir()} >= {p.name for p in (REPO / "config").iterdir()}
    site = install / "scene_decider_msgs" / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    probe = subprocess.run(
        [sys.executable, "-c", "import scene_decider_msgs.msg as m; print(m.__file__); m.LaneChangeCommand()"],
        env=dict(env, PYTHONPATH=str(site),
                 LD_LIBRARY_PATH=f"{install / 'scene_decider_msgs' / 'lib'}{os.pathsep}{os.environ.get('LD_LIBRARY_PATH', '')}"),
        capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr
    assert str(install) in probe.stdout


# ------------------------------------------------------------------ package.xml against the imports

#: ROS packages the code imports that are not in the ament index here (not on PyPI; see platform-notes.md)
ROS_NOT_INSTALLED_HERE = {"launch", "launch_ros"}
#: third-party libraries that are NOT ROS packages: installed from PyPI by requirements.txt (a colcon
#: user installs them with pip too), so package.xml names only those with a rosdep key (numpy, yaml).
#: A new third-party import must be added here (or be a ROS package listed in package.xml).
PIP_ONLY = {
    "numpy": "numpy (package.xml: python3-numpy)", "yaml": "PyYAML (package.xml: python3-yaml)",
    "torch": "PyTorch", "torch_geometric": "PyG", "safetensors": "safetensors", "onnxruntime": "ONNX Runtime backend",
    "gymnasium": "the Gymnasium environments", "libsumo": "SUMO (eclipse-sumo)",
    "traci": "SUMO's TraCI", "sumolib": "SUMO tools", "sumo": "eclipse-sumo (SUMO_HOME)", "ray": "Ray Tune",
    "pandas": "evaluation tables", "scipy": "Welch t-tests", "matplotlib": "report figures", "tqdm": "progress bars",
    "mcap": "MCAP reader", "mcap_ros2": "MCAP ROS 2 decoder (tests)",
    "rosbags": "rosbag2 writer / reader", "shapely": "map matching", "foxglove": "foxglove-sdk live view",
    "websockets": "foxglove live view (tests)", "hypothesis": "property tests", "pytest": "tests",
    "catkin_pkg": "package.xml parsing (tests)", "google": "protobuf (foxglove messages, tests)",
    "tensorboard": "TensorBoard event files (the trainer writes them through torch; read back in tests)",
}
OWN = ({"scene_decider", "sumo_bridge"} | {p.stem for p in (REPO / "test").iterdir() if p.suffix == ".py" or p.is_dir()}
       | {p.stem for p in (REPO / "bench").glob("*.py")})  # test_benches.py imports the bench scripts


def _top_level_imports(files) -> dict[str, set[str]]:
    """top-level module -> the files importing it (absolute imports, at any depth in the file)."""
    import ast

    out: dict[str, set[str]] = {}
    for f in files:
        for node in ast.walk(ast.parse(f.read_text(), filename=str(f))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for n in names:
                out.setdefault(n.split(".")[0], set()).add(str(f.relative_to(REPO)))
    return out


def _ros_packages() -> set[str]:
    index = Path(sys.prefix) / "share" / "ament_index" / "resource_index" / "packages"
    return {p.name for p in index.iterdir()} | ROS_NOT_INSTALLED_HERE


def _classify(imports: dict[str, set[str]]) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(ROS package imports, unknown third-party imports) of an import map."""
    ros, unknown = {}, {}
    ros_pkgs = _ros_packages()
    for name, files in imports.items():
        if name in sys.stdlib_module_names or name in OWN or name == "__future__":
            continue
        if name in ros_pkgs:
            ros[name] = files
        elif name not in PIP_ONLY:
            unknown[name] = files
    return ros, unknown


def test_package_xml_declares_every_ros_package_the_code_imports():
    from catkin_pkg.package import parse_package

    pkg = parse_package(REPO / "package.xml")
    run_deps = {d.name for d in pkg.exec_depends} | {d.name for d in pkg.build_export_depends}
    test_deps = {d.name for d in pkg.test_depends}
    installed = [*sorted((REPO / "scene_decider").rglob("*.py")), *sorted((REPO / "sumo_bridge").rglob("*.py")),
                 *sorted((REPO / "launch").glob("*.py"))]
    ros, unknown = _classify(_top_level_imports(installed))
    assert not unknown, f"third-party imports neither ROS packages nor in PIP_ONLY: {unknown}"
    missing = {n: sorted(f) for n, f in ros.items() if n not in run_deps}
    assert not missing, f"package.xml lacks <depend>/<exec_depend> for {missing}"
    # every ROS run dependency is used (none stale); scene_decider_msgs and rclpy included
    ros_pkgs = _ros_packages()
    stale = {d for d in run_deps if d in ros_pkgs and d not in ros}
    assert not stale, f"package.xml depends on ROS packages the installed code does not import: {stale}"

    test_ros, test_unknown = _classify(_top_level_imports(sorted((REPO / "test").rglob("*.py"))))
    assert not test_unknown, f"test imports neither ROS packages nor in PIP_ONLY: {test_unknown}"
    missing = {n: sorted(f) for n, f in test_ros.items() if n not in run_deps | test_deps}
    assert not missing, f"package.xml lacks <test_depend> for {missing}"
    assert "ament_python" == pkg.get_build_type()


def test_the_fastdds_profile_is_installed_and_the_launch_file_uses_it():
    setup = (REPO / "setup.py").read_text()
    assert '"config/fastdds_localhost.xml"' in setup or "config/*.xml" in setup
    launch = (REPO / "launch" / "scene_decider.launch.py").read_text()
    assert "fastdds_localhost.xml" in launch and "FASTRTPS_DEFAULT_PROFILES_FILE" in launch


def _load_launch_file(monkeypatch):
    """launch/scene_decider.launch.py as a module, with launch and launch_ros (not installable here) replaced by
    stand-ins that keep what they are given: actions record their keyword arguments, ``LaunchConfiguration(name)``
    performs to ``context[name]``, ``LaunchDescription`` keeps its entities (``.entities``)."""
    import importlib.util
    import types

    class Recorded:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class LaunchConfiguration(Recorded):
        def perform(self, context):
            return context[self.args[0]]

    class LaunchDescription:
        def __init__(self, entities):
            self.entities = list(entities)

    names = {"launch": {"LaunchDescription": LaunchDescription},
             "launch.actions": {"DeclareLaunchArgument": Recorded, "OpaqueFunction": Recorded,
                                "SetEnvironmentVariable": Recorded},
             "launch.conditions": {"IfCondition": Recorded},
             "launch.substitutions": {"EnvironmentVariable": Recorded, "LaunchConfiguration": LaunchConfiguration,
                                      "PathJoinSubstitution": Recorded},
             "launch_ros": {}, "launch_ros.actions": {"Node": Recorded},
             "launch_ros.parameter_descriptions": {"ParameterValue": Recorded},
             "launch_ros.substitutions": {"FindPackageShare": Recorded}}
    for name, attrs in names.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attrs))
    spec = importlib.util.spec_from_file_location("scene_decider_launch", REPO / "launch" / "scene_decider.launch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _nodes(entities) -> dict[str, dict]:
    """executable -> the keyword arguments of the launch_ros Node that starts it."""
    return {e.kwargs["executable"]: e.kwargs for e in entities if "executable" in getattr(e, "kwargs", {})}


def test_the_launch_file_runs_each_scenarios_shipped_policy_unless_told(monkeypatch):
    """scenario:=highway started the Fast Lanes policy on Highway (review s9/install F9); closed_loop picks Graph-Q.
    Runs the launch file's own decider OpaqueFunction with the launch arguments (review s9/diff L3: the test
    passed with the old static decider Node)."""
    from scene_decider.deployed_policy import SCENARIO_POLICIES, shipped_policy

    launch = _load_launch_file(monkeypatch)
    description = launch.generate_launch_description()
    assert sorted(_nodes(description.entities)) == ["safety_gate", "sumo_bridge"]  # the decider: once args are known
    [opaque] = [e for e in description.entities if "function" in getattr(e, "kwargs", {})]

    def decider_policy(**arguments):
        [node] = opaque.kwargs["function"](arguments)
        params = [p for p in node.kwargs["parameters"] if isinstance(p, dict)]
        assert node.kwargs["executable"] == "decider" and len(params) == 1
        return params[0]["policy_path"]

    assert decider_policy(scenario="highway", policy_path="") == str(shipped_policy(SCENARIO_POLICIES["highway"]))
    assert decider_policy(scenario="fast_lanes", policy_path="") == str(shipped_policy(SCENARIO_POLICIES["fast_lanes"]))
    assert SCENARIO_POLICIES["highway"] != SCENARIO_POLICIES["fast_lanes"]
    assert decider_policy(scenario="highway", policy_path="/my/policy") == "/my/policy"
    with pytest.raises(ValueError, match="launch argument scenario must be one of fast_lanes, highway"):
        decider_policy(scenario="Highway", policy_path="")


def _setup_data_files() -> dict[str, list[str]]:
    """setup.py's data_files (install directory -> files), read by running it with setuptools.setup mocked."""
    import runpy
    from unittest import mock

    old = Path.cwd()
    os.chdir(REPO)  # setup.py globs relative paths, as setuptools runs it
    try:
        with mock.patch("setuptools.setup") as setup:
            runpy.run_path(str(REPO / "setup.py"), run_name="__main__")
    finally:
        os.chdir(old)
    return {d: list(f) for d, f in setup.call_args.kwargs["data_files"]}


def test_every_config_file_is_installed_into_share():
    """config/foxglove_layout.json, which the docs tell users to import, was missing from the install space
    (review s9/install F8)."""
    tracked = subprocess.run(["git", "ls-files", "config"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    assert "config/foxglove_layout.json" in tracked
    assert sorted(_setup_data_files()["share/scene_decider/config"]) == sorted(tracked)


def test_the_msgs_stamp_hashes_only_the_sources_of_msg_defs():
    """The first build writes msg_defs/scene_decider_msgs.egg-info/, which was in the hash: the first rerun of
    .ci/setup rebuilt the messages with nothing changed (review s9/install F7)."""
    listed = subprocess.run(["bash", str(REPO / ".ci" / "setup"), "--msgs-inputs"], cwd=REPO, capture_output=True,
                            text=True, timeout=60, check=True).stdout.split()
    tracked = subprocess.run(["git", "ls-files", "msg_defs"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    assert sorted(listed) == sorted(tracked)
