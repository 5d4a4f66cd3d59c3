# A traffic sign perceived ahead of the ego (lane start / end announcements, speed limits).

uint8 KIND_UNKNOWN=0
uint8 KIND_LANE_STARTS=1
uint8 KIND_LANE_ENDS=2
uint8 KIND_SPEED_LIMIT=3

string id                 # sign id, unique within one TrafficSignArray
uint8 kind                # one of KIND_*
float64 s                 # [m] position of the sign along the road, same frame as EgoState.s
int32 lane_index          # lane the sign concerns, 0 = rightmost
float64 distance          # [m] >= 0 from the sign to where it applies (the lane start or end)
float64 value             # kind-dependent: the speed limit [m/s] for KIND_SPEED_LIMIT, else 0
