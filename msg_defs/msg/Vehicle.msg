# One perceived road user (car, truck, motorcycle), described in the road's curvilinear frame.
# Conventions (REP-103): s grows in the driving direction, lane indices grow to the left
# (0 = rightmost lane). SI units without suffix.

uint8 CLASS_UNKNOWN=0
uint8 CLASS_CAR=1
uint8 CLASS_TRUCK=2
uint8 CLASS_MOTORCYCLE=3

string id                 # track id, unique within one VehicleArray
uint8 vehicle_class       # one of CLASS_*
float64 s                 # [m] position of the vehicle's centre along the road, same frame as EgoState.s
int32 lane_index          # lane the vehicle's centre is on, 0 = rightmost
bool has_xy               # x and y below are set
float64 x                 # [m] centre in the header frame (only when has_xy)
float64 y                 # [m] centre in the header frame (only when has_xy)
float64 speed             # [m/s] >= 0, along the lane
float64 length            # [m] > 0
float64 width             # [m] > 0
float64 lateral_velocity  # [m/s] REP-103: positive towards the left; 0 when unknown
int8 lane_change_direction  # +1 changing to the left, -1 to the right, 0 none (or unknown)
