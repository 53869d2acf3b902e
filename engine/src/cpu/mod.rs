//! The CPU backend: rayon mirrors of the WGSL kernels, one module per shader, same names and shape, so
//! any stage can be compared with the GPU's, and the reference the parity tests check against. The
//! forward splat runs [`paste`] instead of the mirrors of the GPU's sorted paste ([`sorted_paste`]) or
//! leader gather (`compound_elect` + `compound_splat`): the same bytes (PLUS's sequential paste),
//! without the GPU's atomics and sorting.
//!
//! Three exact faster paths replace mirrors, and the mirror stays what the GPU is checked against: the
//! PLUS-mode splat and the nearest order-free sums ([`paste`], one owner per voxel instead of the
//! kernels' atomics; the sums are the `compound_sum` kernel's, since integer addition commutes) and hole
//! filling ([`fill_plus`], PLUS's own `f64` STICK weights where
//! the [`fill_holes`] mirror has the kernel's fixed point). The volume's `state` (4 bytes a voxel) is
//! allocated zeroed and committed page by page when the volume is allocated, so that a run cannot run
//! out of memory midway and insertion pays no page faults; a `scratch` of the same size exists only
//! where a path needs one (the order-free sums, VNN, the gather mirrors).

pub mod clones;
pub mod compound_elect;
pub mod compound_splat;
pub mod compound_sum;
pub mod compound_vnn;
pub mod fill_holes;
pub mod fill_plus;
pub mod paste;
pub mod resolve_states;
pub mod resolve_sums;
pub mod sort_apply;
pub mod sort_count;
pub mod sort_scan;
pub mod sort_scatter;
pub mod sorted_paste;
pub mod splat_common;

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use crate::backend::{BackendInfo, BackendKind, Dispatch, FrameSlot, Kernels, RunReport, pack_pixels_onto};
use crate::compound::CompoundError;
use crate::compound::fill::FillTable;
use crate::compound::mask::RowSegments;
use crate::image::GrayImage;
use crate::layout::{FillElement, FillParams, NO_LEADER, SplatParams, VnnParams};

/// `n` zeroed voxel states (`NO_LEADER` is 0 too), committed: every page is written once here, in
/// parallel, so that the memory a volume needs is taken when it is allocated (a run cannot fail midway
/// for lack of memory when its frames reach new regions), and frame insertion does not pay the page
/// faults.
fn zeroed_states(n: usize) -> Result<Vec<AtomicU32>, CompoundError> {
    let states: Vec<AtomicU32> = bytemuck::allocation::try_zeroed_vec(n)
        .map_err(|()| CompoundError::HostMemory { bytes: n as u64 * 4 })?;
    // One store per 4 KiB page is enough to commit it.
    states
        .par_iter()
        .step_by(1024)
        .for_each(|s| s.store(0, Ordering::Relaxed));
    Ok(states)
}

/// Volume state and kept frames in host memory.
pub struct CpuKernels {
    info: BackendInfo,
    dims: [u32; 3],
    slabs: Vec<[u32; 2]>,
    state: Vec<Vec<AtomicU32>>,
    scratch: Vec<Vec<AtomicU32>>,
    pool: Vec<u32>,
    rows: Vec<RowSegments>,
    elements: Vec<FillElement>,
    weights: Vec<u32>,
    /// The hole-filling elements' largest reach (see `fill_plus::near_known`).
    fill_reach: u32,
    paste: paste::PasteScratch,
    /// The order-free MEAN: `state` holds the weights, `scratch` the weighted values.
    sums: bool,
}

impl Default for CpuKernels {
    fn default() -> Self {
        Self::new()
    }
}

impl CpuKernels {
    /// An empty CPU backend.
    pub fn new() -> Self {
        Self {
            info: BackendInfo {
                kind: BackendKind::Cpu,
                adapter: format!("rayon ({} threads)", rayon::current_num_threads()),
                api: "cpu".into(),
                device_type: "Cpu".into(),
            },
            dims: [0; 3],
            slabs: Vec::new(),
            state: Vec::new(),
            scratch: Vec::new(),
            pool: Vec::new(),
            rows: Vec::new(),
            elements: Vec::new(),
            weights: Vec::new(),
            fill_reach: 0,
            paste: paste::PasteScratch::default(),
            sums: false,
        }
    }

    /// The per-voxel scratch (the order-free mode's weighted sums, the nearest-voxel gather's and the
    /// leader gather's working state), allocated on first use: the PLUS-mode paste does not need it,
    /// and it would double the volume's memory.
    fn ensure_scratch(&mut self) -> Result<(), CompoundError> {
        if self.scratch.len() != self.slabs.len() {
            self.scratch = self
                .slabs
                .iter()
                .map(|&s| zeroed_states(self.slab_voxels(s)))
                .collect::<Result<_, _>>()?;
        }
        Ok(())
    }

    fn slab_voxels(&self, slab: [u32; 2]) -> usize {
        (slab[1] - slab[0]) as usize * self.dims[0] as usize * self.dims[1] as usize
    }

    /// Pastes `frames`, in order, into slab `slab`.
    fn splat(&mut self, slab: usize, frames: &[SplatParams]) {
        if cfg!(target_endian = "little") {
            // The pool packs pixel i into byte i % 4 of word i / 4, little-endian: on a little-endian
            // machine its bytes are the pixels in order.
            let pixels: &[u8] = bytemuck::cast_slice(&self.pool);
            paste::paste_frames(
                frames,
                pixels,
                &self.rows,
                &self.state[slab],
                &mut self.paste,
                clones::Build::ForThisCpu,
            );
        } else {
            for p in frames {
                compound_elect::compound_elect(p, &self.pool, &self.rows, &self.scratch[slab]);
                compound_splat::compound_splat(
                    p,
                    &self.pool,
                    &self.rows,
                    &self.scratch[slab],
                    &self.state[slab],
                );
            }
        }
    }

    /// The order-free sums of one frame: `state` holds the weights, `scratch` the weighted values,
    /// through the paste's owner-per-voxel walk (a voxel's or a cell's run of pixels added once), with
    /// the `compound_sum` kernel's sums.
    fn sum(&mut self, slab: usize, p: &SplatParams) {
        if cfg!(target_endian = "little") {
            let pixels: &[u8] = bytemuck::cast_slice(&self.pool);
            paste::sum_frame(
                p,
                pixels,
                &self.rows,
                &self.scratch[slab],
                &self.state[slab],
                &mut self.paste,
                clones::Build::ForThisCpu,
            );
        } else {
            compound_sum::compound_sum(p, &self.pool, &self.rows, &self.scratch[slab], &self.state[slab]);
        }
    }

    /// The voxel states of the volume (resolved from the sums in the order-free mode): the slabs tile it
    /// along z, so their states in order are the volume's.
    fn plain_states(&self) -> Vec<u32> {
        self.map_states(|s| s)
    }

    /// The volume's grey levels without hole filling, straight from the slabs' states (or sums): no
    /// copy of the states first, which at fine spacings is four times the volume's bytes.
    fn grey_levels(&self) -> Vec<u8> {
        self.map_states(fill_plus::grey)
    }

    /// `f` of every voxel's state, in the volume's order (the slabs tile it along z), the order-free
    /// mode's sums resolved into a state first.
    fn map_states<T: Send>(&self, f: impl Fn(u32) -> T + Sync + Send) -> Vec<T> {
        let mut out = Vec::with_capacity(self.state.iter().map(Vec::len).sum());
        if self.sums {
            for (weight, weighted) in self.state.iter().zip(&self.scratch) {
                out.par_extend(weight.par_iter().zip(weighted).map(|(w, wv)| {
                    f(resolve_sums::resolve_voxel(
                        w.load(Ordering::Relaxed),
                        wv.load(Ordering::Relaxed),
                    ))
                }));
            }
        } else {
            for slab in &self.state {
                out.par_extend(slab.par_iter().map(|a| f(a.load(Ordering::Relaxed))));
            }
        }
        out
    }

    fn vnn(&self, slab: usize, p: &VnnParams) {
        compound_vnn::compound_vnn(p, &self.pool, &self.rows, &self.scratch[slab], &self.state[slab]);
    }
}

impl Kernels for CpuKernels {
    fn info(&self) -> &BackendInfo {
        &self.info
    }

    fn max_binding_bytes(&self) -> u64 {
        u64::MAX
    }

    fn allocate(
        &mut self,
        dims: [u32; 3],
        slabs: &[[u32; 2]],
        fill: &FillTable,
        sums: bool,
        _max_binding: u64,
    ) -> Result<(), CompoundError> {
        self.sums = sums;
        self.dims = dims;
        self.slabs = slabs.to_vec();
        self.state = slabs
            .iter()
            .map(|&s| zeroed_states(self.slab_voxels(s)))
            .collect::<Result<_, _>>()?;
        self.scratch.clear();
        if sums {
            self.ensure_scratch()?;
        }
        self.elements.clone_from(&fill.elements);
        self.weights.clone_from(&fill.weights);
        self.fill_reach = fill.reach;
        Ok(())
    }

    fn reserve_frames(&mut self, bytes: u64) -> Result<(), CompoundError> {
        let failed = || CompoundError::FramePoolMemory { bytes };
        let words = usize::try_from(bytes.div_ceil(4)).map_err(|_| failed())?;
        self.pool.try_reserve_exact(words).map_err(|_| failed())?;
        // One store per 4 KiB page commits the room now (as `zeroed_states` does for the volume), so
        // the frames' copies pay no page faults; `upload_frame` overwrites it.
        self.pool
            .spare_capacity_mut()
            .par_chunks_mut(1024)
            .for_each(|page| page[0] = std::mem::MaybeUninit::new(0));
        Ok(())
    }

    fn upload_frame(&mut self, image: &GrayImage) -> Result<FrameSlot, CompoundError> {
        let word_offset = u32::try_from(self.pool.len()).map_err(|_| CompoundError::FrameMemory {
            needed_bytes: self.pool.len() as u64 * 4,
            cap_bytes: u64::from(u32::MAX) * 4,
        })?;
        let pixels = image.pixels();
        let words = pixels.len().div_ceil(4);
        self.pool
            .try_reserve(words)
            .map_err(|_| CompoundError::FramePoolMemory {
                bytes: (self.pool.len() + words) as u64 * 4,
            })?;
        pack_pixels_onto(pixels, &mut self.pool);
        Ok(FrameSlot { pool: 0, word_offset })
    }

    fn frame_bytes(&self) -> u64 {
        self.pool.len() as u64 * 4
    }

    fn set_rows(&mut self, rows: &[RowSegments]) -> Result<(), CompoundError> {
        self.rows = rows.to_vec();
        Ok(())
    }

    fn reset(&mut self) -> Result<(), CompoundError> {
        for s in &self.state {
            for a in s {
                a.store(0, Ordering::Relaxed);
            }
        }
        for s in &self.scratch {
            for a in s {
                a.store(NO_LEADER, Ordering::Relaxed);
            }
        }
        Ok(())
    }

    fn run(&mut self, dispatches: &[Dispatch]) -> Result<RunReport, CompoundError> {
        let splat_needs_scratch = cfg!(target_endian = "big");
        if splat_needs_scratch || dispatches.iter().any(|d| !matches!(d, Dispatch::Splat { .. })) {
            self.ensure_scratch()?;
        }
        let mut bytes = 0u64;
        let mut next = 0;
        while let Some(d) = dispatches.get(next) {
            next += 1;
            match d {
                Dispatch::Splat { .. } => {
                    // A stretch of splats: slabs are disjoint, so each slab's frames, in order, are
                    // pasted as one batch.
                    let start = next - 1;
                    while matches!(dispatches.get(next), Some(Dispatch::Splat { .. })) {
                        next += 1;
                    }
                    for slab in 0..self.state.len() {
                        let frames: Vec<SplatParams> = dispatches[start..next]
                            .iter()
                            .filter_map(|d| match d {
                                Dispatch::Splat { slab: s, params, .. } if *s == slab => Some(*params),
                                _ => None,
                            })
                            .collect();
                        if !frames.is_empty() {
                            self.splat(slab, &frames);
                        }
                    }
                    bytes += (next - start) as u64 * std::mem::size_of::<SplatParams>() as u64;
                }
                Dispatch::Sum { slab, params, .. } => {
                    self.sum(*slab, params);
                    bytes += std::mem::size_of::<SplatParams>() as u64;
                }
                Dispatch::Vnn { slab, params, .. } => {
                    self.vnn(*slab, params);
                    bytes += std::mem::size_of::<VnnParams>() as u64;
                }
            }
        }
        Ok(RunReport {
            param_bytes: bytes,
            gathered_splats: 0,
        })
    }

    // The per-slab parameters tile the volume for the GPU's bindings; the CPU fills the whole volume in
    // one pass (PLUS's f64 arithmetic, byte-identical to its output), so it needs only the elements.
    fn resolve(&mut self, _fill: &[FillParams]) -> Result<Vec<u8>, CompoundError> {
        if self.elements.is_empty() {
            return Ok(self.grey_levels());
        }
        let states = self.plain_states();
        let volume = fill_plus::VolumeStates {
            dims: self.dims,
            states: &states,
        };
        Ok(fill_plus::fill_volume(
            &volume,
            &self.elements,
            &self.weights,
            Some(self.fill_reach),
        ))
    }

    fn wait_idle(&mut self) -> Result<(), CompoundError> {
        Ok(())
    }

    fn states(&mut self) -> Result<Vec<u32>, CompoundError> {
        Ok(self.plain_states())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(width: u32, height: u32, seed: u32) -> GrayImage {
        let pixels: Vec<u8> = (0..width * height)
            .map(|k| ((k * 37 + seed * 11) % 251) as u8)
            .collect();
        GrayImage::new(width, height, pixels).unwrap()
    }

    /// Frames added after their room was reserved land in it without the pool being regrown, 4 pixels a
    /// little-endian word, each from its own word on (odd sizes zero-padded to whole words).
    #[test]
    fn reserved_frames_fill_the_room_in_place_and_pack_as_before() {
        let frames = [image(5, 3, 1), image(60, 50, 2), image(7, 1, 3)];
        let words: usize = frames.iter().map(|f| f.pixels().len().div_ceil(4)).sum();
        let mut kernels = CpuKernels::new();
        kernels.reserve_frames(words as u64 * 4).unwrap();
        let room = kernels.pool.capacity();
        assert_eq!(room, words, "room taken, in words");
        let mut expected = Vec::new();
        for frame in &frames {
            let slot = kernels.upload_frame(frame).unwrap();
            assert_eq!(slot.word_offset as usize, expected.len());
            let mut padded = frame.pixels().to_vec();
            padded.resize(padded.len().div_ceil(4) * 4, 0);
            expected.extend(
                padded
                    .chunks(4)
                    .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])),
            );
        }
        assert_eq!(kernels.pool.capacity(), room, "the pool was regrown");
        assert_eq!(kernels.frame_bytes(), words as u64 * 4);
        let differing = kernels.pool.iter().zip(&expected).filter(|(a, b)| a != b).count();
        assert_eq!((kernels.pool.len(), differing), (expected.len(), 0));
    }

    /// Room that cannot be had is an error naming the bytes, not an abort.
    #[test]
    fn unobtainable_frame_room_is_an_error() {
        let mut kernels = CpuKernels::new();
        let error = kernels.reserve_frames(1 << 62).unwrap_err();
        assert!(
            matches!(error, CompoundError::FramePoolMemory { bytes } if bytes == 1 << 62),
            "{error}"
        );
        assert!(error.to_string().contains(&(1u64 << 62).to_string()), "{error}");
    }
}
