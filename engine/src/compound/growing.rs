//! A volume compounded as frames arrive, for a live stream whose final extent is not known yet
//! (`marus live`).
//!
//! With an explicit extent frames go straight into the final volume. With PLUS's automatic extent the
//! extent depends on every frame, so frames are compounded into a working volume padded around the
//! frames so far (rebuilt from the kept frames when a frame leaves it), and [`GrowingVolume::finish`]
//! compounds the kept frames once into the exact PLUS extent with [`compound_job`]: the result is then
//! byte for byte what `marus compound` makes of the same frames.
//!
//! ```text
//!  add(frame) --inside the working box--> Compounder::add_frame
//!             --outside--> working box = PLUS extent of the frames so far, padded; every kept frame replayed
//!  snapshot() --> the working volume (live view)        finish() --> compound_job on the kept frames
//! ```

use nalgebra::Vector4;

use super::extent::{clip_corners, plus_auto_geometry_of};
use super::job::{CompoundJob, CompoundResult, CompoundTimings, FramePlacement, GeometrySpec, compound_job};
use super::{CompoundConfig, CompoundError, Compounder, CompounderOptions};
use crate::frame::TrackedFrame;
use crate::geometry::VolumeGeometry;
use crate::volume::Volume;

/// Padding of the working volume around the frames so far, as a fraction of their extent.
const WORKING_PADDING: f64 = 0.5;
/// The least padding of the working volume, mm.
const MIN_WORKING_PADDING_MM: f64 = 10.0;

/// The volume being compounded live (see the module docs for the two extent cases).
pub struct GrowingVolume {
    config: CompoundConfig,
    options: CompounderOptions,
    spec: GeometrySpec,
    /// Every frame received, and whether it is compounded (PLUS `SkipInterval`).
    frames: Vec<(TrackedFrame, bool)>,
    working: Option<Compounder>,
    rebuilds: u64,
}

impl GrowingVolume {
    /// An empty volume with these parameters and this output lattice.
    pub fn new(config: CompoundConfig, options: CompounderOptions, spec: GeometrySpec) -> Self {
        Self {
            config,
            options,
            spec,
            frames: Vec::new(),
            working: None,
            rebuilds: 0,
        }
    }

    /// How often the working volume was rebuilt because a frame left it.
    pub fn rebuilds(&self) -> u64 {
        self.rebuilds
    }

    /// Frames received so far.
    pub fn frames_received(&self) -> usize {
        self.frames.len()
    }

    fn clip(&self) -> Option<([i32; 2], [i32; 2])> {
        self.config.mask.effective_clip()
    }

    fn compounder(&self, geometry: VolumeGeometry) -> Result<Compounder, CompoundError> {
        Compounder::new(geometry, self.config.clone(), self.options.clone())
    }

    /// A fresh compounder on `geometry` with every kept frame replayed in order.
    fn rebuilt(&self, geometry: VolumeGeometry) -> Result<Compounder, CompoundError> {
        let mut c = self.compounder(geometry)?;
        for (frame, compound) in &self.frames {
            if *compound {
                c.add_frame(frame)?;
            }
        }
        Ok(c)
    }

    /// Keeps a frame and compounds it (every `skip_interval`-th), growing the working volume when the
    /// frame leaves it.
    pub fn add(&mut self, frame: TrackedFrame) -> Result<(), CompoundError> {
        let compound = self
            .frames
            .len()
            .is_multiple_of(self.config.skip_interval.max(1) as usize);
        self.frames.push((frame, compound));
        let Some((frame, _)) = self.frames.last() else {
            return Ok(());
        };
        match &self.spec {
            GeometrySpec::Explicit(g) => {
                if self.working.is_none() {
                    self.working = Some(self.compounder(g.clone())?);
                }
                if compound && let Some(c) = self.working.as_mut() {
                    c.add_frame(frame)?;
                }
            }
            GeometrySpec::Auto { spacing_mm, .. } => {
                let inside = self
                    .working
                    .as_ref()
                    .is_some_and(|c| frame_inside(c.geometry(), frame, self.clip()));
                if inside {
                    if compound && let Some(c) = self.working.as_mut() {
                        c.add_frame(frame)?;
                    }
                } else if frame.valid && frame.pose_is_usable() {
                    let placements = self.frames.iter().map(|(f, _)| FramePlacement::of(f));
                    let tight = plus_auto_geometry_of(placements, *spacing_mm, self.clip(), false)?;
                    self.working = Some(self.rebuilt(padded(&tight)?)?);
                    self.rebuilds += 1;
                }
            }
        }
        Ok(())
    }

    /// The working volume now (hole-filled if configured), or `None` before the first usable frame.
    pub fn snapshot(&mut self) -> Result<Option<Volume>, CompoundError> {
        self.working.as_mut().map(Compounder::snapshot).transpose()
    }

    /// The final volume: the working one for an explicit extent, else every kept frame compounded once
    /// into the exact PLUS extent.
    pub fn finish(self) -> Result<CompoundResult, CompoundError> {
        let skipped = self.frames.iter().filter(|(_, compound)| !compound).count() as u64;
        match &self.spec {
            GeometrySpec::Explicit(_) => {
                let Some(mut c) = self.working else {
                    return Err(CompoundError::NoFrames);
                };
                let started = std::time::Instant::now();
                let volume = c.snapshot()?;
                let timings = CompoundTimings {
                    fill_s: started.elapsed().as_secs_f64(),
                    ..CompoundTimings::default()
                };
                Ok(CompoundResult::of(&c, volume, None, skipped, timings))
            }
            GeometrySpec::Auto { .. } => {
                // The working compounder's memory is given back before the final one is allocated.
                drop(self.working);
                let frames: Vec<TrackedFrame> = self.frames.into_iter().map(|(f, _)| f).collect();
                let job = CompoundJob::new(&self.config, &self.spec, &self.options);
                compound_job(&frames[..], &job, |_, _| {})
            }
        }
    }
}

/// Whether the frame's clip-rectangle corners fall inside `g`.
fn frame_inside(g: &VolumeGeometry, frame: &TrackedFrame, clip: Option<([i32; 2], [i32; 2])>) -> bool {
    let volume_from_image = g.volume_from_reference() * frame.reference_from_image;
    clip_corners(frame.image.width(), frame.image.height(), clip)
        .iter()
        .all(|&(x, y)| {
            let p = volume_from_image * Vector4::new(x, y, 0.0, 1.0);
            (0..3).all(|a| p[a] >= 0.0 && p[a] <= f64::from(g.dims[a] - 1))
        })
}

/// `tight` grown on every side by [`WORKING_PADDING`] of its extent (at least
/// [`MIN_WORKING_PADDING_MM`]).
fn padded(tight: &VolumeGeometry) -> Result<VolumeGeometry, CompoundError> {
    let mut origin = tight.origin_mm;
    let mut dims = tight.dims;
    for a in 0..3 {
        let span = f64::from(tight.dims[a] - 1) * tight.spacing_mm[a];
        let pad_voxels = ((span * WORKING_PADDING).max(MIN_WORKING_PADDING_MM) / tight.spacing_mm[a]).ceil();
        origin[a] -= pad_voxels * tight.spacing_mm[a];
        dims[a] += 2 * pad_voxels as u32;
    }
    Ok(VolumeGeometry::new(origin, tight.spacing_mm, dims)?)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};

    use super::*;
    use crate::compound::{Accumulation, BackendChoice};
    use crate::image::GrayImage;

    /// A 60-frame sweep 1 mm a frame along x (with a slow tilt), 40 x 30 pixels of 0.25 mm: it leaves
    /// any box padded around its first frames.
    fn sweep() -> Vec<TrackedFrame> {
        (0..60)
            .map(|i| {
                let t = f64::from(i);
                let rotation = UnitQuaternion::from_euler_angles(0.1 * (t * 0.2).sin(), 0.05, 1.5);
                let pose = Isometry3::from_parts(Translation3::new(t, 0.3 * t.sin(), 5.0), rotation);
                let pixels: Vec<u8> = (0..40 * 30)
                    .map(|k| ((k * 29 + i * 7) % 241 + 10) as u8)
                    .collect();
                let image = GrayImage::new(40, 30, pixels).unwrap();
                let scale = Matrix4::new_nonuniform_scaling(&Vector3::new(0.25, 0.25, 1.0));
                TrackedFrame::new(image, pose.to_homogeneous() * scale, t * 0.02)
            })
            .collect()
    }

    fn config() -> CompoundConfig {
        CompoundConfig {
            accumulation: Accumulation::Plus,
            skip_interval: 2,
            ..CompoundConfig::default()
        }
    }

    fn options() -> CompounderOptions {
        CompounderOptions {
            backend: BackendChoice::Cpu,
            ..CompounderOptions::default()
        }
    }

    /// The frames compounded by the one-shot job, as `marus compound` does.
    fn one_shot(frames: &[TrackedFrame], spec: &GeometrySpec) -> CompoundResult {
        let (config, options) = (config(), options());
        compound_job(frames, &CompoundJob::new(&config, spec, &options), |_, _| {}).unwrap()
    }

    fn differing(a: &Volume, b: &Volume) -> usize {
        a.voxels.iter().zip(&b.voxels).filter(|(x, y)| x != y).count()
    }

    /// Streamed with PLUS's automatic extent, the working volume grows (it is rebuilt as the sweep
    /// leaves it), every snapshot holds the frames so far, and the final volume is the one-shot job's.
    #[test]
    fn a_streamed_sweep_grows_the_working_volume_and_ends_as_the_one_shot_job() {
        let frames = sweep();
        let spec = GeometrySpec::Auto {
            spacing_mm: [0.5; 3],
            recompute_spacing_z: false,
        };
        let mut live = GrowingVolume::new(config(), options(), spec.clone());
        assert!(live.snapshot().unwrap().is_none());
        for (i, frame) in frames.iter().enumerate() {
            live.add(frame.clone()).unwrap();
            if i % 15 == 14 {
                let snapshot = live.snapshot().unwrap().unwrap();
                let clip = config().mask.effective_clip();
                let outside = frames[..=i]
                    .iter()
                    .filter(|f| !frame_inside(&snapshot.geometry, f, clip))
                    .count();
                assert_eq!(
                    outside,
                    0,
                    "frames so far outside the working volume after {}",
                    i + 1
                );
                assert!(snapshot.voxels.iter().filter(|v| **v != 0).count() > 100);
            }
        }
        assert_eq!(live.frames_received(), 60);
        assert!(live.rebuilds() >= 2, "rebuilds: {}", live.rebuilds());
        let streamed = live.finish().unwrap();
        let one_shot = one_shot(&frames, &spec);
        assert_eq!(streamed.volume.geometry, one_shot.volume.geometry);
        assert_eq!(differing(&streamed.volume, &one_shot.volume), 0);
        assert_eq!(streamed.frames_skipped_by_interval, 30);
    }

    /// With an explicit extent frames go straight into the final volume: the same bytes as the job.
    #[test]
    fn an_explicit_extent_is_compounded_in_place() {
        let frames = sweep();
        let geometry = VolumeGeometry::new(
            Vector3::new(-12.0, -12.0, -12.0),
            Vector3::repeat(0.5),
            [170, 60, 60],
        )
        .unwrap();
        let spec = GeometrySpec::Explicit(geometry);
        let mut live = GrowingVolume::new(config(), options(), spec.clone());
        for frame in &frames {
            live.add(frame.clone()).unwrap();
        }
        assert_eq!(live.rebuilds(), 0);
        let streamed = live.finish().unwrap();
        let one_shot = one_shot(&frames, &spec);
        assert!(one_shot.volume.voxels.iter().filter(|v| **v != 0).count() > 1000);
        assert_eq!(differing(&streamed.volume, &one_shot.volume), 0);
        assert_eq!(streamed.frames_skipped_by_interval, 30);
    }

    /// A stream that ends before its first frame says so.
    #[test]
    fn no_frame_is_an_error_not_an_empty_volume() {
        let geometry = VolumeGeometry::new(Vector3::zeros(), Vector3::repeat(0.5), [10, 10, 10]).unwrap();
        let live = GrowingVolume::new(config(), options(), GeometrySpec::Explicit(geometry));
        assert!(matches!(live.finish(), Err(CompoundError::NoFrames)));
    }
}
