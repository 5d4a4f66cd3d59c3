# The traffic signs perceived at one instant.
std_msgs/Header header
TrafficSign[] signs
