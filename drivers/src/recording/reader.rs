//! Reading a recording back (for replay and comparisons), through the engine's sequence reader and its
//! caps; a frame that lacks a required field or holds a bad value is an error naming frame and field.

use std::path::{Path, PathBuf};

use marus_engine::io::{ReadLimits, Sequence, read_sequence};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};

use super::names::{
    COMPOUNDED, CONTACT_FORCE_N, IMAGE_TO_PROBE, IMAGE_TO_REFERENCE, PROBE_TO_BASE, SEGMENT_ID, SKIP_REASON,
};
use super::{RecordedFrame, RecordingError, SkipReason};

/// A recording read back.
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
    pub fn read(path: &Path) -> Result<Self, RecordingError> {
        let sequence = read_sequence(path, &ReadLimits::default())?;
        Self::from_sequence(&sequence, path)
    }

    /// Interprets a sequence already read (`path` is used in messages).
    pub fn from_sequence(sequence: &Sequence, path: &Path) -> Result<Self, RecordingError> {
        let mut frames = Vec::with_capacity(sequence.frames.len());
        for (index, frame) in sequence.frames.iter().enumerate() {
            let bad = |field: &'static str, problem: String| RecordingError::Frame {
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
            let skip_reason = match frame.field(SKIP_REASON) {
                Some(text) => Some(SkipReason::from_name(text.trim()).ok_or_else(|| {
                    let known: Vec<&str> = SkipReason::ALL.iter().map(|r| r.name()).collect();
                    bad(
                        SKIP_REASON,
                        format!("{text:?} is not one of {}", known.join(", ")),
                    )
                })?),
                None => None,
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
                skip_reason,
                contact_force_n,
            });
        }
        if frames.is_empty() {
            return Err(RecordingError::Empty {
                path: path.to_path_buf(),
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
