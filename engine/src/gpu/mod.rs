//! The GPU backend: the WGSL kernels of `marus-shaders` on wgpu.
//!
//! Buffers (every one within `max_storage_buffer_binding_size`):
//! - frame pool: kept frames, 4 pixels per u32 word, in as many buffers as needed (a frame never
//!   straddles two); uploaded once per frame, re-read by every replay;
//! - row table: the pixel mask rows of every image size;
//! - per slab: `state` (grey << 16 | accumulation), `scratch` (the sorted paste's per-voxel counts and
//!   cursors, leader bids or VNN distances; zeroed), `out` (packed u8 grey values of the snapshot); in
//!   the order-free MEAN `state` and `scratch` hold the weight and weighted-value sums, and `packed`
//!   the states `resolve_sums` makes of them;
//! - a uniform buffer of per-dispatch parameters, addressed with dynamic offsets;
//! - the sorted paste's lists (touched voxels and their first entries), entries (the contributions of
//!   one frame into one slab, grouped by voxel) and header (`sort_apply`'s indirect dispatch size),
//!   sized for the largest frame so far.
//!
//! Slabs are whole z-planes, each at least as deep as the hole-filling reach, so `fill_holes` binds the
//! previous, current and next slab as its halo; `CompounderOptions::max_binding_bytes` lowers the limit
//! so that tests exercise many slabs on small volumes.
//!
//! PLUS-mode splat: the sorted paste (`sort_count`, `sort_scan`, `sort_scatter`, `sort_apply`: a
//! counting sort of the frame's contributions by voxel, each run sorted into paste order and applied by
//! one invocation), O(contributions) whatever the pose. The leader gather (`compound_elect`,
//! `compound_splat`) takes a frame whose lists do not fit a binding, and on a software adapter one
//! whose runs could pass llvmpipe's loop cap (see `loop_cap`). `sort_count` and `sort_scatter` take
//! `RUN_PIXELS` columns of a row per invocation, so that a run of nearest pixels reaching one voxel
//! costs one atomic; the sorted paste's kernels have one pipeline per interpolation (their `LINEAR`
//! override), because a software adapter runs the masked-off side of a branch too.
//!
//! Hole filling: `mark_bricks` marks the 8x8x8 bricks that hold a known voxel, and `fill_holes` leaves a
//! hole with no marked brick within the elements' reach at 0 without searching (every element would
//! fail there). `mark_bricks` has no CPU mirror: the CPU backend computes the exact dilated mask
//! instead, and the GPU's volume is checked against the `fill_holes` mirror, which searches every hole,
//! so a wrong skip fails the parity test. All arithmetic is integer (PLUS's 14-bit fixed point, u32
//! divisions, u64 as two u32), so the GPU and its mirrors agree on every voxel; the CPU backend's STICK
//! follows PLUS's `f64` instead, so the two backends' filled voxels can differ by a grey level or two.
//! Without hole-filling elements `resolve_states` takes `fill_holes`'s place (a software adapter would
//! run `fill_holes`'s masked-off filling code for every word).
//!
//! Parts: `adapter` picks the wgpu adapter, `pipelines` opens the device and builds the kernels,
//! `buffers` allocates, binds and reads back, `sorted_paste` sizes the counting sort's buffers, `kernels`
//! encodes the dispatches behind the [`Kernels`](crate::backend::Kernels) trait, and `loop_cap` bounds
//! the kernels' loop iterations against a software adapter's cap.

mod adapter;
mod buffers;
mod kernels;
mod loop_cap;
mod pipelines;
mod sorted_paste;

pub use adapter::{AdapterPolicy, is_software_adapter};
pub use loop_cap::{contributions_per_voxel, fill_holes_iterations, sort_apply_iterations};

use std::collections::HashMap;

use crate::backend::BackendInfo;
use crate::compound::CompoundError;
use crate::compound::fill::FillTable;
use crate::cpu::splat_common::INTERPOLATION_LINEAR;
use crate::layout::SplatParams;
use sorted_paste::SortBuffers;

/// Largest pool buffer, bytes (also capped by the device binding limit).
const POOL_BUFFER_BYTES: u64 = 256 << 20;
/// Parameter blocks per submission.
const DISPATCHES_PER_SUBMIT: usize = 2048;

struct Slab {
    /// First z and one past the last.
    z: [u32; 2],
    voxels: u64,
    state: wgpu::Buffer,
    scratch: wgpu::Buffer,
    out: wgpu::Buffer,
    /// The order-free MEAN's resolved states (what `fill_holes` reads then).
    packed: Option<wgpu::Buffer>,
}

impl Slab {
    /// The states `fill_holes` reads.
    fn states(&self) -> &wgpu::Buffer {
        self.packed.as_ref().unwrap_or(&self.state)
    }
}

/// A sorted-paste kernel's two pipelines, its `LINEAR` override set for trilinear and for nearest: a
/// software adapter runs both sides of a branch (the untaken one masked off), so each pipeline holds
/// only its own path.
struct ByInterpolation {
    nearest: wgpu::ComputePipeline,
    linear: wgpu::ComputePipeline,
}

impl ByInterpolation {
    /// The pipeline of a splat's interpolation (`SplatParams::mode[0]`).
    fn of(&self, params: &SplatParams) -> &wgpu::ComputePipeline {
        if params.mode[0] == INTERPOLATION_LINEAR {
            &self.linear
        } else {
            &self.nearest
        }
    }
}

/// wgpu device, pipelines and buffers.
pub struct GpuKernels {
    info: BackendInfo,
    device: wgpu::Device,
    queue: wgpu::Queue,
    max_binding: u64,
    param_stride: u64,
    frame_layout: wgpu::BindGroupLayout,
    fill_layout: wgpu::BindGroupLayout,
    resolve_layout: wgpu::BindGroupLayout,
    elect: wgpu::ComputePipeline,
    splat: wgpu::ComputePipeline,
    sum: wgpu::ComputePipeline,
    resolve_sums: wgpu::ComputePipeline,
    vnn: wgpu::ComputePipeline,
    fill: wgpu::ComputePipeline,
    mark_bricks: wgpu::ComputePipeline,
    resolve_states: wgpu::ComputePipeline,
    /// One word per 8x8x8 brick of the volume: whether it holds a known voxel (`mark_bricks`).
    bricks: Option<wgpu::Buffer>,
    sort_write_layout: wgpu::BindGroupLayout,
    sort_apply_layout: wgpu::BindGroupLayout,
    sort_count: ByInterpolation,
    sort_scan: wgpu::ComputePipeline,
    sort_scatter: ByInterpolation,
    sort_apply: ByInterpolation,
    sort: Option<SortBuffers>,
    /// The largest buffer the sorted paste may use (the compounder's binding limit).
    sort_limit_bytes: u64,
    /// Pasted pixels per row of the row table (a pixel both segments hold counts twice).
    row_pasted: Vec<u32>,
    /// Whether the row's two segments overlap (PLUS's optimised paster pastes those pixels twice).
    row_twice: Vec<bool>,
    /// The adapter's cap on one invocation's loop iterations (software adapters), if any.
    loop_cap: Option<u64>,
    dims: [u32; 3],
    pool: Vec<wgpu::Buffer>,
    pool_used_words: Vec<u64>,
    pool_capacity_words: u64,
    rows: Option<wgpu::Buffer>,
    params: Option<(wgpu::Buffer, u64)>,
    slabs: Vec<Slab>,
    elements: Option<wgpu::Buffer>,
    weights: Option<wgpu::Buffer>,
    /// The hole-filling table when `fill_holes` could exceed the adapter's loop cap: the volume is then
    /// filled on the host by the CPU backend's exact filling (PLUS's arithmetic) instead.
    host_fill: Option<FillTable>,
    bind_groups: HashMap<(u32, usize), wgpu::BindGroup>,
    frame_bytes: u64,
    errors: std::sync::Arc<std::sync::Mutex<Option<String>>>,
}

fn gpu_error(e: impl std::fmt::Display) -> CompoundError {
    CompoundError::Gpu(e.to_string())
}

impl GpuKernels {
    /// Whether the adapter renders in software (lavapipe, llvmpipe, ..), with llvmpipe's cap on the
    /// loop iterations of one invocation.
    pub fn is_software(&self) -> bool {
        self.loop_cap.is_some()
    }

    /// The first error the device reported, if any.
    pub(super) fn check(&self) -> Result<(), CompoundError> {
        match self.errors.lock().map(|mut e| e.take()) {
            Ok(Some(e)) => Err(CompoundError::Gpu(e)),
            _ => Ok(()),
        }
    }
}
