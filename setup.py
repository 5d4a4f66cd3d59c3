"""ament_python package scene_decider (also a normal pip package: see pyproject.toml)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "scene_decider"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["scene_decider", "scene_decider.*", "sumo_bridge", "sumo_bridge.*"]),
    package_data={"scene_decider": ["policies/*/*", "schema/*.json"], "sumo_bridge": ["data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # parameter files, the Fast DDS profile, the Foxglove layout users import (docs/integration.md)
        (f"share/{PACKAGE}/config", [*glob("config/*.yaml"), "config/fastdds_localhost.xml",
                                     "config/foxglove_layout.json"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
    ],
    zip_safe=True,
    maintainer="scene_decider developers",
    maintainer_email="scene-decider@example.com",
    description="Learned tactical lane-change decisions over scene representations (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "decider = scene_decider.nodes.decider:main",
            "safety_gate = scene_decider.nodes.safety_gate:main",
            "sumo_bridge = sumo_bridge.node:main",
            "closed_loop = scene_decider.nodes.closed_loop:main",
            "bag_record = scene_decider.nodes.bag_record:main",
            "bag_replay = scene_decider.nodes.bag_replay:main",
            "live_view = scene_decider.nodes.live_view:main",
            "scene-decider = scene_decider.cli:main",
        ],
    },
)
