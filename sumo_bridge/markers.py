"""The scene graph as a ``visualization_msgs/MarkerArray``: vehicle boxes, lane lines, graph edges.

Published by the SUMO bridge on ``~/output/markers``; the road frame is x = s along the road [m],
y = lane index x :data:`LANE_WIDTH_VIS` [m]. Messages only (no rclpy).
"""
from __future__ import annotations

from builtin_interfaces.msg import Duration as DurationMsg
from visualization_msgs.msg import Marker, MarkerArray

from scene_decider.scene import Scene

LANE_WIDTH_VIS = 3.2  # [m] lateral spacing of lanes in the markers


def _color(r: float, g: float, b: float, a: float = 1.0):
    from std_msgs.msg import ColorRGBA

    return ColorRGBA(r=r, g=g, b=b, a=a)


_CLASS_COLORS = {0: (0.6, 0.6, 0.6), 1: (0.2, 0.4, 1.0), 2: (0.9, 0.5, 0.1), 3: (0.6, 0.2, 0.8)}


def scene_markers(scene: Scene, stamp, lane_width: float = LANE_WIDTH_VIS) -> MarkerArray:
    """Vehicle boxes, lane lines and the graph builder's vehicle edges, in the road frame.

    x = s along the road [m], y = lane index x ``lane_width``. Edges are those of
    :func:`scene_decider.graphs.build_graphs` (``all_close``: every vehicle and the agent to the
    leader and follower on its own, left and right lane), the graph Graph-Q sees.
    """
    from geometry_msgs.msg import Point

    import numpy as np

    from scene_decider.features import FeatureConfig, scene_features
    from scene_decider.graphs import GraphConfig, build_graphs

    frame = scene.frame_id
    lifetime = DurationMsg(sec=5)
    out = MarkerArray()
    clear = Marker(action=Marker.DELETEALL)
    clear.header.frame_id = frame
    clear.header.stamp = stamp
    out.markers.append(clear)

    def marker(ns: str, mid: int, mtype: int) -> Marker:
        m = Marker(ns=ns, id=mid, type=mtype, action=Marker.ADD, lifetime=lifetime, frame_locked=False)
        m.header.frame_id = frame
        m.header.stamp = stamp
        m.pose.orientation.w = 1.0
        return m

    ego = scene.ego
    boxes = [("ego", ego.s, ego.lane_index, ego.length, ego.width, (0.1, 0.8, 0.2))]
    boxes += [(v.id, v.s, v.lane_index, v.length, v.width, _CLASS_COLORS.get(int(v.vehicle_class), (1, 1, 1)))
              for v in scene.vehicles]
    for i, (vid, s, lane, length, width, rgb) in enumerate(boxes):
        m = marker("vehicles", i, Marker.CUBE)
        m.pose.position.x, m.pose.position.y, m.pose.position.z = float(s), lane * lane_width, 0.75
        m.scale.x, m.scale.y, m.scale.z = float(length), float(width), 1.5
        m.color = _color(*rgb)
        m.text = vid
        out.markers.append(m)
    lanes = marker("lanes", 0, Marker.LINE_LIST)
    lanes.scale.x = 0.1
    lanes.color = _color(0.8, 0.8, 0.8, 0.6)
    d = FeatureConfig().d_max
    for lane in scene.lanes:
        a = ego.s + lane.distance_to_start
        b = ego.s + (lane.distance_to_end if lane.distance_to_end is not None else d)
        for side in (-0.5, 0.5):
            y = (lane.index + side) * lane_width
            lanes.points += [Point(x=float(max(a, ego.s - d)), y=y), Point(x=float(min(b, ego.s + d)), y=y)]
    out.markers.append(lanes)
    feats = scene_features(scene)
    if len(feats.vehicles):
        g = build_graphs(feats.vehicles, np.array([len(feats.vehicles)]), None, None, GraphConfig(), d)
        pos = [(ego.s, ego.lane_index)] + [(ego.s + r[0] * d, ego.lane_index + round(float(r[2])))
                                           for r in feats.vehicles]
        edges = marker("graph", 0, Marker.LINE_LIST)
        edges.scale.x = 0.15
        edges.color = _color(1.0, 0.9, 0.1, 0.8)
        for src, dst in zip(g.src.tolist(), g.dst.tolist(), strict=True):
            if src < dst:  # each undirected pair once; self-loops skipped
                for n in (src, dst):
                    edges.points.append(Point(x=float(pos[n][0]), y=pos[n][1] * lane_width, z=1.6))
        out.markers.append(edges)
    return out
