//! One compounding job, frames to volume: the output extent, PLUS's `SkipInterval`, segment
//! corrections, the frame loop, hole filling, with timings and a progress callback. `marus compound`,
//! Python's `compound` and `compound_plus`, and the controller's offline rebuilds all call
//! [`compound_job`], so that "byte-identical to `marus compound`" holds by construction.
//!
//! ```text
//!  FrameSource (kept frames, or frames built one at a time, e.g. from a numpy array)
//!     | placements --> GeometrySpec::Auto: PLUS's extent (every valid frame)
//!     | every skip_interval-th frame --> Compounder::add_frame   (insert_s)
//!     v
//!  snapshot: hole filling + read-back                            (fill_s)   --> CompoundResult
//! ```

use std::time::Instant;

use nalgebra::{Isometry3, Matrix4};

use super::extent::plus_auto_geometry_of;
use super::{CompoundConfig, CompoundError, CompoundStats, Compounder, CompounderOptions};
use crate::backend::BackendInfo;
use crate::frame::{SegmentId, TrackedFrame};
use crate::geometry::VolumeGeometry;
use crate::volume::Volume;

/// The output lattice of a job.
#[derive(Debug, Clone, PartialEq)]
pub enum GeometrySpec {
    /// PLUS's automatic extent from the frames, with this spacing (mm).
    Auto {
        /// Voxel spacing, mm.
        spacing_mm: [f64; 3],
        /// PLUS `RecomputeOutputSpacing`.
        recompute_spacing_z: bool,
    },
    /// An explicit box.
    Explicit(VolumeGeometry),
}

/// What the extent needs of a frame: its size, pose and validity, not its pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePlacement {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// Pixel `(column, row, 0, 1)` to reference mm.
    pub reference_from_image: Matrix4<f64>,
    /// False for a frame that is never compounded.
    pub valid: bool,
}

impl FramePlacement {
    /// The placement of a frame.
    pub fn of(frame: &TrackedFrame) -> Self {
        Self {
            width: frame.image.width(),
            height: frame.image.height(),
            reference_from_image: frame.reference_from_image,
            valid: frame.valid,
        }
    }
}

/// The frames of a job, in acquisition order. A source may build each frame when it is asked for
/// (the Python binding borrows one numpy array and copies a frame at a time), so a job never holds
/// more than the compounder's own copy.
pub trait FrameSource {
    /// How many frames.
    fn len(&self) -> usize;
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Frame `index`'s placement (for the extent).
    fn placement(&self, index: usize) -> FramePlacement;
    /// Frame `index` itself.
    fn frame(&self, index: usize) -> Result<TrackedFrame, CompoundError>;
}

impl FrameSource for [TrackedFrame] {
    fn len(&self) -> usize {
        <[TrackedFrame]>::len(self)
    }
    fn placement(&self, index: usize) -> FramePlacement {
        FramePlacement::of(&self[index])
    }
    fn frame(&self, index: usize) -> Result<TrackedFrame, CompoundError> {
        // The image is shared (`Arc`), so this copies a pose, not pixels.
        Ok(self[index].clone())
    }
}

/// What a job computes, besides its frames.
#[derive(Debug, Clone, Copy)]
pub struct CompoundJob<'a> {
    /// Compounding parameters (`skip_interval` included).
    pub config: &'a CompoundConfig,
    /// The output lattice.
    pub geometry: &'a GeometrySpec,
    /// Backend and limits.
    pub options: &'a CompounderOptions,
    /// Rigid corrections of segments, set before the first frame.
    pub corrections: &'a [(SegmentId, Isometry3<f64>)],
    /// Also read back PLUS's accumulation buffer (one more pass over the volume).
    pub accumulation: bool,
}

impl<'a> CompoundJob<'a> {
    /// A job without corrections that does not read the accumulation buffer back.
    pub fn new(
        config: &'a CompoundConfig,
        geometry: &'a GeometrySpec,
        options: &'a CompounderOptions,
    ) -> Self {
        Self {
            config,
            geometry,
            options,
            corrections: &[],
            accumulation: false,
        }
    }
}

/// Where a job's time went, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CompoundTimings {
    /// The extent and the compounder (volume allocation, backend start).
    pub setup_s: f64,
    /// Every frame added and compounded, the backend idle.
    pub insert_s: f64,
    /// Hole filling and the read-back of the volume (the snapshot).
    pub fill_s: f64,
}

/// What a job produced.
#[derive(Debug, Clone)]
pub struct CompoundResult {
    /// The volume.
    pub volume: Volume,
    /// PLUS's accumulation buffer, when the job asked for it.
    pub accumulation: Option<Vec<u16>>,
    /// Counters (frames used/skipped, bytes).
    pub stats: CompoundStats,
    /// Frames left out by `SkipInterval`.
    pub frames_skipped_by_interval: u64,
    /// The backend/adapter used.
    pub backend: BackendInfo,
    /// Where the time went.
    pub timings: CompoundTimings,
}

impl CompoundResult {
    /// The result of `compounder`, whose snapshot `volume` is.
    pub(super) fn of(
        compounder: &Compounder,
        volume: Volume,
        accumulation: Option<Vec<u16>>,
        frames_skipped_by_interval: u64,
        timings: CompoundTimings,
    ) -> Self {
        Self {
            volume,
            accumulation,
            stats: compounder.stats().clone(),
            frames_skipped_by_interval,
            backend: compounder.backend_info().clone(),
            timings,
        }
    }
}

/// Runs a job (see the module docs). `progress` is called with (frames done, frames total) as batches
/// complete, and once at the end.
pub fn compound_job<S: FrameSource + ?Sized>(
    frames: &S,
    job: &CompoundJob<'_>,
    mut progress: impl FnMut(usize, usize),
) -> Result<CompoundResult, CompoundError> {
    let started = Instant::now();
    job.config.validate()?;
    let geometry = match job.geometry {
        GeometrySpec::Auto {
            spacing_mm,
            recompute_spacing_z,
        } => plus_auto_geometry_of(
            (0..frames.len()).map(|i| frames.placement(i)),
            *spacing_mm,
            job.config.mask.effective_clip(),
            *recompute_spacing_z,
        )?,
        GeometrySpec::Explicit(g) => g.clone(),
    };
    let mut compounder = Compounder::new(geometry, job.config.clone(), job.options.clone())?;
    for (segment, correction) in job.corrections {
        compounder.set_segment_correction(*segment, *correction);
    }
    let step = job.config.skip_interval.max(1) as usize;
    compounder.reserve_frames((0..frames.len()).step_by(step).filter_map(|i| {
        let placement = frames.placement(i);
        placement.valid.then_some((placement.width, placement.height))
    }))?;
    let inserting = Instant::now();
    let batch = job.options.batch_frames.max(1);
    let total = frames.len();
    let mut skipped_by_interval = 0;
    for i in 0..total {
        if i % step != 0 {
            skipped_by_interval += 1;
            continue;
        }
        compounder.add_frame(&frames.frame(i)?)?;
        if (i + 1) % batch == 0 {
            progress(i + 1, total);
        }
    }
    compounder.finish()?;
    let filling = Instant::now();
    let volume = compounder.snapshot()?;
    let done = Instant::now();
    progress(total, total);
    let accumulation = job.accumulation.then(|| compounder.accumulation()).transpose()?;
    let timings = CompoundTimings {
        setup_s: (inserting - started).as_secs_f64(),
        insert_s: (filling - inserting).as_secs_f64(),
        fill_s: (done - filling).as_secs_f64(),
    };
    Ok(CompoundResult::of(
        &compounder,
        volume,
        accumulation,
        skipped_by_interval,
        timings,
    ))
}

/// Compounds kept `frames` (every `config.skip_interval`-th) into one volume, with PLUS's accumulation
/// buffer: [`compound_job`] without corrections.
pub fn compound(
    frames: &[TrackedFrame],
    geometry: &GeometrySpec,
    config: &CompoundConfig,
    options: &CompounderOptions,
    progress: impl FnMut(usize, usize),
) -> Result<CompoundResult, CompoundError> {
    let job = CompoundJob {
        accumulation: true,
        ..CompoundJob::new(config, geometry, options)
    };
    compound_job(frames, &job, progress)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::compound::{Accumulation, BackendChoice};
    use crate::image::GrayImage;

    /// A tilted sweep of 40 frames of 60 x 50 pixels in two segments, built on demand.
    struct Generated {
        broken: Option<usize>,
    }

    impl Generated {
        fn pose(index: usize) -> Matrix4<f64> {
            let i = index as f64;
            let rotation = UnitQuaternion::from_euler_angles(0.2 * (i * 0.3).sin(), 0.1, 0.05);
            Isometry3::from_parts(Translation3::new(1.0, 0.5, 2.0 + 0.3 * i), rotation).to_homogeneous()
                * Matrix4::new_nonuniform_scaling(&Vector3::new(0.2, 0.2, 1.0))
        }
    }

    impl FrameSource for Generated {
        fn len(&self) -> usize {
            40
        }
        fn placement(&self, index: usize) -> FramePlacement {
            FramePlacement {
                width: 60,
                height: 50,
                reference_from_image: Self::pose(index),
                valid: true,
            }
        }
        fn frame(&self, index: usize) -> Result<TrackedFrame, CompoundError> {
            let size = if self.broken == Some(index) { 10 } else { 60 * 50 };
            let pixels: Vec<u8> = (0..size).map(|k| ((k * 37 + index * 11) % 251) as u8).collect();
            let image =
                GrayImage::new(60, 50, pixels).map_err(|source| CompoundError::BadFrame { index, source })?;
            let mut frame = TrackedFrame::new(image, Self::pose(index), index as f64 * 0.02);
            frame.segment = u32::from(index >= 20);
            Ok(frame)
        }
    }

    fn config(skip_interval: u32) -> CompoundConfig {
        CompoundConfig {
            accumulation: Accumulation::Plus,
            skip_interval,
            ..CompoundConfig::default()
        }
    }

    fn auto_half_millimetre() -> GeometrySpec {
        GeometrySpec::Auto {
            spacing_mm: [0.5; 3],
            recompute_spacing_z: false,
        }
    }

    fn options() -> CompounderOptions {
        CompounderOptions {
            backend: BackendChoice::Cpu,
            ..CompounderOptions::default()
        }
    }

    /// A job equals the hand-written loop it replaces: extent from the placements, corrections set
    /// first, every `skip_interval`-th frame; the same voxels, byte for byte.
    #[test]
    fn a_job_on_generated_frames_equals_the_compounder_loop() {
        let source = Generated { broken: None };
        let correction = Isometry3::from_parts(
            Translation3::new(0.4, -0.3, 0.2),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.02),
        );
        let geometry = auto_half_millimetre();
        let (config, options) = (config(3), options());
        let job = CompoundJob {
            config: &config,
            geometry: &geometry,
            options: &options,
            corrections: &[(1, correction)],
            accumulation: true,
        };
        let result = compound_job(&source, &job, |_, _| {}).unwrap();

        let frames: Vec<TrackedFrame> = (0..source.len()).map(|i| source.frame(i).unwrap()).collect();
        let extent = super::super::plus_auto_geometry(&frames, [0.5; 3], None, false).unwrap();
        let mut compounder = Compounder::new(extent, config.clone(), options).unwrap();
        compounder.set_segment_correction(1, correction);
        for frame in frames.iter().step_by(3) {
            compounder.add_frame(frame).unwrap();
        }
        let expected = compounder.snapshot().unwrap();
        let differing = result
            .volume
            .voxels
            .iter()
            .zip(&expected.voxels)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(result.volume.geometry, expected.geometry);
        assert_eq!(differing, 0, "voxels differing from the hand-written loop");
        assert!(expected.voxels.iter().filter(|v| **v != 0).count() > 1000);
        assert_eq!(result.frames_skipped_by_interval, 40 - 14);
        assert_eq!(result.stats.frames_accepted, 14);
        assert_eq!(result.accumulation.map(|a| a.len()), Some(expected.voxels.len()));
    }

    /// The error of a job over every frame of `source`, without corrections, which must fail.
    fn failed_job(source: &Generated, options: &CompounderOptions) -> CompoundError {
        let (geometry, config) = (auto_half_millimetre(), config(1));
        let job = CompoundJob {
            config: &config,
            geometry: &geometry,
            options,
            corrections: &[],
            accumulation: false,
        };
        compound_job(source, &job, |_, _| {}).unwrap_err()
    }

    /// A job whose frames exceed the frame-memory cap reserves only up to the cap and fails on the
    /// first frame past it with the cap's error, naming the bytes.
    #[test]
    fn frames_past_the_cap_fail_with_the_cap_error() {
        let options = CompounderOptions {
            max_frame_bytes: 5 * 60 * 50,
            ..options()
        };
        let error = failed_job(&Generated { broken: None }, &options);
        assert!(
            matches!(
                error,
                CompoundError::FrameMemory {
                    needed_bytes: 18_000,
                    cap_bytes: 15_000
                }
            ),
            "{error}"
        );
    }

    /// A source's bad frame fails the job with the frame's index, not a panic.
    #[test]
    fn a_bad_frame_names_its_index() {
        let error = failed_job(&Generated { broken: Some(7) }, &options());
        assert!(
            matches!(error, CompoundError::BadFrame { index: 7, .. }),
            "{error}"
        );
        assert!(error.to_string().starts_with("frame 7: "), "{error}");
    }
}
