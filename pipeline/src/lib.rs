//! marus-pipeline: the CPU vision and planning pipeline of the motion-aware sweep (paper Sec. II-B to II-E).

pub mod calibration;
pub mod camera;
pub mod monitor;
pub mod planning;
pub mod registration;

pub use camera::{CameraIntrinsics, DistortionModel};
