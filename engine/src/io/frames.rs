//! From a PLUS sequence (and optionally a PLUS config) to the engine's [`TrackedFrame`]s:
//! `reference_from_image` per frame through the transform repository, validity, segment, time.
//!
//! ```text
//!  repository = config CoordinateDefinitions (ImageToProbe, ...) + the frame's transforms
//!  reference_from_image = repository[ImageToReference]
//!                       = inverse(ReferenceToTracker) * ProbeToTracker * ImageToProbe   (typical PLUS chain)
//! ```

use std::path::PathBuf;

use nalgebra::Matrix4;

use crate::frame::TrackedFrame;
use crate::image::GrayImage;
use crate::io::error::IoError;
use crate::io::orientation::UsImageOrientation;
use crate::io::plus_config::PlusConfig;
use crate::io::sequence::Sequence;
use crate::io::transforms::{
    ToolStatus, TransformError, TransformName, TransformOrigin, TransformRepository, matrix_is_usable,
};

/// The name used in messages for a sequence that was not read from a file.
fn sequence_path(seq: &Sequence) -> PathBuf {
    if seq.source.as_os_str().is_empty() {
        PathBuf::from("<in-memory sequence>")
    } else {
        seq.source.clone()
    }
}

/// Describes why a matrix cannot be a pose.
fn matrix_problem(m: &Matrix4<f64>) -> &'static str {
    if m.iter().any(|v| !v.is_finite()) {
        "has NaN or infinite elements but its status is OK"
    } else if m
        .fixed_view::<1, 4>(3, 0)
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > 1e-9)
    {
        "is not affine (last row is not 0 0 0 1) but its status is OK"
    } else {
        "is singular (not invertible) but its status is OK"
    }
}

/// The base repository: the config's `CoordinateDefinitions`.
pub fn repository_from_config(config: &PlusConfig) -> Result<TransformRepository, IoError> {
    let mut repo = TransformRepository::new();
    for t in &config.transforms {
        repo.set_transform(
            &t.name,
            t.matrix,
            t.status.unwrap_or(ToolStatus::Ok),
            TransformOrigin::Config,
        )
        .map_err(|source| IoError::Transform {
            path: config.source.clone(),
            frame: None,
            source,
        })?;
        if let Some(stored) = repo.stored_mut(&t.name) {
            stored.persistent = t.persistent;
            stored.error = t.error;
            stored.date.clone_from(&t.date);
        }
    }
    Ok(repo)
}

/// Builds the tracked frames of `seq`, with `reference_from_image` = the transform
/// `image_to_reference` (a PLUS name such as `"ImageToReference"`) resolved per frame through a
/// repository holding `config`'s calibrations and the frame's own transforms.
///
/// Each frame gets a fresh copy of the config's repository plus its own transforms (PLUS keeps one
/// repository for the whole sequence, so a transform missing from a frame would silently keep the
/// previous frame's value there; here it is simply missing).
///
/// A frame is `valid` when every link of its chain has status OK, its `ImageStatus` is OK and the
/// composed matrix is usable. Decision on bad matrices: a link whose status is OK but whose matrix
/// is NaN/infinite, not affine or singular is an error naming the frame and the field (the file
/// claims a pose it does not have); a link whose status is not OK only makes the frame invalid,
/// whatever its matrix holds (PLUS writes placeholders there). Invalid frames carry a blank image
/// (shared) when they have none. `segment` comes from a `SegmentId` field (0 when absent);
/// `timestamp_s` from `Timestamp` (0 when absent, as in PLUS).
pub fn frames_from_sequence(
    seq: &Sequence,
    config: Option<&PlusConfig>,
    image_to_reference: &str,
) -> Result<Vec<TrackedFrame>, IoError> {
    let path = sequence_path(seq);
    let [width, height] = seq.image_size;
    if width == 0 || height == 0 {
        return Err(IoError::BadSequence {
            path,
            problem: "the sequence holds no image data (tracking only): nothing to compound".to_string(),
        });
    }
    if seq.orientation != UsImageOrientation::Mf {
        return Err(IoError::BadSequence {
            path,
            problem: format!(
                "frames are {} in {} orientation; compounding needs B-mode frames in MF orientation",
                seq.image_type.igsio_name(),
                seq.orientation.igsio_name()
            ),
        });
    }
    let query = TransformName::parse(image_to_reference).map_err(|source| IoError::Transform {
        path: path.clone(),
        frame: None,
        source,
    })?;
    let base = match config {
        Some(c) => repository_from_config(c)?,
        None => TransformRepository::new(),
    };
    let config_path = config.map_or_else(|| path.clone(), |c| c.source.clone());
    let blank = GrayImage::filled(width, height, 0).map_err(|e| IoError::BadSequence {
        path: path.clone(),
        problem: e.to_string(),
    })?;
    let mut out = Vec::with_capacity(seq.frames.len());
    for (index, frame) in seq.frames.iter().enumerate() {
        let mut repo = base.clone();
        for t in &frame.transforms {
            if t.name.from == t.name.to {
                // PLUS refuses "AToA" with an error and goes on; so does this.
                continue;
            }
            repo.set_transform(
                &t.name,
                t.matrix,
                t.status.unwrap_or(ToolStatus::Ok),
                TransformOrigin::Frame,
            )
            .map_err(|source| IoError::Transform {
                path: path.clone(),
                frame: Some(index),
                source,
            })?;
        }
        let bad_link = |name: &TransformName, repo: &TransformRepository| -> IoError {
            let stored = repo.stored(name);
            let from_config = stored.is_some_and(|s| s.origin == TransformOrigin::Config);
            IoError::BadTransform {
                path: if from_config {
                    config_path.clone()
                } else {
                    path.clone()
                },
                frame: index,
                field: if from_config {
                    format!("CoordinateDefinitions transform {name}")
                } else {
                    format!("{name}Transform")
                },
                problem: stored
                    .map_or("is not usable", |s| matrix_problem(&s.matrix))
                    .to_string(),
            }
        };
        let composed = match repo.get_transform(&query) {
            Ok(c) => c,
            Err(TransformError::Singular { name }) => return Err(bad_link(&name, &repo)),
            Err(source) => {
                return Err(IoError::Transform {
                    path: path.clone(),
                    frame: Some(index),
                    source,
                });
            }
        };
        for link in &composed.chain {
            if let Some(stored) = repo.stored(&link.name)
                && stored.status.is_ok()
                && !matrix_is_usable(&stored.matrix)
            {
                return Err(bad_link(&link.name, &repo));
            }
        }
        let matrix = composed.matrix.unwrap_or_else(Matrix4::identity);
        let image_ok = frame.image.is_some() && frame.image_status_ok;
        let valid = composed.status.is_ok() && image_ok && matrix_is_usable(&matrix);
        let segment = match frame.field("SegmentId") {
            None => 0,
            Some(v) => v.trim().parse::<u32>().map_err(|_| IoError::BadNumber {
                path: path.clone(),
                field: format!("frame {index}: SegmentId"),
                value: v.to_string(),
                expected: "a non-negative integer".to_string(),
            })?,
        };
        out.push(TrackedFrame {
            image: frame.image.clone().unwrap_or_else(|| blank.clone()),
            reference_from_image: matrix,
            timestamp_s: frame.timestamp_s.unwrap_or(0.0),
            valid,
            segment,
        });
    }
    Ok(out)
}
