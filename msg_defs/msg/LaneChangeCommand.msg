# A tactical lane-change decision. The decider publishes proposals (approved is false, reason
# REASON_NONE); the safety gate publishes the gated command the vehicle executes.
# header.stamp: stamp of the scene (object lists) the decision was made for.

uint8 KEEP=0
uint8 LEFT=1
uint8 RIGHT=2

uint8 REASON_NONE=0               # no objection (a proposal, or an approved command)
uint8 REASON_NO_TARGET_LANE=1     # the target lane does not exist
uint8 REASON_LANE_NOT_PASSABLE=2  # the target lane exists but is not passable here
uint8 REASON_UNSAFE_LEADER=3      # RSS distance to the leader on the target lane violated
uint8 REASON_UNSAFE_FOLLOWER=4    # RSS distance to the follower on the target lane violated
uint8 REASON_CHANGE_IN_PROGRESS=5 # a lane change is still being executed
uint8 REASON_STALE_INPUT=6        # object lists or ego state missing or older than allowed
uint8 REASON_STALE_PROPOSAL=7     # the proposal is older than allowed
uint8 REASON_WATCHDOG=8           # no valid proposal arrived in time
uint8 REASON_INVALID_INPUT=9      # malformed input (NaN, inf, wrong frame, out-of-range values)
uint8 REASON_DECIDER_FALLBACK=10  # the decider itself fell back to KEEP
uint8 REASON_BEYOND_HORIZON=11    # the RSS distance needed reaches beyond the perception range

std_msgs/Header header
uint8 action                      # KEEP, LEFT or RIGHT
string source                     # name of the node that produced this message
float32[] q_values                # Q(s, a) for [KEEP, LEFT, RIGHT]; empty when not available
float32 confidence                # [0, 1] softmax probability of the chosen action; 0 when unknown
bool approved                     # gate output: the proposed action passed every check
uint8 proposed_action             # gate output: the action the decider proposed
uint8 reason                      # one of REASON_*
string reason_text                # human-readable detail for the reason
