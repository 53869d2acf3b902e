//! marus-drivers: the devices of the system behind role traits ([`device`]): robot arm, ultrasound source,
//! RGB-D camera, marker source. Implementations: the digital twin (`sim`), OpenIGTLink (`igtl`), ROS 1
//! (`ros`: `iiwa_stack`, Azure Kinect) and replay of recordings. Drivers know the traits, never the controller.
//! The sweep recording's format lives here too ([`recording`]), where both the controller and replay reach it.

pub mod device;
pub mod igtl;
pub mod recording;
pub mod replay;
pub mod ros;
pub mod safety;
pub mod settings;
pub mod sim;

pub use device::{
    Clock, ControlMode, DeviceError, MarkerObservation, MarkerSource, RgbdCamera, RgbdFrame, RobotArm,
    RobotCommand, RobotState, SafetyLimits, SafetyViolation, Stamped, SystemClock, UltrasoundFrame,
    UltrasoundSource, WorkspaceBox, Wrench,
};
