# The measured (or target) flange/tool pose in the robot base frame, metres, with its redundancy.
geometry_msgs/PoseStamped poseStamped
RedundancyInformation redundancy
