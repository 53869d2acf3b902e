<?xml version="1.0"?>
<!-- The message definitions of the ROS 1 package std_msgs that marus-drivers speaks: field lists only, written
     for marus from the interface. Their MD5 sums equal the upstream ones (drivers/tests/ros_messages.rs). -->
<package format="2">
  <name>std_msgs</name>
  <version>0.0.0</version>
  <description>Standard ROS 1 header (interface definition).</description>
  <maintainer email="marus@example.invalid">marus</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>catkin</buildtool_depend>
</package>
