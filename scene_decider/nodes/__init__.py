"""ROS 2 nodes of scene_decider: thin adapters between scene_decider_msgs and the ROS-free core.

Modules:
    convert       messages <-> :class:`scene_decider.scene.Scene`, validation of incoming messages
    input_topics  the names of the four input topics (no ROS imports)
    sync          matching of the four input topics into one scene per stamp (no rclpy)
    common        QoS profiles, parameter declaration, meters, diagnostics, main() shared by all nodes
    decider       lifecycle node: object lists -> policy -> LaneChangeCommand proposal
    safety_gate   proposal -> RSS and plausibility checks -> gated LaneChangeCommand, watchdog
    bag_record    input topics -> rosbag2-compatible MCAP
    bag_replay    MCAP -> topics (recorded speed or as fast as possible)
    closed_loop   bridge + decider + gate as processes on a Fast Lanes scenario, metrics
"""
