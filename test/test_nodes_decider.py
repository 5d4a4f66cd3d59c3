"""The decider as a real process over real DDS: bad input never crashes it and yields KEEP + a diagnostic;
a missing or corrupt model file fails configure with a message naming the file; with use_sim_time the
missing-input KEEP and /diagnostics do not depend on /clock; restarts and re-activation decide again."""
from __future__ import annotations

import dataclasses
import math
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.srv import DescribeParameters
from scene_decider_msgs.msg import LaneChangeCommand as Cmd
from scene_decider_msgs.msg import Vehicle

from node_harness import (STARTUP_TIMEOUT, RosPeer, car, log_text, make_policy, simple_scene, stamp_of,
                          start_decider, stop)
from scene_decider.nodes.convert import seconds_to_stamp, stamp_to_seconds
from scene_decider.scene import Lane

PROPOSAL = "/decider/output/proposal"


def _set_vehicles(n: int):
    def mutate(m):
        m["vehicles"].vehicles = [Vehicle(id=f"x{i}", vehicle_class=1, s=float(i % 160), lane_index=i % 3, speed=5.0,
                                          length=4.0, width=1.8) for i in range(n)]
    return mutate


def _field(topic: str, index: int | None, name: str, value):
    def mutate(m):
        obj = m[topic]
        if index is not None:
            obj = getattr(obj, topic)[index]
        setattr(obj, name, value)
    return mutate


def _empty(m):
    m["vehicles"].vehicles, m["lanes"].lanes, m["signs"].signs = [], [], []


def _frame(m):
    for msg in m.values():
        msg.header.frame_id = "map"


BAD_INPUTS = [
    # (name, mutate, expected text in reason_text)
    ("nan speed", _field("vehicles", 0, "speed", math.nan), "vehicles[0].speed must be finite"),
    ("inf position", _field("vehicles", 1, "s", math.inf), "vehicles[1].s must be finite"),
    ("nan ego speed", _field("ego", None, "speed", math.nan), "ego.speed must be finite"),
    ("inf lane end", _field("lanes", 2, "distance_to_end", -math.inf), "lanes[2].distance_to_end"),
    ("negative length", _field("vehicles", 0, "length", -4.5), "vehicles[0].length must be > 0"),
    ("unknown class", _field("vehicles", 1, "vehicle_class", 42), "vehicles[1].vehicle_class 42 is unknown"),
    ("wrong frame", _frame, "frame_id is 'map', expected 'road'"),
    ("empty lists", _empty, "ego.lane_index 1 is not in lanes"),
    ("2,000 objects", _set_vehicles(2_000), "exceed the limit of 1000"),
]


def test_bad_input_never_crashes_the_decider_and_yields_keep_plus_diagnostic(ros_env, ros_context, tmp_path):
    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy), input_timeout=1.0, action_mask="none")
    t = RosPeer(ros_context)
    proposals = t.listen(PROPOSAL)
    try:
        t.wait_matched((decider,), outputs=(PROPOSAL,))
        # configure logs the resolved topics (a remap that matched nothing would show here)
        t.wait_for("the resolved topics in the log", lambda: "vehicles <- /test/vehicles" in log_text(decider)
                   and f"proposal -> {PROPOSAL}" in log_text(decider), 30.0, (decider,))
        # stale stamps first (each newer than the one before, all 2 s older than the clock)
        t.prime(proposals, (decider,), make_scene=lambda: simple_scene(t.now() - 2.0))
        stale = [p for p in proposals if "max_input_age" in p.reason_text]
        assert stale and all((p.action, p.reason) == (Cmd.KEEP, Cmd.REASON_DECIDER_FALLBACK) for p in stale)
        assert "s old (max_input_age 0.5 s)" in stale[-1].reason_text

        def proposal_for(stamp: float) -> Cmd:
            t.wait_for(f"a proposal for {stamp}", lambda: any(stamp_of(p) == stamp for p in proposals), 30.0,
                       (decider,))
            return next(p for p in proposals if stamp_of(p) == stamp)

        def send(mutate=None, stamp=None, order=("vehicles", "lanes", "signs", "ego")) -> Cmd:
            scene = simple_scene(t.now() if stamp is None else stamp, vehicles=(car("a", 150.0, 0), car("b", 60.0, 2)))
            scene = dataclasses.replace(scene, lanes=scene.lanes[:2] + (Lane(2, True, distance_to_end=300.0),))
            t.publish_scene(scene, mutate=mutate, order=order)
            return proposal_for(stamp_to_seconds(seconds_to_stamp(scene.stamp)))

        def diagnostic_with(text: str) -> DiagnosticStatus:
            t.wait_for(f"a WARN diagnostic with {text!r}",
                       lambda: any(d.level == DiagnosticStatus.WARN and text in d.message for d in t.diagnostics),
                       30.0, (decider,))
            return next(d for d in t.diagnostics if d.level == DiagnosticStatus.WARN and text in d.message)

        diagnostic_with("stale_input")
        # stale input keeps the diagnostics WARN (not back to OK after a second)
        n = len(t.diagnostics)
        for _ in range(12):
            t.publish_scene(simple_scene(t.now() - 2.0))
            t.spin(0.2)
        assert all(d.level == DiagnosticStatus.WARN for d in t.diagnostics[n:] if d.name.startswith("/decider"))
        assert len(t.diagnostics) > n
        good = send()
        assert (good.action, good.reason) == (Cmd.LEFT, Cmd.REASON_NONE), good.reason_text
        for name, mutate, text in BAD_INPUTS:
            cmd = send(mutate)
            assert (cmd.action, cmd.reason) == (Cmd.KEEP, Cmd.REASON_DECIDER_FALLBACK), name
            assert text in cmd.reason_text, (name, cmd.reason_text)
            diagnostic_with(text)
            assert decider.poll() is None, name
            again = send()  # and the next good input is decided normally
            assert (again.action, again.reason) == (Cmd.LEFT, Cmd.REASON_NONE), (name, again.reason_text)

        # 10,000 objects (~700 kB): over best-effort sensor QoS a message that large may be dropped in
        # transit (UDP fragments); either way the decider answers KEEP with a diagnostic and lives on
        n = len(proposals)
        for _ in range(5):
            scene = simple_scene(t.now())
            t.publish_scene(scene, mutate=_set_vehicles(10_000))
            end = time.monotonic() + 1.5
            while time.monotonic() < end and not any("10000 vehicles" in p.reason_text for p in proposals[n:]):
                t.spin(0.05)
            if any("10000 vehicles" in p.reason_text for p in proposals[n:]):
                break
        big = [p for p in proposals[n:] if p.reason_text and ("10000 vehicles" in p.reason_text
                                                               or "missing vehicles" in p.reason_text)]
        assert big and all(p.action == Cmd.KEEP and p.reason == Cmd.REASON_DECIDER_FALLBACK for p in big), \
            [p.reason_text for p in proposals[n:]]
        diagnostic_with("10000 vehicles" if "10000 vehicles" in big[0].reason_text else "missing vehicles")
        assert decider.poll() is None
        assert send().action == Cmd.LEFT

        # reordered stamps (older than the previous scene)
        newest = t.now()
        assert send(stamp=newest).action == Cmd.LEFT
        older = newest - 0.1
        cmd = send(stamp=older, order=("ego", "signs", "lanes", "vehicles"))
        assert (cmd.action, cmd.reason) == (Cmd.KEEP, Cmd.REASON_DECIDER_FALLBACK)
        assert "is not newer than the previous scene's" in cmd.reason_text
        diagnostic_with("reordered_input")

        # missing input: only three of the four topics -> KEEP after input_timeout
        n = len(proposals)
        scene = simple_scene(t.now())
        t.publish_scene(scene, order=("vehicles", "lanes", "ego"))
        t.wait_for("the missing-input fallback", lambda: any("missing signs" in p.reason_text for p in proposals[n:]),
                   30.0, (decider,))
        diagnostic_with("missing signs")

        # all four arrive, but with unusable stamps: the missing-input text says they were dropped, not just missing
        # (outside review 2026-12-15: it read "missing vehicles, lanes, signs, ego" although all four arrived)
        def bad_nanosec(msgs):
            for m in msgs.values():
                m.header.stamp.nanosec = 1_000_000_000

        n = len(proposals)
        t.publish_scene(simple_scene(t.now()), mutate=bad_nanosec)
        t.wait_for("the missing-input fallback after dropped inputs",
                   lambda: any("dropped for their stamps" in p.reason_text for p in proposals[n:]), 30.0, (decider,))
        keep = next(p for p in proposals[n:] if "dropped for their stamps" in p.reason_text)
        assert "input message(s) dropped" in keep.reason_text and "nanosec 1000000000" in keep.reason_text, keep.reason_text

        d = t.diagnostics[-1]
        values = {kv.key: kv.value for kv in d.values}
        assert int(values["fallbacks invalid_input"]) >= len(BAD_INPUTS)
        assert int(values["fallbacks reordered_input"]) == 1 and int(values["fallbacks missing_input"]) >= 1
        assert int(values["decisions"]) >= len(BAD_INPUTS) + 2
        assert float(values["rate vehicles [Hz]"]) > 0 and values["decision latency p50 [ms]"] != "n/a"
        assert decider.poll() is None
    finally:
        t.close()
        stop(decider)


#: requests that may be sent again when no answer came (they change nothing)
IDEMPOTENT = (GetState.Request, DescribeParameters.Request)


def _call(t: RosPeer, client, request, proc, timeout=STARTUP_TIMEOUT, resend_s: float = 5.0):
    """Call a service of ``proc`` and wait for its answer. A server that has not yet matched this
    client's response reader drops the answer ("failed to send response (timeout)", seen on a loaded
    machine), so a read-only request is sent again every ``resend_s`` until answered."""
    t.wait_for(f"service {client.srv_name}", lambda: client.service_is_ready(), timeout, (proc,))
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while isinstance(request, IDEMPOTENT) and time.monotonic() + resend_s < deadline:
        try:
            t.wait_for(f"answer of {client.srv_name}", future.done, resend_s, (proc,))
            return future.result()
        except AssertionError:
            if proc.poll() is not None:
                raise
            future = client.call_async(request)
    t.wait_for(f"answer of {client.srv_name}", future.done, max(1.0, deadline - time.monotonic()), (proc,))
    return future.result()


def _lifecycle_ready(t: RosPeer, get, proc) -> None:
    """One answered get_state: the service path works both ways before a non-repeatable request."""
    _call(t, get, GetState.Request(), proc)


@pytest.mark.parametrize("problem", ["missing", "corrupt_json", "corrupt_weights", "bad_gate_params_file",
                                     "missing_gate_params_file"])
def test_missing_or_corrupt_model_fails_configure_naming_the_file(problem, ros_env, ros_context, tmp_path):
    """A broken model file or gate parameter file (the mask's) fails configure, naming it (a bad action_mask value
    ends the node at start-up: test_nodes_params.py)."""
    policy = make_policy(tmp_path / "policy")
    extra = {}
    if problem == "missing":
        path, bad_file = tmp_path / "no_such_policy", tmp_path / "no_such_policy"
    elif problem == "corrupt_json":
        path, bad_file = policy, policy / "policy.json"
        bad_file.write_text('{"format": "scene_decider.policy", "version": 1, "model": {')
    elif problem == "corrupt_weights":
        path, bad_file = policy, policy / "policy.safetensors"
        bad_file.write_bytes(b"\x00garbage" * 100)
    else:
        path, bad_file = policy, tmp_path / "gate.param.yaml"
        if problem == "bad_gate_params_file":
            bad_file.write_text("/**:\n  ros__parameters:\n    rss:\n      ego:\n        brake_min: hard\n")
        extra = {"gate_params_file": str(bad_file)}
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="false", policy_path=str(path), **extra)
    t = RosPeer(ros_context)
    try:
        change = t.node.create_client(ChangeState, "/decider/change_state")
        get = t.node.create_client(GetState, "/decider/get_state")
        assert _call(t, get, GetState.Request(), decider).current_state.id == State.PRIMARY_STATE_UNCONFIGURED
        result = _call(t, change, ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE)),
                       decider)
        assert result.success is False
        assert _call(t, get, GetState.Request(), decider).current_state.id == State.PRIMARY_STATE_UNCONFIGURED
        t.wait_for("the error in the log", lambda: "configure failed" in log_text(decider), 30.0, (decider,))
        line = next(ln for ln in log_text(decider).splitlines() if "configure failed" in ln)
        assert str(bad_file) in line, line
        assert decider.poll() is None  # the node lives on, unconfigured
    finally:
        t.close()
        stop(decider)


def test_configure_and_activate_through_the_lifecycle_services(ros_env, ros_context, tmp_path):
    policy = make_policy(tmp_path / "policy", action=Cmd.RIGHT)
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="false", policy_path=str(policy))
    t = RosPeer(ros_context)
    proposals = t.listen(PROPOSAL)
    try:
        change = t.node.create_client(ChangeState, "/decider/change_state")
        get = t.node.create_client(GetState, "/decider/get_state")
        _lifecycle_ready(t, get, decider)
        for transition, state in ((Transition.TRANSITION_CONFIGURE, State.PRIMARY_STATE_INACTIVE),
                                  (Transition.TRANSITION_ACTIVATE, State.PRIMARY_STATE_ACTIVE)):
            assert _call(t, change, ChangeState.Request(transition=Transition(id=transition)), decider).success
            assert _call(t, get, GetState.Request(), decider).current_state.id == state
        t.wait_matched((decider,), outputs=(PROPOSAL,))
        t.prime(proposals, (decider,))
        # parameters: described, ranges and read_only enforced
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        describe = t.node.create_client(DescribeParameters, "/decider/describe_parameters")
        desc = _call(t, describe, DescribeParameters.Request(names=["max_input_age", "policy_path"]), decider)
        assert "[s]" in desc.descriptors[0].description and desc.descriptors[0].floating_point_range
        assert desc.descriptors[1].read_only
        setp = t.node.create_client(SetParameters, "/decider/set_parameters")

        def set_param(name, value):
            v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value) if isinstance(value, float) \
                else ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
            return _call(t, setp, SetParameters.Request(parameters=[Parameter(name=name, value=v)]),
                         decider).results[0]
        assert not set_param("max_input_age", -1.0).successful
        assert not set_param("policy_path", "/elsewhere").successful
        assert set_param("max_input_age", 2.0).successful
        assert proposals[-1].action == Cmd.RIGHT and list(proposals[-1].q_values) == [0.0, 0.0, 1.0]
        assert proposals[-1].confidence == pytest.approx(math.e / (2 + math.e), rel=1e-5)
        # deactivated: no more proposals
        assert _call(t, change, ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE)),
                     decider).success
        n = len(proposals)
        t.publish_scene(simple_scene(t.now()))
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            t.spin(0.05)
        assert len(proposals) == n
    finally:
        t.close()
        stop(decider)


def test_onnxruntime_backend_matches_torch(tmp_path):
    """backend:=onnxruntime runs the same network (exported at configure) on the same features."""
    import numpy as np

    from scene_decider.nodes.decider import OnnxRuntimePolicy, load_checked_policy, probe_scenes

    torch_policy = load_checked_policy(make_policy(tmp_path / "policy", seed=5))
    ort_policy = OnnxRuntimePolicy(torch_policy)
    for scene in probe_scenes() + [simple_scene(0.0, vehicles=(car("x", 130.0, 2), car("y", 95.0, 0, speed=3.0)))]:
        a_t, q_t = torch_policy(scene)
        a_o, q_o = ort_policy(scene)
        assert a_o == a_t and np.allclose(q_o, q_t, atol=1e-5), (q_o, q_t)


def test_action_mask_proposes_what_the_gate_check_approves(ros_env, ros_context, tmp_path):
    """action_mask (default gate+lane_end): a policy that always wants LEFT proposes KEEP where the gate's own check
    rejects LEFT (no lane there; a car beside the ego), says why in reason_text, and LEFT where it is free."""
    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy))
    t = RosPeer(ros_context)
    proposals = t.listen(PROPOSAL)
    try:
        t.wait_matched((decider,), outputs=(PROPOSAL,))
        t.wait_for("the mask in the log", lambda: "action mask gate+lane_end: gate parameters from" in log_text(decider),
                   30.0, (decider,))
        # checked with the floors over the shipped gate file's values (2 m, 4 s) and the 150 m lane-end exit
        assert "min_distance 2.0 m, min_time_between_changes 4.0 s, lane-end exit 150.0 m" in log_text(decider)

        def decide(scene) -> Cmd:
            t.publish_scene(scene)
            stamp = stamp_to_seconds(seconds_to_stamp(scene.stamp))
            t.wait_for(f"a proposal for {stamp}", lambda: any(stamp_of(p) == stamp for p in proposals), 30.0,
                       (decider,))
            return next(p for p in proposals if stamp_of(p) == stamp)

        top = decide(simple_scene(t.now(), ego_lane=2))  # no lane 3
        assert (top.action, top.reason) == (Cmd.KEEP, Cmd.REASON_NONE), top.reason_text
        assert "argmax LEFT rejected by the gate check" in top.reason_text and "NO_TARGET_LANE" in top.reason_text
        beside = decide(simple_scene(t.now() + 0.01, vehicles=(car("side", 100.0, 2),)))
        assert beside.action == Cmd.KEEP and "UNSAFE" in beside.reason_text, beside.reason_text
        free = decide(simple_scene(t.now() + 0.02))
        assert (free.action, free.reason_text) == (Cmd.LEFT, ""), free.reason_text
        # the change just let through counts as the gate's last change: the next LEFT waits min_time_between_changes
        soon = decide(simple_scene(t.now() + 0.03))
        assert soon.action == Cmd.KEEP and "CHANGE_IN_PROGRESS" in soon.reason_text, soon.reason_text
        # a 30 m road train is valid input beyond the policy's training range (lengths <= 14.5 m): the policy
        # reads it clipped, and /diagnostics and the log say so
        decide(simple_scene(t.now() + 0.04, vehicles=(car("road-train", 40.0, 0, length=30.0),)))
        key = "decisions with inputs outside the training range"

        def outside_counts() -> dict:
            kvs = [{v.key: v.value for v in d.values} for d in t.diagnostics if d.name.startswith("/decider")]
            return next((kv for kv in reversed(kvs) if kv.get(key, "0") != "0"), {})

        t.wait_for("the clipped input on /diagnostics", lambda: outside_counts(), 30.0, (decider,))
        assert outside_counts()[key] == "1"
        assert outside_counts()["last inputs outside the training range"] == "vehicle length x1"
        assert "training range: vehicle length x1 (the policy reads them clipped" in log_text(decider)
        # eight lanes (the policy has seen at most four: lane offsets -3..3): a car six lanes to the left is
        # read as it is, unclipped, and reported as such
        wide = simple_scene(t.now() + 0.05, ego_lane=0, n_lanes=8, vehicles=(car("far", 120.0, 6),))
        decide(wide)
        t.wait_for("the unclipped input on /diagnostics", lambda: outside_counts().get(key) == "2", 30.0, (decider,))
        assert "vehicle dl (not clipped) x1" in outside_counts()["last inputs outside the training range"]
        assert decider.poll() is None
    finally:
        t.close()
        stop(decider)


NO_SET = "no complete input set"


def test_sim_time_without_clock_restarts_and_reactivation(ros_env, ros_context, tmp_path):
    """use_sim_time:=true. No /clock at all, then a /clock that stops: the missing-input KEEP and /diagnostics come
    anyway (their timers are on the steady clock; input_timeout is wall time). Two fallback kinds within a second
    are both logged. A simulation restart (stamps and /clock 490 s back) is answered with KEEP once and then
    decided again. After deactivate + activate a set older than the last one decided is decided (not reordered)."""
    from rosgraph_msgs.msg import Clock as ClockMsg

    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy),
                            use_sim_time="true", input_timeout=0.5, action_mask="none")
    t = RosPeer(ros_context)
    proposals = t.listen(PROPOSAL)
    sim: dict = {"now": None, "pub": None}

    def tick() -> None:  # the simulation's /clock while sim["now"] is set
        if sim["now"] is not None:
            sim["pub"].publish(ClockMsg(clock=seconds_to_stamp(sim["now"])))

    t.node.create_timer(0.02, tick)

    def exact(x: float) -> float:
        return stamp_to_seconds(seconds_to_stamp(x))

    def answers(stamp: float, since: int = 0) -> list[Cmd]:
        return [p for p in proposals[since:] if stamp_of(p) == stamp and NO_SET not in p.reason_text]

    def until_decided(first: float, tries: int = 240, clock: bool = True) -> list[Cmd]:
        """Scenes stamped first, first + 50 ms, ... (further apart than sync_tolerance, so that no set mixes two
        scenes) every 0.25 s until one is decided; the answers in order. With ``clock`` /clock runs 20 ms ahead of
        each scene (the decider accepts stamps up to max_future_stamp, 50 ms, ahead of its clock)."""
        got: list[Cmd] = []
        since = len(proposals)  # answers to this call's scenes only
        for k in range(tries):
            stamp = exact(first + 0.05 * k)
            if clock:
                sim["now"] = stamp + 0.02
            t.publish_scene(simple_scene(stamp))
            end = time.monotonic() + 0.25
            while time.monotonic() < end and not answers(stamp, since):
                t.spin(0.01)
            got += answers(stamp, since)
            if got and got[-1].reason == Cmd.REASON_NONE:
                return got
            assert decider.poll() is None, log_text(decider)[-3000:]
        raise AssertionError(f"no decision in {tries} scenes: {[p.reason_text for p in got]}\n{log_text(decider)[-3000:]}")

    def decider_diagnostics() -> list[DiagnosticStatus]:
        return [d for d in t.diagnostics if d.name.startswith("/decider")]

    try:
        t.wait_matched((decider,), outputs=(PROPOSAL,))
        # 1. no /clock publisher at all: ROS time never starts, the steady timers run
        t.wait_for("the missing-input KEEP without /clock", lambda: any(NO_SET in p.reason_text for p in proposals),
                   60.0, (decider,))
        keep = next(p for p in proposals if NO_SET in p.reason_text)
        assert (keep.action, keep.reason) == (Cmd.KEEP, Cmd.REASON_DECIDER_FALLBACK)
        assert "missing vehicles, lanes, signs, ego" in keep.reason_text, keep.reason_text
        t.wait_for("/diagnostics without /clock", lambda: any(d.level == DiagnosticStatus.WARN and NO_SET in d.message
                                                             for d in decider_diagnostics()), 30.0, (decider,))
        # 2. simulation time 500 s: decided
        sim["pub"] = t.node.create_publisher(ClockMsg, "/clock", 10)
        decided = until_decided(500.0)[-1]
        assert decided.action == Cmd.LEFT
        # two fallback kinds within a second: an invalid set, then a set older than it
        for k in range(40):  # (a scene that arrives before its /clock is dropped as from the future: send again)
            newest = exact(stamp_of(decided) + 0.1 * (k + 1))
            sim["now"] = newest + 0.02
            t.spin(0.1)
            t.publish_scene(simple_scene(newest), mutate=_field("ego", None, "speed", math.nan))
            end = time.monotonic() + 0.5
            while time.monotonic() < end and not answers(newest):
                t.spin(0.01)
            if answers(newest):
                break
        assert answers(newest), log_text(decider)[-3000:]
        assert "ego.speed must be finite" in answers(newest)[0].reason_text
        older = exact(newest - 0.05)
        t.publish_scene(simple_scene(older))
        t.wait_for("the reordered_input KEEP", lambda: bool(answers(older)), 30.0, (decider,))
        assert "is not newer than the previous scene's" in answers(older)[0].reason_text
        t.wait_for("both kinds in the log", lambda: "KEEP fallback (invalid_input)" in log_text(decider)
                   and "KEEP fallback (reordered_input)" in log_text(decider), 30.0, (decider,))
        # 3. the simulation restarts: stamps and /clock 490 s back -> one KEEP that says so, then decisions
        got = until_decided(10.0)
        restarts = [p for p in got if "a restart of the inputs" in p.reason_text]
        assert len(restarts) == 1, [p.reason_text for p in got]
        assert all((p.action, p.reason) == (Cmd.KEEP, Cmd.REASON_DECIDER_FALLBACK) for p in got[:-1])
        assert got[-1].action == Cmd.LEFT and stamp_of(got[-1]) > stamp_of(restarts[0])
        assert "jumped back 490." in restarts[0].reason_text and "restart_jump 1.0 s" in restarts[0].reason_text
        t.wait_for("the restart in the log", lambda: "inputs restarted: input stamps and the node clock jumped back"
                   in log_text(decider), 30.0, (decider,))
        t.wait_for("the restart on /diagnostics", lambda: any({v.key: v.value for v in d.values}.get("input restarts")
                                                              == "1" for d in decider_diagnostics()), 30.0, (decider,))
        # 4. deactivate + activate: the synchronizer starts over, so a set older than the last decided one
        # (by 0.175 s: not a restart, and still fresh on the clock) is decided, not reordered
        last = stamp_of(got[-1])
        change = t.node.create_client(ChangeState, "/decider/change_state")
        for transition in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE):
            assert _call(t, change, ChangeState.Request(transition=Transition(id=transition)), decider).success
        again = until_decided(last - 0.175, tries=3, clock=False)
        assert len(again) == 1 and again[0].action == Cmd.LEFT, [p.reason_text for p in again]
        # 5. /clock stops (and the inputs with it): the missing-input KEEP and /diagnostics still come
        sim["now"] = None
        n, n_diag = len(proposals), len(decider_diagnostics())
        t.wait_for("the missing-input KEEP after /clock stopped", lambda: any(NO_SET in p.reason_text
                                                                             for p in proposals[n:]), 30.0, (decider,))
        t.wait_for("/diagnostics after /clock stopped", lambda: len(decider_diagnostics()) >= n_diag + 2, 30.0,
                   (decider,))
        assert stamp_of(next(p for p in proposals[n:] if NO_SET in p.reason_text)) == pytest.approx(last + 0.02)
        assert decider.poll() is None
    finally:
        t.close()
        stop(decider)


def test_latest_map_names_map_max_age_when_the_only_map_is_too_old(ros_env, ros_context, tmp_path):
    """sync_policy latest_map with a latched map 30 s older than the scenes: no set forms, and the missing-input
    KEEP says the map is older than map_max_age (not that stamps do not match within sync_tolerance)."""
    from scene_decider.nodes.convert import INPUT_TYPES, scene_to_messages
    from scene_decider.nodes.qos import MAP_PUB_QOS

    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    peer = RosPeer(ros_context, inputs={"vehicles": "/test/vehicles", "ego": "/test/ego"})
    maps = {t: peer.node.create_publisher(INPUT_TYPES[t], f"/test/{t}", MAP_PUB_QOS) for t in ("lanes", "signs")}
    old = scene_to_messages(simple_scene(peer.now() - 30.0))
    for t, pub in maps.items():
        pub.publish(getattr(old, t))
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy),
                            sync_policy="latest_map", map_max_age=1.0, input_timeout=0.5)
    proposals = peer.listen(PROPOSAL)
    try:
        peer.wait_matched([decider], outputs=(PROPOSAL,))
        peer.wait_for("map subscriptions", lambda: all(p.get_subscription_count() > 0 for p in maps.values()),
                      procs=(decider,))

        def named() -> list[Cmd]:
            return [p for p in proposals if "map_max_age" in p.reason_text]

        deadline = time.monotonic() + 60.0
        while not named():
            assert time.monotonic() < deadline, [p.reason_text for p in proposals]
            peer.publish_scene(simple_scene(peer.now()), order=("vehicles", "ego"))
            peer.spin(0.25)
        text = named()[0].reason_text
        assert (named()[0].action, named()[0].reason) == (Cmd.KEEP, Cmd.REASON_DECIDER_FALLBACK)
        assert NO_SET in text and "older than the newest scene" in text and "more than map_max_age 1 s" in text, text
        assert "sync_tolerance" not in text, text
        assert not [p for p in proposals if p.reason == Cmd.REASON_NONE]
    finally:
        peer.close()
        stop(decider)
