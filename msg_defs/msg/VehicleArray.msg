# All road users perceived at one instant (the ego vehicle is not among them).
# header.stamp: time of the perception; header.frame_id: the road frame that s refers to.
std_msgs/Header header
Vehicle[] vehicles
