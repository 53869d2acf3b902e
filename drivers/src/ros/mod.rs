//! ROS 1 drivers: the KUKA LBR iiwa through `iiwa_stack` ([`RosIiwa`], a [`crate::RobotArm`]) and the
//! Azure Kinect through its ROS driver ([`RosKinect`], a [`crate::RgbdCamera`]).
//!
//! The configuration types ([`RosIiwaConfig`], [`RosKinectConfig`]) are always built, so `SYSTEM.toml`
//! parses whether or not the drivers are compiled in; the drivers need the `ros` feature (roslibrust's
//! native ROS 1 client on a tokio runtime; message types generated at build time from `drivers/msg`,
//! whose MD5 sums equal those of the real robot's and camera's messages).
//!
//! Boundaries, converted once, here:
//! ```text
//!   ROS (metres, quaternion xyzw, header stamps in UNIX seconds) <-> marus (mm, Isometry3, system clock s)
//!   base_from_probe  = /iiwa/state/CartesianPose   (pose of iiwa_stack's endpoint frame = the probe)
//!   camera           = rgb_camera_link (colour optical frame); IR is re-projected into it from depth_camera_link
//! ```
//!
//! Time: a header stamp is the device's acquisition time on the host's wall clock (`iiwa_stack` with NTP,
//! the Kinect driver maps its hardware clock to the host's realtime clock). It becomes system-clock time as
//! `now_s - (wall_now - stamp)` at receipt ([`StampMapper`]): the message's age on the wall clock, taken
//! off the system clock. A stamp that is unset, in the future or implausibly old (clocks not synchronised)
//! falls back to the receipt time and is counted.

mod config;
// The stamp conversions serve the ROS drivers, which exist only with the `ros` feature.
#[cfg_attr(not(feature = "ros"), allow(dead_code))]
mod time;

pub use config::{
    DesiredForceConfig, IrRegistration, ProbeAxis, RigidTransformConfig, RosIiwaConfig, RosKinectConfig,
    TimeSource,
};
pub use time::StampMapper;

#[cfg(feature = "ros")]
mod iiwa;
#[cfg(feature = "ros")]
mod images;
#[cfg(feature = "ros")]
mod kinect;
#[cfg(feature = "ros")]
pub mod msgs;
#[cfg(feature = "ros")]
mod node;
#[cfg(feature = "ros")]
mod pairing;
#[cfg(feature = "ros")]
mod register;
#[cfg(feature = "ros")]
mod setpoint;

#[cfg(feature = "ros")]
pub use iiwa::{RosIiwa, desired_force_request, position_control_request};
#[cfg(feature = "ros")]
pub use images::{ImageDecodeError, decode_depth_mm, decode_ir, decode_rgb, intrinsics_from_camera_info};
#[cfg(feature = "ros")]
pub use kinect::RosKinect;
#[cfg(feature = "ros")]
pub use pairing::{FramePairer, PairedFrame};
#[cfg(feature = "ros")]
pub use register::{IrRegistrar, depth_from_rgb_from_tf};
#[cfg(feature = "ros")]
pub use setpoint::step_toward;
