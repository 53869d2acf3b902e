//! Compounding: tracked frames in, a voxel volume out, on the GPU (wgpu) or the CPU (rayon).
//!
//! ```text
//!  TrackedFrame (u8 image, reference_from_image, segment)
//!     | add_frame: image copied once into the frame pool (device memory on the GPU backend)
//!     v
//!  volume_from_image = volume_from_reference * reference_from_segment (correction) * segment_from_image
//!     | params: PLUS fixed-point matrix, gather window, slabs the frame touches
//!     v
//!  forward splat (PNN / trilinear, PLUS's paste order)  |  order-free sums  |  VNN gather (backward)
//!     | per-voxel state u32 = grey value << 16 | PLUS accumulation (u16), one buffer per slab
//!     v
//!  fill_holes (resolve + PLUS hole filling) -> Volume (u8)
//! ```
//!
//! [`Compounder`] is the one type for all users: the live sweep controller (`add_frame` at 50 fps,
//! `set_segment_correction`, `snapshot` for the live view), the Python binding's `Compounder`, and
//! [`job`]'s one-shot [`compound_job`], which `marus compound` and Python's `compound` and
//! `compound_plus` call.
//!
//! Forward methods reproduce PLUS's sequential paster exactly: MEAN's per-step integer rounding depends
//! on the order of contributions, so each backend applies every voxel's contributions in PLUS's order
//! (the CPU by giving each voxel one owner, `cpu::paste`; the GPU by sorting a frame's contributions by
//! voxel, `cpu::sorted_paste` mirrors it). Corrections in the PLUS mode therefore re-compound by
//! replaying the kept frames (already on the device) in order; nothing is uploaded again but the
//! per-frame parameters.
//!
//! # Two MEANs
//! PLUS's MEAN truncates at every step (`out = (in*256 + out*acc) / (acc+256)`), so a voxel hit by 36
//! pixels of one frame ends up several grey levels below the true mean; with a PLUS config marus
//! reproduces it ([`Accumulation::Plus`]). Without one the default is the order-free mean
//! ([`Accumulation::OrderFree`]): integer sums added with atomics, divided once when the volume is
//! read, so no ordering is needed and every run, thread count and backend gives the same bytes. It is
//! also the more accurate one against an analytic phantom (nearest: MAE 1.10 against PLUS's 2.79 grey
//! levels, whose truncation biases it by -2; trilinear: 1.53 against 2.01;
//! `engine/tests/compound_backends.rs`). MAXIMUM and LATEST take PLUS's ordered paths in both modes.
//!
//! # Corrections and streaming
//! [`Compounder::set_segment_correction`] redoes only what depends on it, at the next `flush` or
//! `snapshot`, from the kept frames: the order-free mode subtracts that segment's frames with their
//! old pose and adds them with the new one ([`CompoundStats::frames_resummed`]); PLUS's ordered mean
//! zeroes the state and re-runs every kept frame ([`CompoundStats::replays`]). A correction set before
//! the segment's first frame is compounded costs nothing. Frames are compounded in batches of
//! [`CompounderOptions::batch_frames`] (default 64) as they arrive; `snapshot` flushes and resolves.

pub mod config;
pub mod extent;
pub mod fill;
pub mod growing;
pub mod job;
pub mod mask;
pub mod params;
pub mod plus;

use std::collections::HashMap;

use nalgebra::{Isometry3, Matrix4};

pub use config::{
    Accumulation, BackendChoice, CompoundConfig, Compounding, ConfigError, DEFAULT_ACCUMULATION, FanMask,
    HoleFillingElement, Method, PixelMask, PlusOptimization,
};
pub use extent::{plus_auto_geometry, plus_auto_geometry_of};
pub use growing::GrowingVolume;
pub use job::{
    CompoundJob, CompoundResult, CompoundTimings, FramePlacement, FrameSource, GeometrySpec, compound,
    compound_job,
};
pub use params::FrameSkip;
pub use plus::{
    DEFAULT_HOLE_FILLING, DEFAULT_SPACING_MM, PlusFileReconstruction, ReconstructionFileError,
    ReconstructionOverrides, plus_geometry, plus_reconstruction, reconstruction_from_file,
};

use crate::backend::{Backend, BackendInfo, Dispatch, FrameSlot, Kernels};
use crate::frame::{SegmentId, TrackedFrame};
use crate::geometry::{DEFAULT_MAX_VOLUME_BYTES, GeometryError, VolumeGeometry};
use crate::layout::{FillParams, state_acc};
use crate::volume::Volume;
use fill::FillTable;
use mask::RowSegments;

/// Why compounding failed.
#[derive(Debug, thiserror::Error)]
pub enum CompoundError {
    /// Bad parameters.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Bad or too large output geometry.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// No frame has a valid pose, so there is nothing to size the volume on.
    #[error("no frame has a valid pose: cannot choose the volume extent")]
    NoValidFrames,
    /// `--backend gpu` but no wgpu adapter exists.
    #[error("no GPU adapter is available (tried hardware adapters and wgpu's CPU fallback adapter): {0}")]
    NoAdapter(String),
    /// The GPU reported an error (out of memory, device lost, validation).
    #[error("GPU error: {0}")]
    Gpu(String),
    /// The volume cannot be split into slabs that fit one storage binding.
    #[error(
        "one z-plane of {plane_voxels} voxels x {halo} planes of hole-filling halo does not fit the largest storage binding ({max_binding_bytes} bytes)"
    )]
    SlabTooSmall {
        /// Voxels per z-plane.
        plane_voxels: u64,
        /// Planes a slab needs (hole-filling reach).
        halo: u32,
        /// The binding limit.
        max_binding_bytes: u64,
    },
    /// A stream ended before its first frame.
    #[error("no frame was received: nothing to compound")]
    NoFrames,
    /// A frame handed to a job is not a valid image.
    #[error("frame {index}: {source}")]
    BadFrame {
        /// The frame's index in the job.
        index: usize,
        /// What is wrong with it.
        source: crate::image::ImageError,
    },
    /// The host could not allocate the volume state.
    #[error("the volume state needs {bytes} bytes of host memory, which could not be allocated")]
    HostMemory {
        /// Bytes requested.
        bytes: u64,
    },
    /// The host could not allocate the room for a job's frames.
    #[error("keeping the job's frames needs {bytes} bytes of host memory, which could not be allocated")]
    FramePoolMemory {
        /// Bytes requested.
        bytes: u64,
    },
    /// Kept frames would exceed the frame-memory cap.
    #[error("keeping {needed_bytes} bytes of frames exceeds the frame memory cap of {cap_bytes} bytes")]
    FrameMemory {
        /// Bytes the frames would take.
        needed_bytes: u64,
        /// The cap.
        cap_bytes: u64,
    },
}

/// Tuning and limits of a [`Compounder`] that do not change the voxels.
#[derive(Debug, Clone, PartialEq)]
pub struct CompounderOptions {
    /// Backend choice.
    pub backend: BackendChoice,
    /// Largest storage binding to use (the device limit when `None`; tests lower it to exercise slabs).
    pub max_binding_bytes: Option<u64>,
    /// Cap on the memory of the volume state, counted at 8 bytes per voxel (4 of state, plus 4 of
    /// scratch, which the GPU always holds and the CPU backend only where a path needs it).
    pub max_volume_bytes: u128,
    /// Cap on the memory of kept frames.
    pub max_frame_bytes: u64,
    /// Flush pending frames after this many (streaming keeps latency bounded).
    pub batch_frames: usize,
}

impl Default for CompounderOptions {
    fn default() -> Self {
        Self {
            backend: BackendChoice::Auto,
            max_binding_bytes: None,
            max_volume_bytes: DEFAULT_MAX_VOLUME_BYTES,
            max_frame_bytes: 8 << 30,
            batch_frames: 64,
        }
    }
}

/// What happened to one frame given to [`Compounder::add_frame`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameOutcome {
    /// Kept and (at the next flush) compounded.
    Accepted,
    /// Not used, and why.
    Skipped(FrameSkip),
}

/// Counters of a [`Compounder`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CompoundStats {
    /// Frames kept for compounding.
    pub frames_accepted: u64,
    /// Frames refused by `add_frame` (invalid or bad pose).
    pub frames_skipped: u64,
    /// Kept frames that reached no voxel at the last compounding pass.
    pub frames_outside: u64,
    /// Image bytes copied to the backend's frame pool (device memory on the GPU).
    pub frame_bytes_uploaded: u64,
    /// Number of image uploads.
    pub frame_uploads: u64,
    /// Bytes of per-dispatch parameters uploaded.
    pub param_bytes_uploaded: u64,
    /// Times the volume was re-compounded from kept frames (segment corrections).
    pub replays: u64,
    /// Kernel dispatches recorded.
    pub dispatches: u64,
    /// Frames taken out of the order-free sums and added again with a new segment correction.
    pub frames_resummed: u64,
    /// PLUS-mode splats the GPU ran as the leader gather instead of the sorted paste (a frame whose
    /// contribution lists would not fit one storage binding, or whose runs could exceed a software
    /// adapter's loop cap).
    pub gathered_splats: u64,
}

#[derive(Debug, Clone)]
struct FrameRecord {
    slot: FrameSlot,
    width: u32,
    height: u32,
    segment_from_image: Matrix4<f64>,
    segment: SegmentId,
    row_offset: u32,
}

/// A volume being compounded: frames are added at any time, segments can be re-registered, and
/// `snapshot` returns the current volume (hole-filled if configured).
pub struct Compounder {
    geometry: VolumeGeometry,
    config: CompoundConfig,
    options: CompounderOptions,
    kernels: Backend,
    slabs: Vec<[u32; 2]>,
    fill: FillTable,
    frames: Vec<FrameRecord>,
    compounded: usize,
    needs_replay: bool,
    /// Order-free mode: segments whose compounded frames must leave the sums and come back.
    resum_segments: std::collections::HashSet<SegmentId>,
    /// The correction each compounded frame was compounded with (index = frame).
    compounded_with: Vec<Matrix4<f64>>,
    corrections: HashMap<SegmentId, Matrix4<f64>>,
    row_tables: Vec<([u32; 2], u32)>,
    rows: Vec<RowSegments>,
    stats: CompoundStats,
}

impl std::fmt::Debug for Compounder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Compounder")
            .field("dims", &self.geometry.dims)
            .field("backend", self.kernels.info())
            .field("frames", &self.frames.len())
            .finish_non_exhaustive()
    }
}

impl Compounder {
    /// A compounder for `geometry`, with the backend `options.backend` picks.
    pub fn new(
        geometry: VolumeGeometry,
        config: CompoundConfig,
        options: CompounderOptions,
    ) -> Result<Self, CompoundError> {
        config.validate()?;
        geometry.check_memory(8, options.max_volume_bytes)?;
        let kernels = Backend::create(options.backend)?;
        let device_limit = kernels.max_binding_bytes();
        let max_binding = options
            .max_binding_bytes
            .map_or(device_limit, |b| b.min(device_limit));
        let [nx, ny, nz] = geometry.dims;
        let plane = u64::from(nx) * u64::from(ny);
        let halo = config.hole_filling_reach();
        let slabs = params::slab_bounds(plane, nz, max_binding, halo).ok_or(CompoundError::SlabTooSmall {
            plane_voxels: plane,
            halo,
            max_binding_bytes: max_binding,
        })?;
        let fill = FillTable::new(&config.hole_filling);
        let mut kernels = kernels;
        kernels.allocate(geometry.dims, &slabs, &fill, config.uses_sums(), max_binding)?;
        Ok(Self {
            geometry,
            config,
            options,
            kernels,
            slabs,
            fill,
            frames: Vec::new(),
            compounded: 0,
            needs_replay: false,
            resum_segments: std::collections::HashSet::new(),
            compounded_with: Vec::new(),
            corrections: HashMap::new(),
            row_tables: Vec::new(),
            rows: Vec::new(),
            stats: CompoundStats::default(),
        })
    }

    /// The output lattice.
    pub fn geometry(&self) -> &VolumeGeometry {
        &self.geometry
    }

    /// The configuration.
    pub fn config(&self) -> &CompoundConfig {
        &self.config
    }

    /// Which backend (and adapter) runs the kernels.
    pub fn backend_info(&self) -> &BackendInfo {
        self.kernels.info()
    }

    /// The z ranges of the slabs the volume is split into.
    pub fn slabs(&self) -> &[[u32; 2]] {
        &self.slabs
    }

    /// Counters so far.
    pub fn stats(&self) -> &CompoundStats {
        &self.stats
    }

    /// Takes room in the backend's frame pool for frames of these sizes (columns, rows) before they are
    /// added: a job that knows its frames commits their memory up front (a run then does not stop midway
    /// for lack of it, and adding a frame is one copy). Room beyond the frame-memory cap is not taken;
    /// the cap is enforced when a frame is added.
    pub fn reserve_frames(
        &mut self,
        sizes: impl IntoIterator<Item = (u32, u32)>,
    ) -> Result<(), CompoundError> {
        let kept = self.kernels.frame_bytes();
        let wanted: u64 = sizes
            .into_iter()
            .map(|(w, h)| (u64::from(w) * u64::from(h)).div_ceil(4) * 4)
            .sum();
        let room = wanted.min(self.options.max_frame_bytes.saturating_sub(kept));
        self.kernels.reserve_frames(room)
    }

    /// Keeps `frame` for compounding (its image goes to the backend's frame pool once). Invalid
    /// frames and unusable poses are counted and skipped; they are not errors.
    pub fn add_frame(&mut self, frame: &TrackedFrame) -> Result<FrameOutcome, CompoundError> {
        if !frame.valid {
            self.stats.frames_skipped += 1;
            return Ok(FrameOutcome::Skipped(FrameSkip::Invalid));
        }
        if !frame.pose_is_usable() {
            self.stats.frames_skipped += 1;
            return Ok(FrameOutcome::Skipped(FrameSkip::BadPose));
        }
        let (width, height) = (frame.image.width(), frame.image.height());
        let needed = self.kernels.frame_bytes() + u64::from(width) * u64::from(height);
        if needed > self.options.max_frame_bytes {
            return Err(CompoundError::FrameMemory {
                needed_bytes: needed,
                cap_bytes: self.options.max_frame_bytes,
            });
        }
        let row_offset = self.row_offset(width, height)?;
        let slot = self.kernels.upload_frame(&frame.image)?;
        self.stats.frame_bytes_uploaded += u64::from(width) * u64::from(height);
        self.stats.frame_uploads += 1;
        self.frames.push(FrameRecord {
            slot,
            width,
            height,
            segment_from_image: frame.reference_from_image,
            segment: frame.segment,
            row_offset,
        });
        self.stats.frames_accepted += 1;
        if self.frames.len() - self.compounded >= self.options.batch_frames {
            self.flush()?;
        }
        Ok(FrameOutcome::Accepted)
    }

    /// Sets the rigid correction of every frame of `segment` (`p_reference = reference_from_segment *
    /// p_segment`); frames already compounded are re-compounded from the kept frames at the next
    /// flush/snapshot, without uploading them again. Only what depends on the correction is redone: in
    /// the order-free mode that segment's frames (taken out of the sums with their old pose, added
    /// with the new one); in the PLUS mode, whose running mean depends on the order, every kept frame
    /// from the first (a replay). A correction set before any frame of the segment was compounded
    /// costs nothing.
    pub fn set_segment_correction(&mut self, segment: SegmentId, reference_from_segment: Isometry3<f64>) {
        let m = reference_from_segment.to_homogeneous();
        let previous = self.corrections.insert(segment, m);
        if previous != Some(m)
            && self.frames[..self.compounded]
                .iter()
                .any(|f| f.segment == segment)
        {
            if self.config.uses_sums() {
                self.resum_segments.insert(segment);
            } else {
                self.needs_replay = true;
            }
        }
    }

    /// The correction of a segment (identity when none was set).
    pub fn segment_correction(&self, segment: SegmentId) -> Matrix4<f64> {
        self.corrections
            .get(&segment)
            .copied()
            .unwrap_or_else(Matrix4::identity)
    }

    fn row_offset(&mut self, width: u32, height: u32) -> Result<u32, CompoundError> {
        if let Some((_, offset)) = self.row_tables.iter().find(|(size, _)| *size == [width, height]) {
            return Ok(*offset);
        }
        let offset = self.rows.len() as u32;
        let table = mask::row_table(&self.config.mask, self.config.optimization, width, height);
        self.rows.extend_from_slice(&table);
        self.row_tables.push(([width, height], offset));
        self.kernels.set_rows(&self.rows)?;
        Ok(offset)
    }

    /// The kernel launches of one frame with the correction `reference_from_segment` (`subtract`: take
    /// its contributions out of the order-free sums).
    fn dispatches_for(
        &self,
        frame: &FrameRecord,
        reference_from_segment: &Matrix4<f64>,
        subtract: bool,
        outside: &mut u64,
    ) -> Vec<Dispatch> {
        let reference_from_image = reference_from_segment * frame.segment_from_image;
        let image = [
            frame.width,
            frame.height,
            frame.slot.word_offset,
            frame.row_offset,
        ];
        let mut out = Vec::new();
        match self.config.method {
            Method::Nearest | Method::Linear => {
                let volume_from_image = self.geometry.volume_from_reference() * reference_from_image;
                match params::splat_frame(&volume_from_image, self.geometry.dims, image, &self.config) {
                    Ok(sf) => {
                        for (s, slab) in self.slabs.iter().enumerate() {
                            if sf.z_range[1] < slab[0] || sf.z_range[0] >= slab[1] {
                                continue;
                            }
                            let mut p = sf.params;
                            p.slab = [slab[0], slab[1], 0, 0];
                            let (slot, slab) = (frame.slot, s);
                            out.push(if self.config.uses_sums() {
                                if subtract {
                                    p.mode[3] |= crate::layout::SUBTRACT_FLAG;
                                }
                                Dispatch::Sum {
                                    slot,
                                    slab,
                                    params: p,
                                }
                            } else {
                                Dispatch::Splat {
                                    slot,
                                    slab,
                                    params: p,
                                }
                            });
                        }
                    }
                    Err(_) => *outside += 1,
                }
            }
            Method::VoxelNearest => {
                match params::vnn_frame(
                    &reference_from_image,
                    &self.geometry.reference_from_volume(),
                    self.geometry.dims,
                    image,
                    &self.config,
                ) {
                    Ok(vp) => {
                        let z0 = vp.box_min[2];
                        let z1 = vp.box_min[2] + vp.box_size[2];
                        for (s, slab) in self.slabs.iter().enumerate() {
                            if z1 <= slab[0] || z0 >= slab[1] {
                                continue;
                            }
                            let mut p = vp;
                            p.slab = [slab[0], slab[1], 0, 0];
                            out.push(Dispatch::Vnn {
                                slot: frame.slot,
                                slab: s,
                                params: p,
                            });
                        }
                    }
                    Err(_) => *outside += 1,
                }
            }
        }
        out
    }

    /// Compounds every frame added since the last flush (or replays all of them after a correction).
    pub fn flush(&mut self) -> Result<(), CompoundError> {
        if self.needs_replay {
            self.kernels.reset()?;
            self.compounded = 0;
            self.needs_replay = false;
            self.stats.replays += 1;
            self.stats.frames_outside = 0;
        }
        let mut outside = 0;
        let mut dispatches = Vec::new();
        if !self.resum_segments.is_empty() {
            let mut ignored = 0;
            for (i, frame) in self.frames[..self.compounded].iter().enumerate() {
                if !self.resum_segments.contains(&frame.segment) {
                    continue;
                }
                let old = self.compounded_with[i];
                let new = self.segment_correction(frame.segment);
                dispatches.extend(self.dispatches_for(frame, &old, true, &mut ignored));
                dispatches.extend(self.dispatches_for(frame, &new, false, &mut ignored));
                self.stats.frames_resummed += 1;
            }
            for (i, frame) in self.frames[..self.compounded].iter().enumerate() {
                if self.resum_segments.contains(&frame.segment) {
                    self.compounded_with[i] = self.segment_correction(frame.segment);
                }
            }
            self.resum_segments.clear();
        }
        if self.compounded == self.frames.len() && dispatches.is_empty() {
            return Ok(());
        }
        self.compounded_with.truncate(self.compounded);
        for frame in &self.frames[self.compounded..] {
            let correction = self.segment_correction(frame.segment);
            dispatches.extend(self.dispatches_for(frame, &correction, false, &mut outside));
            self.compounded_with.push(correction);
        }
        self.stats.frames_outside += outside;
        self.stats.dispatches += dispatches.len() as u64;
        let report = self.kernels.run(&dispatches)?;
        self.stats.param_bytes_uploaded += report.param_bytes;
        self.stats.gathered_splats += report.gathered_splats;
        self.compounded = self.frames.len();
        Ok(())
    }

    /// Compounds pending frames and blocks until the backend has finished (for timing).
    pub fn finish(&mut self) -> Result<(), CompoundError> {
        self.flush()?;
        self.kernels.wait_idle()
    }

    /// The current volume: every kept frame compounded, hole filling applied if configured.
    pub fn snapshot(&mut self) -> Result<Volume, CompoundError> {
        self.flush()?;
        let voxels = self.kernels.resolve(&self.fill_params())?;
        Ok(Volume {
            geometry: self.geometry.clone(),
            voxels,
        })
    }

    /// PLUS's accumulation buffer (u16 per voxel, x fastest) of the current state, before hole filling.
    pub fn accumulation(&mut self) -> Result<Vec<u16>, CompoundError> {
        self.flush()?;
        Ok(self
            .kernels
            .states()?
            .into_iter()
            .map(|s| state_acc(s) as u16)
            .collect())
    }

    /// Raw voxel states (grey value << 16 | accumulation), for the parity tests.
    pub fn states(&mut self) -> Result<Vec<u32>, CompoundError> {
        self.flush()?;
        self.kernels.states()
    }

    fn fill_params(&self) -> Vec<FillParams> {
        let [nx, ny, nz] = self.geometry.dims;
        let plane = u64::from(nx) * u64::from(ny);
        self.slabs
            .iter()
            .enumerate()
            .map(|(s, slab)| {
                let prev = if s > 0 { self.slabs[s - 1][0] } else { slab[0] };
                let next = if s + 1 < self.slabs.len() {
                    self.slabs[s + 1][1]
                } else {
                    slab[1]
                };
                let words = (u64::from(slab[1] - slab[0]) * plane).div_ceil(4) as u32;
                FillParams {
                    dims: [nx, ny, nz, 0],
                    slab: [slab[0], slab[1], prev, next],
                    counts: [
                        self.fill.elements.len() as u32,
                        words,
                        self.config.hole_filling_reach(),
                        0,
                    ],
                }
            })
            .collect()
    }
}
