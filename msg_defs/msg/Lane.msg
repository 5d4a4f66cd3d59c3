# One lane of the road at the ego's position, as perceived from the map or from traffic signs.
# Lane indices grow to the left (0 = rightmost). Distances are measured along the road from the ego.

int32 index               # lane index, 0 = rightmost
bool passable             # true when a vehicle may drive on this lane at the ego's position now
float64 distance_to_start # [m] >= 0 from the ego to where the lane begins; 0 when it has begun
bool end_known            # an end of this lane ahead is known (announced by a sign or the map)
float64 distance_to_end   # [m] >= 0 from the ego to where the lane ends (only when end_known)
float64 speed_limit       # [m/s] > 0, allowed speed on this lane
