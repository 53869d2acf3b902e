//! The ROS 1 message and service types marus speaks, generated at build time by roslibrust's code
//! generator from the definitions in `drivers/msg` (see `build.rs`). Their MD5 sums equal those of the
//! upstream packages (iiwa_stack's `iiwa_msgs`, ROS's `std_msgs`, `geometry_msgs`, `sensor_msgs`,
//! `tf2_msgs`); `drivers/tests/ros_messages.rs` checks every one.
//!
//! Field names are the ROS ones (`poseStamped`), so the generated code is exempt from our naming lints.

#![allow(
    missing_docs,
    non_snake_case,
    non_camel_case_types,
    unused_imports,
    dead_code,
    clippy::all,
    clippy::pedantic
)]

include!(concat!(env!("OUT_DIR"), "/ros_msgs.rs"));
