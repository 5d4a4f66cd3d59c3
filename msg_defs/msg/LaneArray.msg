# The lanes of the road around the ego at one instant.
std_msgs/Header header
Lane[] lanes
