"""pip-installable build of the ROS 2 interface package scene_decider_msgs.

`pip install --no-build-isolation ./msg_defs` runs the normal upstream rosidl build
(CMakeLists.txt, rosidl_generate_interfaces) against the ROS 2 Jazzy wheels installed in the same
environment and installs the result into that environment's prefix (libraries in <prefix>/lib,
Python modules in site-packages, share/scene_decider_msgs with the .msg files and CMake config) —
the same approach the public ROS 2 wheels use. In a colcon workspace the same sources build with
`colcon build` and this file is not used (COLCON_IGNORE is not set here: colcon reads package.xml
and builds with ament_cmake).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

from setuptools import setup
from setuptools.command.build import build

HERE = Path(__file__).resolve().parent


def _cmake_build(stage: Path) -> None:
    import numpy

    prefix = sys.prefix
    build_dir = HERE / "build" / "cmake"
    env = dict(os.environ)
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[var] = os.pathsep.join(p for p in (prefix, env.get(var, "")) if p)
    env["PATH"] = os.pathsep.join((str(Path(sys.executable).parent), env.get("PATH", "")))
    py_includes = ";".join((sysconfig.get_paths()["include"], numpy.get_include()))
    cmake = shutil.which("cmake", path=env["PATH"]) or "cmake"
    configure = [
        cmake, "-S", str(HERE), "-B", str(build_dir),
        "-DCMAKE_BUILD_TYPE=Release",
        f"-DCMAKE_INSTALL_PREFIX={stage}",
        f"-DPython3_EXECUTABLE={sys.executable}",
        f"-DPYTHON_EXECUTABLE={sys.executable}",
        f"-DCMAKE_PROJECT_INCLUDE={HERE / 'cmake' / 'fix_wheel_python_includes.cmake'}",
        f"-DSCENE_DECIDER_PYTHON_INCLUDES={py_includes}",
        "-DBUILD_TESTING=OFF",
    ]
    if shutil.which("ninja", path=env["PATH"]):
        configure += ["-G", "Ninja"]
    for cmd in (configure, [cmake, "--build", str(build_dir), "--parallel", "2"],
                [cmake, "--install", str(build_dir)]):
        subprocess.run(cmd, check=True, env=env)


class BuildWithRosidl(build):
    """Run the CMake/rosidl build and add its install tree to the wheel as data files."""

    def run(self) -> None:
        stage = HERE / "build" / "stage"
        shutil.rmtree(stage, ignore_errors=True)
        _cmake_build(stage)
        # Installed tree -> wheel data (relative to the environment prefix).
        files: dict[str, list[str]] = {}
        for path in sorted(stage.rglob("*")):
            if path.is_file():
                rel_dir = str(path.parent.relative_to(stage))
                files.setdefault(rel_dir, []).append(str(path))
        self.distribution.data_files = sorted(files.items())
        super().run()


setup(
    name="scene-decider-msgs",
    version="0.1.0",
    description="ROS 2 messages of scene_decider (built with rosidl)",
    packages=[],
    cmdclass={"build": BuildWithRosidl},
    zip_safe=False,
)
