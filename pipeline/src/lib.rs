//! marus-pipeline: the CPU vision and planning pipeline of the motion-aware sweep (paper Sec. II-B to II-E).

pub mod camera;
pub mod planning;

pub use camera::{CameraIntrinsics, DistortionModel};
