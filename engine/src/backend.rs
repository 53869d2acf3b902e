//! The two backends behind one interface: the same kernels run on wgpu (WGSL) or on the CPU (rayon),
//! chosen at run time. `auto` = a hardware GPU, else the CPU backend: never a software Vulkan adapter
//! (lavapipe, llvmpipe, `SwiftShader`), which is slower than the CPU backend on the same cores; `gpu`
//! still takes one when nothing else exists (CI runs every shader on lavapipe that way). [`BackendInfo`]
//! names the adapter, API and device type in every report.

use crate::compound::CompoundError;
use crate::compound::config::BackendChoice;
use crate::compound::fill::FillTable;
use crate::compound::mask::RowSegments;
use crate::cpu::CpuKernels;
use crate::gpu::{AdapterPolicy, GpuKernels};
use crate::image::GrayImage;
use crate::layout::{FillParams, SplatParams, VnnParams};

/// Which kind of backend runs the kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BackendKind {
    /// wgpu compute shaders.
    Gpu,
    /// rayon CPU mirrors.
    Cpu,
}

/// The backend and adapter in use, for reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BackendInfo {
    /// GPU or CPU.
    pub kind: BackendKind,
    /// Adapter name (`llvmpipe (LLVM ..)`, `NVIDIA H100`), or `rayon (N threads)`.
    pub adapter: String,
    /// Graphics API (`Vulkan`, `Metal`, ..), or `cpu`.
    pub api: String,
    /// Device type (`DiscreteGpu`, `Cpu`, ..).
    pub device_type: String,
}

impl std::fmt::Display for BackendInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kind {
            BackendKind::Gpu => write!(f, "gpu: {} ({}, {})", self.adapter, self.api, self.device_type),
            BackendKind::Cpu => write!(f, "cpu: {}", self.adapter),
        }
    }
}

/// Where a kept frame's pixels are: pool buffer and first u32 word.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameSlot {
    /// Pool buffer index.
    pub pool: u32,
    /// First word (4 pixels per word) in that buffer.
    pub word_offset: u32,
}

/// One kernel launch, in the order they must run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Dispatch {
    /// A PLUS-mode splat of one frame into one slab: on the GPU the sorted paste (`sort_count`,
    /// `sort_scan`, `sort_scatter`, `sort_apply`), or `compound_elect` then `compound_splat` when its
    /// buffers would not fit; on the CPU `cpu::paste`.
    Splat {
        /// The frame's pixels.
        slot: FrameSlot,
        /// Slab index.
        slab: usize,
        /// Parameters.
        params: SplatParams,
    },
    /// `compound_sum` of one frame into one slab (the order-free MEAN; `params.mode[3]` may ask to
    /// subtract).
    Sum {
        /// The frame's pixels.
        slot: FrameSlot,
        /// Slab index.
        slab: usize,
        /// Parameters.
        params: SplatParams,
    },
    /// `compound_vnn` of one frame over one slab.
    Vnn {
        /// The frame's pixels.
        slot: FrameSlot,
        /// Slab index.
        slab: usize,
        /// Parameters.
        params: VnnParams,
    },
}

/// What one [`Kernels::run`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RunReport {
    /// Bytes of per-dispatch parameters uploaded.
    pub param_bytes: u64,
    /// PLUS-mode splats run as the leader gather (`compound_elect` + `compound_splat`) instead of the
    /// sorted paste: the frame's contribution lists would not fit one storage binding, or a software
    /// adapter's loop cap could cut a voxel's run short (GPU only).
    pub gathered_splats: u64,
}

/// What the compounder needs from a backend.
pub trait Kernels {
    /// Adapter description.
    fn info(&self) -> &BackendInfo;
    /// Largest storage binding, bytes.
    fn max_binding_bytes(&self) -> u64;
    /// Allocates the per-slab state (zeroed) and scratch buffers, and the hole-filling tables. With
    /// `sums` (the order-free MEAN) the state and scratch buffers hold the two sums, and reading the
    /// volume resolves them into states first. No buffer may exceed `max_binding` bytes.
    fn allocate(
        &mut self,
        dims: [u32; 3],
        slabs: &[[u32; 2]],
        fill: &FillTable,
        sums: bool,
        max_binding: u64,
    ) -> Result<(), CompoundError>;
    /// Takes room for `bytes` more of frames before they arrive, so that the pool is not regrown (and
    /// copied) while frames are added and its memory is committed before the first frame rather than
    /// midway. A hint: a backend without a host pool ignores it.
    fn reserve_frames(&mut self, bytes: u64) -> Result<(), CompoundError> {
        let _ = bytes;
        Ok(())
    }
    /// Copies a frame into the pool.
    fn upload_frame(&mut self, image: &GrayImage) -> Result<FrameSlot, CompoundError>;
    /// Bytes of frames kept.
    fn frame_bytes(&self) -> u64;
    /// Replaces the row table (all image sizes).
    fn set_rows(&mut self, rows: &[RowSegments]) -> Result<(), CompoundError>;
    /// Zeroes the volume state.
    fn reset(&mut self) -> Result<(), CompoundError>;
    /// Runs dispatches in order.
    fn run(&mut self, dispatches: &[Dispatch]) -> Result<RunReport, CompoundError>;
    /// Grey values of the whole volume (x fastest), hole-filled per `fill`.
    fn resolve(&mut self, fill: &[FillParams]) -> Result<Vec<u8>, CompoundError>;
    /// Voxel states of the whole volume.
    fn states(&mut self) -> Result<Vec<u32>, CompoundError>;
    /// Blocks until submitted work has finished (timing, benchmarks).
    fn wait_idle(&mut self) -> Result<(), CompoundError>;
}

/// The backend in use.
#[allow(clippy::large_enum_variant)]
pub enum Backend {
    /// wgpu.
    Gpu(Box<GpuKernels>),
    /// rayon.
    Cpu(CpuKernels),
}

impl Backend {
    /// Creates the backend `choice` asks for.
    pub fn create(choice: BackendChoice) -> Result<Self, CompoundError> {
        match choice {
            BackendChoice::Cpu => Ok(Self::Cpu(CpuKernels::new())),
            BackendChoice::Gpu => GpuKernels::new().map(|g| Self::Gpu(Box::new(g))),
            BackendChoice::Auto => Ok(match GpuKernels::with_policy(AdapterPolicy::HardwareOnly) {
                Ok(g) => Self::Gpu(Box::new(g)),
                Err(_) => Self::Cpu(CpuKernels::new()),
            }),
        }
    }

    fn inner(&self) -> &dyn Kernels {
        match self {
            Self::Gpu(g) => g.as_ref(),
            Self::Cpu(c) => c,
        }
    }

    fn inner_mut(&mut self) -> &mut dyn Kernels {
        match self {
            Self::Gpu(g) => g.as_mut(),
            Self::Cpu(c) => c,
        }
    }
}

impl Kernels for Backend {
    fn info(&self) -> &BackendInfo {
        self.inner().info()
    }
    fn max_binding_bytes(&self) -> u64 {
        self.inner().max_binding_bytes()
    }
    fn allocate(
        &mut self,
        dims: [u32; 3],
        slabs: &[[u32; 2]],
        fill: &FillTable,
        sums: bool,
        max_binding: u64,
    ) -> Result<(), CompoundError> {
        self.inner_mut().allocate(dims, slabs, fill, sums, max_binding)
    }
    fn reserve_frames(&mut self, bytes: u64) -> Result<(), CompoundError> {
        self.inner_mut().reserve_frames(bytes)
    }
    fn upload_frame(&mut self, image: &GrayImage) -> Result<FrameSlot, CompoundError> {
        self.inner_mut().upload_frame(image)
    }
    fn frame_bytes(&self) -> u64 {
        self.inner().frame_bytes()
    }
    fn set_rows(&mut self, rows: &[RowSegments]) -> Result<(), CompoundError> {
        self.inner_mut().set_rows(rows)
    }
    fn reset(&mut self) -> Result<(), CompoundError> {
        self.inner_mut().reset()
    }
    fn run(&mut self, dispatches: &[Dispatch]) -> Result<RunReport, CompoundError> {
        self.inner_mut().run(dispatches)
    }
    fn resolve(&mut self, fill: &[FillParams]) -> Result<Vec<u8>, CompoundError> {
        self.inner_mut().resolve(fill)
    }
    fn states(&mut self) -> Result<Vec<u32>, CompoundError> {
        self.inner_mut().states()
    }
    fn wait_idle(&mut self) -> Result<(), CompoundError> {
        self.inner_mut().wait_idle()
    }
}

/// Packs u8 pixels into little-endian u32 words (4 pixels per word), zero-padded.
pub fn pack_pixels(pixels: &[u8]) -> Vec<u32> {
    let mut words = Vec::with_capacity(pixels.len().div_ceil(4));
    pack_pixels_onto(pixels, &mut words);
    words
}

/// Appends [`pack_pixels`]'s words to `words`, each written once (no zero fill first): four whole bytes
/// at a time, which the compiler turns into a copy on little-endian machines.
pub fn pack_pixels_onto(pixels: &[u8], words: &mut Vec<u32>) {
    let whole = pixels.chunks_exact(4);
    let tail = whole.remainder();
    words.extend(whole.map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    if !tail.is_empty() {
        let mut last = [0u8; 4];
        last[..tail.len()].copy_from_slice(tail);
        words.push(u32::from_le_bytes(last));
    }
}

/// Unpacks per-slab output words into the volume's bytes.
pub fn unpack_slabs(words_per_slab: &[Vec<u32>], voxels_per_slab: &[usize]) -> Vec<u8> {
    let total: usize = voxels_per_slab.iter().sum();
    let mut out = Vec::with_capacity(total);
    for (words, &n) in words_per_slab.iter().zip(voxels_per_slab) {
        out.extend(words.iter().flat_map(|w| w.to_le_bytes()).take(n));
    }
    out
}
