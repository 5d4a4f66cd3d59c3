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
    site = install / "scene_decider_msgs" / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    probe = subprocess.run(
        [sys.executable, "-c", "import scene_decider_msgs.msg as m; print(m.__file__); m.LaneChangeCommand()"],
        env=dict(env, PYTHONPATH=str(site),
                 LD_LIBRARY_PATH=f"{install / 'scene_decider_msgs' / 'lib'}{os.pathsep}{os.environ.get('LD_LIBRARY_PATH', '')}"),
        capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr
    assert str(install) in probe.stdout
