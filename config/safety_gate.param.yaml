# Parameters of the safety_gate node (scene_decider/nodes/safety_gate.py, checks in
# scene_decider/safety/rss.py; docs/ros.md). RSS dynamics below are those of the SUMO scenarios
# (method.md: accel 2.6 m/s^2, decel 4.5 m/s^2, time headway 0.5 s); the node's built-in defaults
# are the ad-rss-lib reference values, given in each comment ("ad-rss: ...").
/**:
  ros__parameters:
    frame_id: "road"                 # road frame every input header must carry
    sync_tolerance: 0.01             # [s] inputs whose stamps differ by at most this form one scene
    sync_policy: "exact"             # how inputs form a scene: exact (all four stamps within sync_tolerance) or latest_map
    map_max_age: 1.0                 # [s] latest_map: oldest lanes/signs message accepted, relative to the scene (docs/integration.md)
    max_objects: 1000                # [-] most vehicles + lanes + signs in one scene
    rss:
      ego:                           # the ego as the rear vehicle (to its new leader) / front vehicle (to its new follower)
        accel_max: 2.6               # [m/s^2] most acceleration during the response time (ad-rss: 3.5)
        brake_min: 4.5               # [m/s^2] least braking after the response time (ad-rss: 4.0)
        brake_max: 4.5               # [m/s^2] hardest braking, assumed when in front (ad-rss: 8.0)
        response_time: 0.5           # [s] (ad-rss: 1.0)
        max_speed_on_acceleration: 100.0  # [m/s] speed cap while responding (ad-rss: 100)
      other:                         # every other vehicle
        accel_max: 2.6               # [m/s^2] (ad-rss: 3.5)
        brake_min: 4.5               # [m/s^2] (ad-rss: 4.0)
        brake_max: 4.5               # [m/s^2] (ad-rss: 8.0)
        response_time: 0.5           # [s] (ad-rss: 2.0 for other vehicles)
        max_speed_on_acceleration: 100.0  # [m/s] (ad-rss: 100)
      min_distance: 0.0              # [m] lower bound of the required bumper gap (ad-rss min_longitudinal_safety_distance)
    max_input_age: 0.5               # [s] object lists older than this -> REASON_STALE_INPUT; 0 disables
    max_proposal_age: 0.5            # [s] proposals older than this -> REASON_STALE_PROPOSAL; 0 disables
    min_time_between_changes: 2.0    # [s] no new lane change this soon after an approved one (a change lasts 2 s)
    min_distance_to_lane_end: 0.0    # [m] a dead-end target lane must continue the ego's RSS stopping distance + this
    perception_horizon: 80.0         # [m] range the object lists cover, ahead and behind (sumo_bridge states 72.75 m
                                     #     in VehicleArray.perception_range, which lowers this); beyond -> BEYOND_HORIZON
    unseen_speed_factor: 1.2         # [-] an unseen follower beyond the horizon drives this x the target lane's limit
    lateral_speed_threshold: 0.2     # [m/s] lateral speed towards the target lane that counts as changing into it
    max_future_stamp: 0.05           # [s] stamps up to this far ahead of the gate's clock are accepted (clock skew)
    watchdog_timeout: 0.2            # [s] object lists not answered by a valid proposal within this -> KEEP (REASON_WATCHDOG)
    input_timeout: 3.0               # [s] no complete input set for this long -> reported (/diagnostics WARN, log);
                                     #     a KEEP only while the newest set has no command (no input yet, a restart)
    decider_liveliness_lease: 0.1    # [s] liveliness lease requested from the decider's proposals (>= its liveliness_lease)
    proposal_wait: 0.05              # [s] a proposal newer than the newest object lists waits this long for them
    liveliness_grace: 0.05           # [s] a lost decider liveliness counts once it lasted this long (KEEP <= lease + grace)
    negative_speed_tolerance: 0.1    # [m/s] speeds down to minus this are clamped to 0 (counted); lower ones invalid
    diagnostics_period: 1.0          # [s] /diagnostics summary period
    restart_jump: 1.0                # [s] stamps and clock back by more than this: a restart, old scenes forgotten (0: off)
