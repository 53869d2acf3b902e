# External wrench at the tool frame (N, Nm) and the sensor's estimate of its inaccuracy.
Header header
geometry_msgs/Wrench wrench
geometry_msgs/Wrench inaccuracy
