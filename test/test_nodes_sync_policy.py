"""sync_policy latest_map on real DDS: lanes and signs published once (latched), vehicles + ego at the
perception rate; the decider forms scenes from the latched map and decides (exact would never match)."""
from __future__ import annotations

from scene_decider_msgs.msg import LaneChangeCommand as Cmd

from node_harness import RosPeer, make_policy, simple_scene, start_decider, stop
from scene_decider.nodes.convert import INPUT_TYPES, scene_to_messages, seconds_to_stamp
from scene_decider.nodes.qos import MAP_PUB_QOS

PROPOSAL = "/decider/output/proposal"


def test_decider_decides_on_a_latched_map_under_latest_map(ros_env, ros_context, tmp_path):
    """latest_map decides; under exact the same inputs never form a scene (the map's stamp never matches)."""
    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    peer = RosPeer(ros_context, inputs={"vehicles": "/test/vehicles", "ego": "/test/ego"})
    maps = {t: peer.node.create_publisher(INPUT_TYPES[t], f"/test/{t}", MAP_PUB_QOS) for t in ("lanes", "signs")}
    t0 = peer.now()
    msgs = scene_to_messages(simple_scene(t0))
    for t, pub in maps.items():  # once, before the decider exists: it gets them because they are latched
        pub.publish(getattr(msgs, t))
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy), sync_policy="latest_map", map_max_age=60.0)
    proposals = peer.listen(PROPOSAL)
    try:
        peer.wait_matched([decider], outputs=(PROPOSAL,))
        peer.wait_for("map subscriptions", lambda: all(p.get_subscription_count() > 0 for p in maps.values()),
                      procs=(decider,))
        answered = None
        deadline = peer.now() + 60.0
        while answered is None:  # objects every 0.25 s (the map never again) until a scene is decided
            assert peer.now() < deadline, "no proposal within 60 s"
            stamp = peer.now()
            peer.publish_scene(simple_scene(stamp), order=("vehicles", "ego"))
            peer.spin(0.25)
            answered = next((p for p in proposals if p.header.stamp == seconds_to_stamp(stamp)), None)
        assert answered.action == Cmd.LEFT and answered.reason == Cmd.REASON_NONE, answered.reason_text

    finally:
        peer.close()
        stop(decider)


def test_exact_policy_never_matches_a_latched_map(ros_env, ros_context, tmp_path):
    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    peer = RosPeer(ros_context, inputs={"vehicles": "/test/vehicles", "ego": "/test/ego"})
    maps = {t: peer.node.create_publisher(INPUT_TYPES[t], f"/test/{t}", MAP_PUB_QOS) for t in ("lanes", "signs")}
    msgs = scene_to_messages(simple_scene(peer.now()))
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy))
    proposals = peer.listen(PROPOSAL)
    try:
        peer.wait_matched([decider], outputs=(PROPOSAL,))
        peer.wait_for("map subscriptions", lambda: all(p.get_subscription_count() > 0 for p in maps.values()),
                      procs=(decider,))
        for t, pub in maps.items():
            pub.publish(getattr(msgs, t))
        for _ in range(8):  # 2 s of objects
            peer.publish_scene(simple_scene(peer.now()), order=("vehicles", "ego"))
            peer.spin(0.25)
        assert not [p for p in proposals if p.reason == Cmd.REASON_NONE]
    finally:
        peer.close()
        stop(decider)
