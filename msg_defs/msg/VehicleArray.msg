# All road users perceived at one instant (the ego vehicle is not among them).
# header.stamp: time of the perception; header.frame_id: the road frame that s refers to.
std_msgs/Header header
Vehicle[] vehicles
float64 perception_range  # [m] along the road, ahead and behind the ego's centre: every vehicle any part of
                          # which lies within it is listed (the safety gate's horizon); 0 = unknown
