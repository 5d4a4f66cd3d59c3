"""Fuzzing the real decider and safety_gate processes over DDS (test/fuzz_nodes.py; bench/fuzz_nodes.py runs
thousands of input sets): 0 crashes, 0 approved changes for malformed input, recovery within 1 s, the gate's own
silence reported once, bounded memory growth. Wall-time goals (recovery within 1 s) are printed here and
checked by the bench."""
from __future__ import annotations

import os

from fuzz_nodes import RECOVERY, Fuzzer, rss_kb, silence_reported_delay
from node_harness import STARTUP_TIMEOUT, RosPeer, make_policy, node_command, remaps, start, start_decider, stop
from scene_decider.nodes.closed_loop import config_file
from scene_decider_msgs.msg import LaneChangeCommand as Cmd

PROPOSAL = "/decider/output/proposal"
COMMANDS = "/safety_gate/output/command"
ROUNDS = int(os.environ.get("FUZZ_ROUNDS", "150"))
WATCHDOG = 0.2
INPUT_TIMEOUT = 0.5  # [s] the gate's: no complete input set this long is a silence (reported)
DIAGNOSTICS_PERIOD = 0.25  # [s] the gate's: bounds when the silence shows on /diagnostics


def start_nodes(ros_env, tmp_path, policy):
    decider = start_decider(ros_env, tmp_path / "decider.log", autostart="true", policy_path=str(policy), action_mask="none")
    gate = start(node_command("scene_decider.nodes.safety_gate", "--params-file",
                              str(config_file("safety_gate.param.yaml")), *remaps("safety_gate", proposal=PROPOSAL),
                              "-p", "min_time_between_changes:=0.0", "-p", f"watchdog_timeout:={WATCHDOG}",
                              "-p", f"diagnostics_period:={DIAGNOSTICS_PERIOD}", "-p", f"input_timeout:={INPUT_TIMEOUT}"),
                 ros_env, tmp_path / "gate.log")
    return decider, gate


def run_fuzz(ros_env, ros_context, tmp_path, rounds: int, seed: int = 0, progress=None) -> dict:
    policy = make_policy(tmp_path / "left_policy", action=Cmd.LEFT)
    decider, gate = start_nodes(ros_env, tmp_path, policy)
    procs = (decider, gate)
    t = RosPeer(ros_context)
    proposals, commands = t.listen(PROPOSAL), t.listen(COMMANDS)
    try:
        t.wait_matched(procs, outputs=(COMMANDS, PROPOSAL))
        t.wait_for("decider and gate on every input", lambda: all(p.get_subscription_count() >= 2
                                                                  for p in t.inputs.values()), STARTUP_TIMEOUT, procs)
        t.prime(commands, procs)
        fz = Fuzzer(t, proposals, commands, PROPOSAL, seed, procs)
        t.wait_for("the injector matched", lambda: fz.inject.get_subscription_count() > 0, STARTUP_TIMEOUT, procs)
        for _ in range(10):  # warm-up before the memory baseline
            fz.probe("warm-up")
        rss0 = {p.pid: rss_kb(p.pid) for p in procs}
        for i in range(rounds):
            fz.round()
            for p in procs:
                assert p.poll() is None, f"{p.args[2]} crashed in round {i}"
            if progress is not None and (i + 1) % 100 == 0:
                progress(i + 1, fz)
        growth_mb = {p.args[2]: (rss_kb(p.pid) - rss0[p.pid]) / 1024 for p in procs}
        delay = silence_reported_delay(t, commands, INPUT_TIMEOUT)
        assert all(p.poll() is None for p in procs)
        return {"rounds": rounds, "input_sets": fz.sets, "malformed_sets": fz.malformed_sets,
                "burst_sets": fz.burst_sets, "malformed_rounds": fz.malformed,
                "malformed_proposals": fz.bad_proposals, "kinds": fz.kinds, "failures": fz.failures,
                "approved_for_malformed": fz.approved_for_malformed(),
                "decider_changes_for_malformed": fz.decider_changes_for_malformed(),
                "recovery_max_s": max(fz.recovery, default=float("nan")),
                "recovery_p50_s": sorted(fz.recovery)[len(fz.recovery) // 2] if fz.recovery else float("nan"),
                "over_recovery_goal": fz.slow,
                "memory_growth_mb": growth_mb, "silence_reported_s": delay}
    finally:
        t.close()
        stop(decider)
        stop(gate)


def test_fuzz_decider_and_gate_over_dds(ros_env, ros_context, tmp_path):
    r = run_fuzz(ros_env, ros_context, tmp_path, ROUNDS)
    print({k: v for k, v in r.items() if k != "failures"}, r["failures"][:10])
    assert r["malformed_rounds"] >= ROUNDS // 4 and r["malformed_sets"] >= (r["input_sets"] - r["burst_sets"]) // 4
    assert r["approved_for_malformed"] == [] and r["decider_changes_for_malformed"] == []
    assert r["failures"] == [], r["failures"][:5]  # every malformed input is followed by a normal decision
    # the 1 s goal is a wall-time figure (bench/fuzz_nodes.py reports it); here it is printed, not required
    print(f"recovery over {RECOVERY} s: {len(r['over_recovery_goal'])} of {r['rounds']} rounds")
    assert r["silence_reported_s"] >= INPUT_TIMEOUT  # and it came (its delay is a wall-time figure, printed)
    assert all(g < 50 for g in r["memory_growth_mb"].values()), r["memory_growth_mb"]
