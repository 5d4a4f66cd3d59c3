"""The decider's four input topics, relative to its input namespace (no ROS imports: the closed-loop
orchestrator and the live view name them before any ROS environment is set up).

The order is that of :class:`scene_decider.nodes.convert.SceneMessages` (vehicles, lanes, signs, ego).
"""
INPUT_TOPICS = ("vehicles", "lanes", "signs", "ego")
