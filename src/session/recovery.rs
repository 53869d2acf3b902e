//! Recovering a sweep folder that a dead run left (killed, out of power): the recording is rebuilt from
//! its journal `recording.partial/` (a cut-short last record is dropped), and the volumes are compounded
//! from the recovered frames.
//!
//! ```text
//!   DIR/recording.partial/ --recover--> DIR/recording.igs.mha --Recording::read--> compounded frames
//!        --> DIR/volume.mha (their ImageToReference: the compensated volume)
//!        --> DIR/volume_uncompensated.mha (every segment with the first segment's correction)
//! ```
//!
//! The run's planned volume box died with it, so both volumes have PLUS's automatic extent around the
//! frames (as `marus compound` gives), not the live volume's box. The journal is left in place: recovery
//! only adds files, and a second recovery gives the same ones.

use std::path::{Path, PathBuf};

use marus_drivers::recording::{Recording, RecordingError, partial_dir_for, recover};
use marus_engine::compound::CompoundError;
use marus_engine::io::{VolumeWriteOptions, write_volume};
use marus_engine::{TrackedFrame, Volume};
use nalgebra::{Isometry3, Matrix3, Matrix4, Translation3, UnitQuaternion};

use crate::runner::{RunOptions, uncompensated_volume};

/// Why a sweep folder could not be recovered.
#[derive(Debug, thiserror::Error)]
pub enum RecoveryError {
    /// There is no journal to recover from.
    #[error("{}: no recording.partial/ to recover from{}", dir.display(), if *finished {
        " (the recording was finished: recording.igs.mha is complete)"
    } else {
        ": not a sweep folder, or its run recorded nothing"
    })]
    NoJournal {
        /// The folder.
        dir: PathBuf,
        /// `recording.igs.mha` is there.
        finished: bool,
    },
    /// The settings cannot be used.
    #[error("run options: {0}")]
    RunOptions(#[source] marus_drivers::settings::InvalidSetting),
    /// The journal could not be read or the recording written.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// Compounding the recovered frames failed.
    #[error("compounding the recovered frames: {0}")]
    Compound(#[from] CompoundError),
    /// A volume could not be written.
    #[error("writing {path}: {source}")]
    Output {
        /// The file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: Box<marus_engine::io::IoError>,
    },
}

/// What a recovery wrote.
#[derive(Debug, Clone)]
pub struct RecoveredSweep {
    /// `recording.igs.mha`.
    pub recording: PathBuf,
    /// Frames recovered.
    pub frames: usize,
    /// Of those, frames that had been compounded (they make the volumes).
    pub compounded: usize,
    /// Segments among the compounded frames.
    pub segments: usize,
    /// `volume.mha`, when a frame was compounded.
    pub volume: Option<PathBuf>,
    /// `volume_uncompensated.mha`, when a frame of the first segment was compounded (it gives the first
    /// segment's correction).
    pub volume_uncompensated: Option<PathBuf>,
}

/// Rebuilds `dir/recording.igs.mha` from `dir/recording.partial/` and compounds the volumes with the
/// spacing, method and backend of `options`.
pub fn recover_sweep(dir: &Path, options: &RunOptions) -> Result<RecoveredSweep, RecoveryError> {
    options.validate().map_err(RecoveryError::RunOptions)?;
    let recording = dir.join("recording.igs.mha");
    let partial = partial_dir_for(&recording);
    if !partial.is_dir() {
        return Err(RecoveryError::NoJournal {
            dir: dir.to_path_buf(),
            finished: recording.is_file(),
        });
    }
    // A run killed while finishing may have left a cut recording.igs.mha: the journal replaces it, and
    // a recovery cut short itself leaves no half-written recording behind.
    let staging = dir.join("recording.recovering.igs.mha");
    let frames = recover(&partial, &staging)?;
    std::fs::rename(&staging, &recording).map_err(|source| RecordingError::Io {
        path: recording.clone(),
        source,
    })?;
    let recovered = Recording::read(&recording)?;
    let placed = compounded_frames(&recovered);
    let mut segments: Vec<u32> = placed.iter().map(|p| p.segment).collect();
    segments.sort_unstable();
    segments.dedup();
    let write = |name: &str, volume: &Volume| -> Result<PathBuf, RecoveryError> {
        let path = dir.join(name);
        write_volume(&path, volume, VolumeWriteOptions::default()).map_err(|source| {
            RecoveryError::Output {
                path: path.clone(),
                source: Box::new(source),
            }
        })?;
        Ok(path)
    };
    // Already in the object frame: compounded as they are, on the same automatic extent.
    let object_frames: Vec<TrackedFrame> = placed
        .iter()
        .map(|p| TrackedFrame {
            reference_from_image: p.reference_from_image,
            ..p.segment_local.clone()
        })
        .collect();
    let volume = uncompensated_volume(&object_frames, &Isometry3::identity(), options)?
        .map(|(v, _)| write("volume.mha", &v))
        .transpose()?;
    let volume_uncompensated = match first_segment_correction(&placed) {
        Some(object_from_base) => {
            let base_frames: Vec<TrackedFrame> = placed.iter().map(|p| p.segment_local.clone()).collect();
            uncompensated_volume(&base_frames, &object_from_base, options)?
                .map(|(v, _)| write("volume_uncompensated.mha", &v))
                .transpose()?
        }
        None => None,
    };
    Ok(RecoveredSweep {
        recording,
        frames,
        compounded: placed.len(),
        segments: segments.len(),
        volume,
        volume_uncompensated,
    })
}

/// A recovered frame that had been compounded, placed both ways.
struct PlacedFrame {
    segment: u32,
    /// In the object frame at the start (the recording's `ImageToReference`).
    reference_from_image: Matrix4<f64>,
    /// In the robot base frame (`ProbeToBase * ImageToProbe`), as the run compounded it.
    segment_local: TrackedFrame,
}

fn compounded_frames(recording: &Recording) -> Vec<PlacedFrame> {
    recording
        .frames
        .iter()
        .filter(|f| f.compounded)
        .filter_map(|f| {
            let reference_from_image = f.reference_from_image?;
            let base_from_image = f.base_from_probe?.to_homogeneous() * f.probe_from_image;
            Some(PlacedFrame {
                segment: f.segment,
                reference_from_image,
                segment_local: TrackedFrame {
                    image: f.image.clone(),
                    reference_from_image: base_from_image,
                    timestamp_s: f.time_s,
                    valid: true,
                    segment: f.segment,
                },
            })
        })
        .collect()
}

/// The first segment's correction, `object_from_base`, read off its first compounded frame:
/// `ImageToReference * inverse(ProbeToBase * ImageToProbe)`.
fn first_segment_correction(frames: &[PlacedFrame]) -> Option<Isometry3<f64>> {
    let first = frames.iter().find(|p| p.segment == 0)?;
    let base_from_image = first.segment_local.reference_from_image;
    let object_from_base = first.reference_from_image * base_from_image.try_inverse()?;
    // The recording's matrices are text with a finite number of digits, and the pixel scale is in both
    // factors: the product is rigid only to that precision, so it is snapped to the nearest rotation.
    let r: Matrix3<f64> = object_from_base.fixed_view::<3, 3>(0, 0).into_owned();
    let rotation = UnitQuaternion::from_matrix(&r);
    if (rotation.to_rotation_matrix().into_inner() - r).amax() > 1e-4
        || !object_from_base.iter().all(|v| v.is_finite())
    {
        return None;
    }
    let t = object_from_base.fixed_view::<3, 1>(0, 3).into_owned();
    Some(Isometry3::from_parts(Translation3::from(t), rotation))
}
