//! The sweep recording (`recording.igs.mha`) as replay reads it, and the ultrasound source playing it.
//!
//! Per-frame fields (PLUS `AToB` = marus `b_from_a`), as the sweep recorder writes them:
//! - `ImageToProbeTransform` (required): `probe_from_image`, handed out with every frame;
//! - `ProbeToBaseTransform`: the raw robot pose `base_from_probe` at the frame's time (status OK when the
//!   frame could be placed); replayed by [`ReplayRobot::from_recording`](super::ReplayRobot::from_recording);
//! - `ImageToReferenceTransform`: the corrected pose in the object frame at the start (OK only for
//!   compounded frames); kept for comparisons, never handed to the controller (it places frames itself);
//! - `Timestamp` (required), `SegmentId`, `Compounded`, `SkipReason`, `ContactForceN`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use self::names::{
    COMPOUNDED, CONTACT_FORCE_N, IMAGE_TO_PROBE, IMAGE_TO_REFERENCE, PROBE_TO_BASE, SEGMENT_ID, SKIP_REASON,
};

use marus_engine::GrayImage;
use marus_engine::io::{ReadLimits, Sequence, read_sequence};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};

use super::{ReplayError, ReplayTimeline, TimedQueue};
use crate::device::{Clock, DeviceError, Stamped, UltrasoundFrame, UltrasoundSource};

/// The per-frame names of a sweep recording, shared by its writer (the sweep recorder) and this
/// reader: PLUS transform names (stored as `<name>Transform` and `<name>TransformStatus`) and field
/// names.
pub mod names {
    /// The corrected pose in the object frame at the start.
    pub const IMAGE_TO_REFERENCE: &str = "ImageToReference";
    /// The raw robot pose `base_from_probe` at the frame's time.
    pub const PROBE_TO_BASE: &str = "ProbeToBase";
    /// The probe calibration `probe_from_image`.
    pub const IMAGE_TO_PROBE: &str = "ImageToProbe";
    /// The sweep segment (a decimal number).
    pub const SEGMENT_ID: &str = "SegmentId";
    /// Whether the frame was compounded (`0` or `1`).
    pub const COMPOUNDED: &str = "Compounded";
    /// Why it was not compounded.
    pub const SKIP_REASON: &str = "SkipReason";
    /// Measured contact force, N.
    pub const CONTACT_FORCE_N: &str = "ContactForceN";
}

/// One frame of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    /// Acquisition time in the recorded run, s.
    pub time_s: f64,
    /// The B-mode image (MF orientation).
    pub image: GrayImage,
    /// `ImageToProbe`.
    pub probe_from_image: Matrix4<f64>,
    /// `ProbeToBase` when its status is OK.
    pub base_from_probe: Option<Isometry3<f64>>,
    /// `ImageToReference` when its status is OK (compounded frames).
    pub reference_from_image: Option<Matrix4<f64>>,
    /// `SegmentId` (0 when absent).
    pub segment: u32,
    /// `Compounded` (false when absent).
    pub compounded: bool,
    /// `SkipReason`, as written.
    pub skip_reason: Option<String>,
    /// `ContactForceN`, N.
    pub contact_force_n: Option<f64>,
}

/// A sweep recording read for replay.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The file it was read from.
    pub path: PathBuf,
    /// The frames in file order.
    pub frames: Vec<RecordedFrame>,
}

/// A rigid transform from a 4x4 matrix, if it is one (orthonormal rotation within 1e-6, last row 0 0 0 1).
pub fn rigid_from_matrix(m: &Matrix4<f64>) -> Option<Isometry3<f64>> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthonormal = (r.transpose() * r - Matrix3::identity()).amax() <= 1e-6 && r.determinant() > 0.0;
    let last_row = m[(3, 0)].abs() + m[(3, 1)].abs() + m[(3, 2)].abs() + (m[(3, 3)] - 1.0).abs();
    let finite = m.iter().all(|v| v.is_finite());
    if !(orthonormal && last_row <= 1e-9 && finite) {
        return None;
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Some(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        rotation,
    ))
}

impl Recording {
    /// Reads `path` (`.igs.mha`, `.mha`, `.mhd`, `.igs.nrrd`) with the engine's sequence reader.
    pub fn read(path: &Path) -> Result<Self, ReplayError> {
        let sequence = read_sequence(path, &ReadLimits::default())?;
        Self::from_sequence(&sequence, path)
    }

    /// Interprets a sequence already read (`path` is used in messages).
    pub fn from_sequence(sequence: &Sequence, path: &Path) -> Result<Self, ReplayError> {
        let mut frames = Vec::with_capacity(sequence.frames.len());
        for (index, frame) in sequence.frames.iter().enumerate() {
            let bad = |field: &'static str, problem: String| ReplayError::Frame {
                path: path.to_path_buf(),
                frame: index,
                field,
                problem,
            };
            let time_s = frame
                .timestamp_s
                .filter(|t| t.is_finite())
                .ok_or_else(|| bad("Timestamp", "is missing or not a number".into()))?;
            let image = frame
                .image
                .clone()
                .ok_or_else(|| bad("ImageStatus", "is not OK: the frame has no image".into()))?;
            let probe_from_image = frame
                .transform(IMAGE_TO_PROBE)
                .filter(|t| t.is_valid())
                .map(|t| t.matrix)
                .ok_or_else(|| bad("ImageToProbeTransform", "is missing or not OK".into()))?;
            let base_from_probe = match frame.transform(PROBE_TO_BASE).filter(|t| t.is_valid()) {
                Some(t) => Some(
                    rigid_from_matrix(&t.matrix)
                        .ok_or_else(|| bad("ProbeToBaseTransform", "is not a rigid transform".into()))?,
                ),
                None => None,
            };
            let reference_from_image = frame
                .transform(IMAGE_TO_REFERENCE)
                .filter(|t| t.is_valid())
                .map(|t| t.matrix);
            let segment = match frame.field(SEGMENT_ID) {
                Some(text) => text
                    .trim()
                    .parse::<u32>()
                    .map_err(|_| bad(SEGMENT_ID, format!("{text:?} is not a segment number")))?,
                None => 0,
            };
            let compounded = match frame.field(COMPOUNDED).map(str::trim) {
                None | Some("0") => false,
                Some("1") => true,
                Some(other) => return Err(bad(COMPOUNDED, format!("{other:?} is not 0 or 1"))),
            };
            let contact_force_n = match frame.field(CONTACT_FORCE_N) {
                Some(text) => Some(
                    text.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|f| f.is_finite())
                        .ok_or_else(|| bad(CONTACT_FORCE_N, format!("{text:?} is not a force")))?,
                ),
                None => None,
            };
            frames.push(RecordedFrame {
                time_s,
                image,
                probe_from_image,
                base_from_probe,
                reference_from_image,
                segment,
                compounded,
                skip_reason: frame.field(SKIP_REASON).map(str::to_string),
                contact_force_n,
            });
        }
        if frames.is_empty() {
            return Err(ReplayError::Empty {
                path: path.to_path_buf(),
                what: "the recording has no frames".into(),
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
            frames,
        })
    }

    /// The earliest frame time, s.
    pub fn first_time_s(&self) -> f64 {
        self.frames.iter().map(|f| f.time_s).fold(f64::INFINITY, f64::min)
    }
}

/// An [`UltrasoundSource`] handing out a recording's frames when the clock reaches their times.
pub struct ReplayUltrasound {
    name: String,
    queue: TimedQueue<UltrasoundFrame>,
    clock: Arc<dyn Clock>,
}

impl ReplayUltrasound {
    /// Plays `recording`'s frames on `clock`, placed by `timeline`. Frames carry `probe_from_image` and no
    /// `reference_from_image` (the pose comes from the robot, as with SUPRA).
    pub fn new(recording: &Recording, timeline: ReplayTimeline, clock: Arc<dyn Clock>) -> Self {
        let items = recording
            .frames
            .iter()
            .map(|f| {
                (
                    timeline.to_clock_s(f.time_s),
                    UltrasoundFrame {
                        image: f.image.clone(),
                        probe_from_image: f.probe_from_image,
                        reference_from_image: None,
                    },
                )
            })
            .collect();
        Self {
            name: format!("replay ultrasound {}", recording.path.display()),
            queue: TimedQueue::new(items),
            clock,
        }
    }

    /// Frames not handed out yet.
    pub fn remaining(&self) -> usize {
        self.queue.remaining()
    }
}

impl UltrasoundSource for ReplayUltrasound {
    fn name(&self) -> &str {
        &self.name
    }

    fn poll(&mut self) -> Result<Vec<Stamped<UltrasoundFrame>>, DeviceError> {
        let now_s = self.clock.now_s();
        Ok(self
            .queue
            .take_due(now_s)
            .into_iter()
            .map(|(t, frame)| Stamped::new(t, frame))
            .collect())
    }
}
