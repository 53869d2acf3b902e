<?xml version="1.0"?>
<!-- The message definitions of the ROS 1 package iiwa_msgs that marus-drivers speaks: field lists only, written
     for marus from the interface. Their MD5 sums equal the upstream ones (drivers/tests/ros_messages.rs). -->
<package format="2">
  <name>iiwa_msgs</name>
  <version>0.0.0</version>
  <description>The iiwa_stack messages and services marus uses to drive the KUKA LBR iiwa (interface definitions).</description>
  <maintainer email="marus@example.invalid">marus</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>catkin</buildtool_depend>
</package>
