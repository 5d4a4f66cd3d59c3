"""scene_decider: learned tactical lane-change decisions over scene representations.

The core modules (scene, features, graphs, models, training, evaluation, policy) import no rclpy;
the ROS 2 nodes live in ``scene_decider.nodes`` and are thin adapters over the core.
"""

__version__ = "0.1.0"
