# Parameters of the decider lifecycle node (scene_decider/nodes/decider.py; docs/ros.md).
/**:
  ros__parameters:
    policy_path: ""           # policy directory (policy.json + policy.safetensors); "" = shipped deepscene_q_fast_lanes
    frame_id: "road"          # road frame every input header must carry; "" accepts any (all four equal)
    sync_tolerance: 0.01      # [s] inputs whose stamps differ by at most this form one scene
    sync_policy: "exact"      # how inputs form a scene: exact (all four stamps within sync_tolerance) or latest_map
    map_max_age: 1.0          # [s] latest_map: oldest lanes/signs message accepted, relative to the scene (docs/integration.md)
    max_input_age: 0.5        # [s] inputs older than this (node clock) -> KEEP fallback; 0 disables
    input_timeout: 3.0        # [s] of wall time without a complete input set -> KEEP fallback + diagnostic
    max_future_stamp: 0.05    # [s] inputs stamped further ahead of the node clock are dropped before matching
    restart_jump: 1.0         # [s] stamps and node clock jumping back more than this: a restart (KEEP, synchronizer cleared, then decided again); 0: never
    negative_speed_tolerance: 0.1  # [m/s] speeds down to minus this are clamped to 0 (counted); lower ones invalid
    max_objects: 1000         # [-] most vehicles + lanes + signs in one scene; more -> KEEP fallback
    liveliness_lease: 0.1     # [s] DDS liveliness lease of ~/output/proposal (the gate's watchdog); 0 disables
    diagnostics_period: 1.0   # [s] /diagnostics summary period
    torch_threads: 1          # [-] policy intra-op threads (1 is fastest for one scene)
    backend: "torch"          # forward pass: torch, or onnxruntime (same network exported at configure, checked vs torch)
    action_mask: "gate+lane_end"  # gate (best action the gate's own check, with the floors below, approves), gate+lane_end (also leave, never enter, a lane ending within lane_end_exit_distance), or none (plain argmax)
    mask_min_distance: 2.0    # [m] floor over the gate's min_distance for the mask's check (0: the gate's own)
    mask_min_time_between_changes: 4.0  # [s] floor over the gate's min_time_between_changes for the mask's check (0: the gate's own)
    lane_end_exit_distance: 150.0  # [m] gate+lane_end: leave the own lane within this of its end; never enter a lane ending within it
    gate_params_file: ""      # safety_gate parameter file the mask checks with; "" = the shipped config/safety_gate.param.yaml
    autostart: true           # configure + activate at start-up (false: drive it with `ros2 lifecycle set`)
