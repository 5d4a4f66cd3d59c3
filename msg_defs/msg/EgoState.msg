# State of the ego vehicle at one instant, in the same road frame as the object lists.
std_msgs/Header header
float64 s                      # [m] position of the ego's centre along the road
int32 lane_index               # lane of the ego's centre, 0 = rightmost
float64 speed                  # [m/s] >= 0
float64 desired_speed          # [m/s] > 0, the speed the ego would drive on a free road
float64 length                 # [m] > 0
float64 width                  # [m] > 0
bool lane_change_in_progress   # a lane change is being executed right now
int8 lane_change_direction     # +1 to the left, -1 to the right, 0 none
