//! marus-pipeline: the CPU vision and planning pipeline of the motion-aware sweep (paper Sec. II-B to II-E).

pub mod calibration;
pub mod camera;
pub mod depth;
pub mod images;
pub mod line;
pub mod markers;
pub mod monitor;
pub mod normals;
pub mod overlay;
pub mod planning;
pub mod registration;
#[cfg(feature = "synthetic")]
pub mod synthetic;
pub mod vessel;
pub mod vision;

pub use camera::{CameraIntrinsics, DistortionModel};
