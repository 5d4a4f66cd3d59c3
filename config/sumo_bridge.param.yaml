# Parameters of the sumo_bridge node (sumo_bridge/node.py; docs/ros.md).
/**:
  ros__parameters:
    scenario: "fast_lanes"     # fast_lanes or highway
    n_vehicles: 60             # [-] traffic vehicles, the ego not counted, in [1, 143]
    seed: 0                    # [-] placement, driver types and SUMO's random seed
    mode: "sync"               # sync: wait for the gate's command each period; realtime: wall-clock pacing
    controller: "external"     # external: apply ~/input/command; rule_based: SUMO's LC2013 drives the ego
    duration: 0.0              # [s] simulated time after warm-up, then write metrics and exit; 0 = run until stopped
    warmup: 20.0               # [s] simulated warm-up before the first decision
    decision_steps: 4          # [-] SUMO steps of 0.5 s per decision period (2 s)
    sensor_range: 80.0         # [m] along the road, ahead and behind (d_max)
    sync_timeout: 1.0          # [s] wall time a period waits for the command, then KEEP
    realtime_factor: 1.0       # [-] realtime mode: simulated seconds per wall second
    wait_for_nodes: ""         # comma-separated node names (decider,safety_gate): wait until they subscribe; "" = start at once
    wait_timeout: 60.0         # [s] longest such wait
    frame_id: "road"           # frame of the published messages
    markers: true              # publish ~/output/markers (visualization_msgs/MarkerArray)
    metrics_file: ""           # write the metrics as JSON here at the end (duration > 0)
