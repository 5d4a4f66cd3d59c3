"""SUMO side of scene_decider: scenarios, simulation, Gymnasium environments, agents, data collection.

Importing this package registers the Gymnasium ids ``SceneDecider/Highway-v0`` and
``SceneDecider/FastLanes-v0`` (see :mod:`sumo_bridge.registration`). Nothing here imports rclpy
except the ROS bridge node, ``sumo_bridge.node``; libsumo is imported only when a simulation starts.
"""
from sumo_bridge.registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "register_envs"]
