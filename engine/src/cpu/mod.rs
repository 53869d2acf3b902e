//! The CPU backend: rayon mirrors of the WGSL kernels, one module per shader, same names and shape, so
//! any stage can be compared with the GPU's, and the reference the parity tests check against. The
//! forward splat runs [`paste`] instead of the mirrors of the GPU's sorted paste ([`sorted_paste`]) or
//! leader gather (`compound_elect` + `compound_splat`): the same bytes (PLUS's sequential paste),
//! without the GPU's atomics and sorting.

pub mod compound_elect;
pub mod compound_splat;
pub mod compound_sum;
pub mod compound_vnn;
pub mod fill_holes;
pub mod fill_plus;
pub mod paste;
pub mod resolve_sums;
pub mod sort_apply;
pub mod sort_count;
pub mod sort_scan;
pub mod sort_scatter;
pub mod sorted_paste;
pub mod splat_common;

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use crate::backend::{BackendInfo, BackendKind, Dispatch, FrameSlot, Kernels, RunReport, pack_pixels};
use crate::compound::CompoundError;
use crate::compound::fill::FillTable;
use crate::compound::mask::RowSegments;
use crate::image::GrayImage;
use crate::layout::{FillElement, FillParams, NO_LEADER, SplatParams, VnnParams};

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

    fn slab_voxels(&self, slab: [u32; 2]) -> usize {
        (slab[1] - slab[0]) as usize * self.dims[0] as usize * self.dims[1] as usize
    }

    fn splat(&mut self, slab: usize, p: &SplatParams) {
        if cfg!(target_endian = "little") {
            // The pool packs pixel i into byte i % 4 of word i / 4, little-endian: on a little-endian
            // machine its bytes are the pixels in order.
            let pixels: &[u8] = bytemuck::cast_slice(&self.pool);
            paste::paste_frame(p, pixels, &self.rows, &self.state[slab], &mut self.paste);
        } else {
            compound_elect::compound_elect(p, &self.pool, &self.rows, &self.scratch[slab]);
            compound_splat::compound_splat(p, &self.pool, &self.rows, &self.scratch[slab], &self.state[slab]);
        }
    }

    /// The voxel states of the volume (resolved from the sums in the order-free mode): the slabs tile it
    /// along z, so their states in order are the volume's.
    fn plain_states(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.state.iter().map(Vec::len).sum());
        if self.sums {
            for (weight, weighted) in self.state.iter().zip(&self.scratch) {
                out.par_extend(weight.par_iter().zip(weighted).map(|(w, wv)| {
                    resolve_sums::resolve_voxel(w.load(Ordering::Relaxed), wv.load(Ordering::Relaxed))
                }));
            }
        } else {
            for slab in &self.state {
                out.par_extend(slab.par_iter().map(|a| a.load(Ordering::Relaxed)));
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
            .map(|&s| (0..self.slab_voxels(s)).map(|_| AtomicU32::new(0)).collect())
            .collect();
        self.scratch = slabs
            .iter()
            .map(|&s| {
                (0..self.slab_voxels(s))
                    .map(|_| AtomicU32::new(NO_LEADER))
                    .collect()
            })
            .collect();
        self.elements.clone_from(&fill.elements);
        self.weights.clone_from(&fill.weights);
        self.fill_reach = fill.reach;
        Ok(())
    }

    fn upload_frame(&mut self, image: &GrayImage) -> Result<FrameSlot, CompoundError> {
        let word_offset = u32::try_from(self.pool.len()).map_err(|_| CompoundError::FrameMemory {
            needed_bytes: self.pool.len() as u64 * 4,
            cap_bytes: u64::from(u32::MAX) * 4,
        })?;
        self.pool.extend(pack_pixels(image.pixels()));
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
        let mut bytes = 0u64;
        for d in dispatches {
            match d {
                Dispatch::Splat { slab, params, .. } => {
                    self.splat(*slab, params);
                    bytes += std::mem::size_of::<SplatParams>() as u64;
                }
                Dispatch::Sum { slab, params, .. } => {
                    compound_sum::compound_sum(
                        params,
                        &self.pool,
                        &self.rows,
                        &self.scratch[*slab],
                        &self.state[*slab],
                    );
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
