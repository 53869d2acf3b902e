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

use std::collections::HashMap;

use wgpu::util::DeviceExt;

use crate::backend::{
    BackendInfo, BackendKind, Dispatch, FrameSlot, Kernels, RunReport, pack_pixels, unpack_slabs,
};
use crate::compound::CompoundError;
use crate::compound::fill::FillTable;
use crate::compound::mask::RowSegments;
use crate::image::GrayImage;
use crate::layout::{FillParams, SplatParams, VnnParams};

/// Largest pool buffer, bytes (also capped by the device binding limit).
const POOL_BUFFER_BYTES: u64 = 256 << 20;
/// Parameter blocks per submission.
const DISPATCHES_PER_SUBMIT: usize = 2048;
/// `sort_apply` runs one invocation per touched voxel in workgroups of 64, dispatched along x only
/// (WebGPU's guaranteed 65535 workgroups per dimension), so one frame's contributions into one slab
/// are capped at this; a larger frame takes the leader gather.
const SORT_MAX_CONTRIBUTIONS: u64 = 65535 * 64;

/// Loop iterations llvmpipe (lavapipe's shader compiler) allows one invocation in total, over all of
/// a shader's loops together (Mesa's `LP_MAX_TGSI_LOOP_ITERATIONS`): past it every loop exits early,
/// silently. Hardware GPUs have no such cap.
const SOFTWARE_LOOP_CAP: u64 = 65535;

/// The most loop iterations `sort_apply` can take on a voxel reached by `m` contributions: an insertion
/// sort of a run arriving in reverse order (m (m - 1) / 2 shifts and m - 1 insertions), then m
/// applications.
pub fn sort_apply_iterations(m: u64) -> u64 {
    m * m.saturating_sub(1) / 2 + 2 * m
}

/// The most contributions one voxel can take from one frame: the pixels that reach a voxel lie within
/// `window` columns and rows (`compound::params`), each pasted once, or twice where the row segments
/// overlap.
pub fn contributions_per_voxel(window: [u32; 2], pasted_twice: bool) -> u64 {
    u64::from(window[0]) * u64::from(window[1]) * if pasted_twice { 2 } else { 1 }
}

/// Bricks `fill_holes` tests around a hole at most (its WGSL constant `MAX_BRICKS_CHECKED`).
const MAX_BRICKS_CHECKED: u64 = 125;

/// The most loop iterations one `fill_holes` invocation (4 voxels) can take with these elements: per
/// hole the brick test, then every element in turn, each in its worst case (a stick walking its whole
/// length both ways and ranking all 13 sticks; a kernel visiting its whole cube, `NEAREST_NEIGHBOR`
/// every growing cube up to its size).
pub fn fill_holes_iterations(elements: &[crate::layout::FillElement]) -> u64 {
    use crate::layout::fill_kind;
    let per_voxel: u64 = elements
        .iter()
        .map(|e| {
            let size = u64::from(e.a);
            1 + match e.kind {
                fill_kind::STICK => 26 * size.saturating_sub(1) + 14 * 27,
                fill_kind::NEAREST => (1..=size.saturating_sub(1) / 2).map(|r| (2 * r + 1).pow(3)).sum(),
                _ => size.pow(3) + 8,
            }
        })
        .sum::<u64>()
        + MAX_BRICKS_CHECKED;
    4 * (per_voxel + 1)
}

/// The sorted paste's buffers, for up to `capacity` contributions of one frame into one slab.
struct SortBuffers {
    capacity: u64,
    header: wgpu::Buffer,
    /// lists, entries, header: what `sort_count`, `sort_scan` and `sort_scatter` bind as group 1.
    write_group: wgpu::BindGroup,
    /// lists, entries: `sort_apply`'s group 1 (the header is its indirect dispatch buffer then).
    apply_group: wgpu::BindGroup,
}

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
    /// One word per 8x8x8 brick of the volume: whether it holds a known voxel (`mark_bricks`).
    bricks: Option<wgpu::Buffer>,
    sort_write_layout: wgpu::BindGroupLayout,
    sort_apply_layout: wgpu::BindGroupLayout,
    sort_count: wgpu::ComputePipeline,
    sort_scan: wgpu::ComputePipeline,
    sort_scatter: wgpu::ComputePipeline,
    sort_apply: wgpu::ComputePipeline,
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

fn storage_entry(binding: u32, read_only: bool) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    }
}

fn uniform_entry(size: u64) -> wgpu::BindGroupLayoutEntry {
    wgpu::BindGroupLayoutEntry {
        binding: 0,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Uniform,
            has_dynamic_offset: true,
            min_binding_size: wgpu::BufferSize::new(size),
        },
        count: None,
    }
}

/// The wgpu backends searched for an adapter: `WGPU_BACKEND` when set (e.g. `gl`), else the primary
/// ones (Vulkan, Metal, DX12). OpenGL is left out by default: its compute support is the weakest, and
/// probing it (EGL) tries to reach a Wayland display, which prints an error on every headless machine.
fn compute_backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY)
}

/// Bind-group entries for whole buffers, numbered from `first_binding`.
fn whole_buffer_entries<'a>(
    buffers: &[&'a wgpu::Buffer],
    first_binding: u32,
) -> Vec<wgpu::BindGroupEntry<'a>> {
    buffers
        .iter()
        .zip(first_binding..)
        .map(|(b, binding)| wgpu::BindGroupEntry {
            binding,
            resource: b.as_entire_binding(),
        })
        .collect()
}

/// Which adapters a [`GpuKernels`] may open.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterPolicy {
    /// A hardware GPU only: what `--backend auto` asks for, since a software rasteriser (lavapipe,
    /// llvmpipe, `SwiftShader`, WARP) runs the kernels slower than the CPU backend does.
    HardwareOnly,
    /// A hardware GPU, else a software adapter (`--backend gpu`; CI runs every shader on lavapipe so).
    AllowSoftware,
}

/// Whether an adapter renders in software on the CPU: wgpu's device type `Cpu`, or one of the known
/// software rasterisers by name (some drivers report them as another type).
pub fn is_software_adapter(info: &wgpu::AdapterInfo) -> bool {
    let name = info.name.to_ascii_lowercase();
    info.device_type == wgpu::DeviceType::Cpu
        || [
            "llvmpipe",
            "lavapipe",
            "swiftshader",
            "softpipe",
            "microsoft basic render",
        ]
        .iter()
        .any(|software| name.contains(software))
}

/// Picks the adapter: a hardware adapter, else (when `policy` allows) the fallback (CPU) adapter.
fn pick_adapter(instance: &wgpu::Instance, policy: AdapterPolicy) -> Result<wgpu::Adapter, CompoundError> {
    let hardware = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: false,
        compatible_surface: None,
        ..Default::default()
    }));
    if let Ok(a) = hardware
        && !is_software_adapter(&a.get_info())
    {
        return Ok(a);
    }
    if let Some(a) = pollster::block_on(instance.enumerate_adapters(compute_backends()))
        .into_iter()
        .find(|a| !is_software_adapter(&a.get_info()))
    {
        return Ok(a);
    }
    if policy == AdapterPolicy::HardwareOnly {
        return Err(CompoundError::NoAdapter(
            "no hardware GPU adapter (software rasterisers are not used by `auto`)".into(),
        ));
    }
    pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        power_preference: wgpu::PowerPreference::HighPerformance,
        force_fallback_adapter: true,
        compatible_surface: None,
        ..Default::default()
    }))
    .or_else(|fallback_error| {
        // Some drivers expose lavapipe only as a normal adapter of type Cpu.
        pollster::block_on(instance.enumerate_adapters(compute_backends()))
            .into_iter()
            .next()
            .ok_or_else(|| CompoundError::NoAdapter(fallback_error.to_string()))
    })
}

impl GpuKernels {
    /// Opens a hardware adapter, else a software one (what `--backend gpu` uses), and builds the
    /// pipelines.
    pub fn new() -> Result<Self, CompoundError> {
        Self::with_policy(AdapterPolicy::AllowSoftware)
    }

    /// Opens an adapter `policy` allows and builds the pipelines.
    pub fn with_policy(policy: AdapterPolicy) -> Result<Self, CompoundError> {
        let backends = compute_backends();
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let adapter = pick_adapter(&instance, policy)?;
        let adapter_info = adapter.get_info();
        let adapter_limits = adapter.limits();
        // The kernels need at most 6 storage buffers per stage (the default 8 covers it); take the
        // adapter's largest bindings so that slabs are as few as possible.
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: adapter_limits.max_storage_buffer_binding_size,
            max_buffer_size: adapter_limits.max_buffer_size,
            ..wgpu::Limits::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("marus-engine"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| CompoundError::NoAdapter(e.to_string()))?;
        // Validation or out-of-memory errors become CompoundError::Gpu instead of a panic.
        let errors = std::sync::Arc::new(std::sync::Mutex::new(None::<String>));
        let sink = errors.clone();
        device.on_uncaptured_error(std::sync::Arc::new(move |e: wgpu::Error| {
            if let Ok(mut slot) = sink.lock() {
                slot.get_or_insert_with(|| e.to_string());
            }
        }));
        let max_binding = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size);
        let alignment = u64::from(limits.min_uniform_buffer_offset_alignment);
        let param_stride = (std::mem::size_of::<VnnParams>() as u64).div_ceil(alignment) * alignment;

        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame"),
            entries: &[
                uniform_entry(std::mem::size_of::<VnnParams>() as u64),
                storage_entry(1, true),
                storage_entry(2, true),
                storage_entry(3, false),
                storage_entry(4, false),
            ],
        });
        let fill_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("fill_holes"),
            entries: &[
                uniform_entry(std::mem::size_of::<FillParams>() as u64),
                storage_entry(1, true),
                storage_entry(2, true),
                storage_entry(3, true),
                storage_entry(4, true),
                storage_entry(5, true),
                storage_entry(6, false),
                storage_entry(7, false),
            ],
        });
        let resolve_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("resolve_sums"),
            entries: &[
                uniform_entry(std::mem::size_of::<FillParams>() as u64),
                storage_entry(1, true),
                storage_entry(2, true),
                storage_entry(3, false),
            ],
        });
        let sort_write_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("sort lists"),
            entries: &[
                storage_entry(0, false),
                storage_entry(1, false),
                storage_entry(2, false),
            ],
        });
        let sort_apply_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("sort_apply lists"),
            entries: &[storage_entry(0, true), storage_entry(1, false)],
        });
        let pipeline = |kernel: marus_shaders::Kernel, layouts: &[&wgpu::BindGroupLayout]| {
            let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(kernel.name),
                source: wgpu::ShaderSource::Wgsl(kernel.source().into()),
            });
            let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(kernel.name),
                bind_group_layouts: &layouts.iter().map(|l| Some(*l)).collect::<Vec<_>>(),
                immediate_size: 0,
            });
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(kernel.name),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                cache: None,
            })
        };
        let elect = pipeline(marus_shaders::COMPOUND_ELECT, &[&frame_layout]);
        let splat = pipeline(marus_shaders::COMPOUND_SPLAT, &[&frame_layout]);
        let sum = pipeline(marus_shaders::COMPOUND_SUM, &[&frame_layout]);
        let resolve_sums = pipeline(marus_shaders::RESOLVE_SUMS, &[&resolve_layout]);
        let vnn = pipeline(marus_shaders::COMPOUND_VNN, &[&frame_layout]);
        let fill = pipeline(marus_shaders::FILL_HOLES, &[&fill_layout]);
        let mark_bricks = pipeline(marus_shaders::MARK_BRICKS, &[&fill_layout]);
        let sort_count = pipeline(marus_shaders::SORT_COUNT, &[&frame_layout, &sort_write_layout]);
        let sort_scan = pipeline(marus_shaders::SORT_SCAN, &[&frame_layout, &sort_write_layout]);
        let sort_scatter = pipeline(marus_shaders::SORT_SCATTER, &[&frame_layout, &sort_write_layout]);
        let sort_apply = pipeline(marus_shaders::SORT_APPLY, &[&frame_layout, &sort_apply_layout]);
        let info = BackendInfo {
            kind: BackendKind::Gpu,
            adapter: adapter_info.name.clone(),
            api: format!("{:?}", adapter_info.backend),
            device_type: format!("{:?}", adapter_info.device_type),
        };
        Ok(Self {
            info,
            device,
            queue,
            max_binding,
            param_stride,
            frame_layout,
            fill_layout,
            resolve_layout,
            elect,
            splat,
            sum,
            resolve_sums,
            vnn,
            fill,
            mark_bricks,
            bricks: None,
            sort_write_layout,
            sort_apply_layout,
            sort_count,
            sort_scan,
            sort_scatter,
            sort_apply,
            sort: None,
            sort_limit_bytes: max_binding,
            row_pasted: Vec::new(),
            row_twice: Vec::new(),
            loop_cap: is_software_adapter(&adapter_info).then_some(SOFTWARE_LOOP_CAP),
            dims: [0; 3],
            pool: Vec::new(),
            pool_used_words: Vec::new(),
            pool_capacity_words: POOL_BUFFER_BYTES.min(max_binding) / 4,
            rows: None,
            params: None,
            slabs: Vec::new(),
            elements: None,
            weights: None,
            host_fill: None,
            bind_groups: HashMap::new(),
            frame_bytes: 0,
            errors,
        })
        .and_then(|k| k.check().map(|()| k))
    }

    /// Whether the adapter renders in software (lavapipe, llvmpipe, ..), with llvmpipe's cap on the
    /// loop iterations of one invocation.
    pub fn is_software(&self) -> bool {
        self.loop_cap.is_some()
    }

    /// The first error the device reported, if any.
    fn check(&self) -> Result<(), CompoundError> {
        match self.errors.lock().map(|mut e| e.take()) {
            Ok(Some(e)) => Err(CompoundError::Gpu(e)),
            _ => Ok(()),
        }
    }

    fn storage_buffer(&self, label: &str, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).div_ceil(16) * 16,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    fn params_buffer(&mut self, blocks: usize) -> wgpu::Buffer {
        let needed = blocks as u64 * self.param_stride;
        if let Some((buffer, size)) = &self.params
            && *size >= needed
        {
            return buffer.clone();
        }
        let size = needed.next_power_of_two().max(self.param_stride * 64);
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dispatch params"),
            size,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.params = Some((buffer.clone(), size));
        self.bind_groups.clear();
        buffer
    }

    fn frame_bind_group(
        &mut self,
        pool: u32,
        slab: usize,
        params: &wgpu::Buffer,
    ) -> Result<wgpu::BindGroup, CompoundError> {
        if let Some(bg) = self.bind_groups.get(&(pool, slab)) {
            return Ok(bg.clone());
        }
        let rows = self
            .rows
            .as_ref()
            .ok_or_else(|| gpu_error("row table not uploaded"))?;
        let s = &self.slabs[slab];
        let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("frame"),
            layout: &self.frame_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: params,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<VnnParams>() as u64),
                    }),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: self.pool[pool as usize].as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: rows.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: s.scratch.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: s.state.as_entire_binding(),
                },
            ],
        });
        self.bind_groups.insert((pool, slab), bg.clone());
        Ok(bg)
    }

    fn read_back(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u32>, CompoundError> {
        let size = bytes.div_ceil(4) * 4;
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: size.max(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("readback"),
            });
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.slice(..size).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(gpu_error)?;
        rx.recv().map_err(gpu_error)?.map_err(gpu_error)?;
        let data = staging.slice(..size).get_mapped_range().map_err(gpu_error)?;
        let words = bytemuck::cast_slice::<u8, u32>(&data).to_vec();
        drop(data);
        staging.unmap();
        Ok(words)
    }

    /// A bind group of a kernel whose binding 0 is a `FillParams` block of `params` (dynamic offset) and
    /// whose bindings 1, 2, .. are `buffers`, whole.
    fn fill_params_bind_group(
        &self,
        label: &str,
        layout: &wgpu::BindGroupLayout,
        params: &wgpu::Buffer,
        buffers: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: params,
                offset: 0,
                size: wgpu::BufferSize::new(std::mem::size_of::<FillParams>() as u64),
            }),
        }];
        entries.extend(whole_buffer_entries(buffers, 1));
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout,
            entries: &entries,
        })
    }

    /// The contributions a PLUS-mode splat makes at most (each pasted pixel reaches 1 voxel, or 8
    /// corners), or `None` when the sorted paste cannot take the frame: its lists would exceed a
    /// binding or `sort_apply`'s dispatch, its paste order would not fit 32 bits, or (on a software
    /// adapter) a voxel's run could need more loop iterations than the adapter allows.
    fn sort_contributions(&self, p: &SplatParams) -> Option<u64> {
        let (w, h, first_row) = (u64::from(p.image[0]), p.image[1] as usize, p.image[3] as usize);
        if 16 * w * h as u64 > u64::from(u32::MAX) {
            return None;
        }
        let rows = first_row..first_row + h;
        if let Some(cap) = self.loop_cap {
            let twice = self.row_twice.get(rows.clone())?.iter().any(|&t| t);
            let per_voxel = contributions_per_voxel([p.window[0], p.window[1]], twice);
            // A margin for the kernel's few other loop iterations.
            if sort_apply_iterations(per_voxel) + 64 > cap {
                return None;
            }
        }
        let pasted: u64 = self.row_pasted.get(rows)?.iter().map(|&n| u64::from(n)).sum();
        let contributions = pasted * if p.mode[0] == 1 { 8 } else { 1 };
        let fits = contributions <= SORT_MAX_CONTRIBUTIONS
            && Self::sort_bytes(contributions)
                .iter()
                .all(|&b| b <= self.sort_limit_bytes);
        fits.then_some(contributions)
    }

    /// Bytes of the sorted paste's lists and entries for `capacity` contributions.
    fn sort_bytes(capacity: u64) -> [u64; 2] {
        [(2 * (capacity + 64) + 2) * 4, 2 * capacity * 4]
    }

    /// Makes sure the sorted paste's buffers hold `contributions`.
    fn ensure_sort_capacity(&mut self, contributions: u64) {
        if self.sort.as_ref().is_some_and(|s| s.capacity >= contributions) {
            return;
        }
        // At least 64 Ki contributions, and growing geometrically, so that a sweep of slowly growing
        // frames reallocates rarely; never past the binding limit.
        let within = |c: u64| {
            c <= SORT_MAX_CONTRIBUTIONS && Self::sort_bytes(c).iter().all(|&b| b <= self.sort_limit_bytes)
        };
        let grown = self.sort.as_ref().map_or(0, |s| s.capacity * 2);
        let capacity = [contributions.max(1 << 16), grown]
            .into_iter()
            .filter(|&c| c > contributions && within(c))
            .max()
            .unwrap_or(contributions);
        let [lists_bytes, entries_bytes] = Self::sort_bytes(capacity);
        let lists = self.storage_buffer("sort lists", lists_bytes);
        let entries = self.storage_buffer("sort entries", entries_bytes);
        let header = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("sort header"),
            size: 16,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::INDIRECT | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let whole = |label, layout, buffers: &[&wgpu::Buffer]| {
            self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout,
                entries: &whole_buffer_entries(buffers, 0),
            })
        };
        let write_group = whole(
            "sort lists",
            &self.sort_write_layout,
            &[&lists, &entries, &header],
        );
        let apply_group = whole("sort_apply lists", &self.sort_apply_layout, &[&lists, &entries]);
        self.sort = Some(SortBuffers {
            capacity,
            header,
            write_group,
            apply_group,
        });
    }

    /// The order-free MEAN: encodes `resolve_sums` on every slab (sums -> `packed` states).
    fn encode_resolve_sums(&self, encoder: &mut wgpu::CommandEncoder) {
        let stride = self.param_stride as usize;
        let mut bytes = vec![0u8; self.slabs.len().max(1) * stride];
        for (i, s) in self.slabs.iter().enumerate() {
            let p = FillParams {
                dims: [self.dims[0], self.dims[1], self.dims[2], 0],
                slab: [s.z[0], s.z[1], 0, 0],
                counts: [0; 4],
            };
            bytes[i * stride..i * stride + std::mem::size_of::<FillParams>()]
                .copy_from_slice(bytemuck::bytes_of(&p));
        }
        let params = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("resolve_sums params"),
            contents: &bytes,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("resolve_sums"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.resolve_sums);
        for (i, s) in self.slabs.iter().enumerate() {
            let Some(packed) = &s.packed else { continue };
            let bg = self.fill_params_bind_group(
                "resolve_sums",
                &self.resolve_layout,
                &params,
                &[&s.state, &s.scratch, packed],
            );
            let groups = (s.voxels.div_ceil(64).max(1)) as u32;
            pass.set_bind_group(0, &bg, &[(i * stride) as u32]);
            pass.dispatch_workgroups(groups.min(65535), groups.div_ceil(65535), 1);
        }
    }
}

impl Kernels for GpuKernels {
    fn info(&self) -> &BackendInfo {
        &self.info
    }

    fn max_binding_bytes(&self) -> u64 {
        self.max_binding
    }

    fn allocate(
        &mut self,
        dims: [u32; 3],
        slabs: &[[u32; 2]],
        fill: &FillTable,
        sums: bool,
        max_binding: u64,
    ) -> Result<(), CompoundError> {
        self.sort_limit_bytes = max_binding.min(self.max_binding);
        self.sort = None;
        self.host_fill = self
            .loop_cap
            .filter(|&cap| fill_holes_iterations(&fill.elements) > cap)
            .map(|_| fill.clone());
        let plane = u64::from(dims[0]) * u64::from(dims[1]);
        self.dims = dims;
        self.slabs = slabs
            .iter()
            .map(|s| {
                let voxels = u64::from(s[1] - s[0]) * plane;
                Slab {
                    z: *s,
                    voxels,
                    state: self.storage_buffer("state", voxels * 4),
                    scratch: self.storage_buffer("scratch", voxels * 4),
                    out: self.storage_buffer("out", voxels.div_ceil(4) * 4),
                    packed: sums.then(|| self.storage_buffer("packed states", voxels * 4)),
                }
            })
            .collect();
        let elements: Vec<u32> = fill
            .elements
            .iter()
            .flat_map(|e| [e.kind, e.a, e.b, e.c])
            .chain([0; 4])
            .collect();
        let weights: Vec<u32> = fill.weights.iter().copied().chain([0; 4]).collect();
        let init = |label, data: &[u32]| {
            self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(data),
                usage: wgpu::BufferUsages::STORAGE,
            })
        };
        let bricks: u64 = dims.iter().map(|&d| u64::from(d.div_ceil(8))).product();
        self.bricks = Some(self.storage_buffer("known bricks", bricks * 4));
        self.elements = Some(init("fill elements", &elements));
        self.weights = Some(init("fill weights", &weights));
        self.bind_groups.clear();
        Ok(())
    }

    fn upload_frame(&mut self, image: &GrayImage) -> Result<FrameSlot, CompoundError> {
        let words = pack_pixels(image.pixels());
        let n = words.len() as u64;
        if n > self.pool_capacity_words {
            return Err(gpu_error(format!(
                "a {}x{} frame does not fit one storage binding of {} bytes",
                image.width(),
                image.height(),
                self.pool_capacity_words * 4
            )));
        }
        let fits = self
            .pool_used_words
            .last()
            .is_some_and(|&used| used + n <= self.pool_capacity_words);
        if !fits {
            let buffer = self.storage_buffer("frame pool", self.pool_capacity_words * 4);
            self.pool.push(buffer);
            self.pool_used_words.push(0);
        }
        let index = self.pool.len() - 1;
        let offset = self.pool_used_words[index];
        self.queue
            .write_buffer(&self.pool[index], offset * 4, bytemuck::cast_slice(&words));
        self.pool_used_words[index] += n;
        self.frame_bytes += n * 4;
        Ok(FrameSlot {
            pool: index as u32,
            word_offset: offset as u32,
        })
    }

    fn frame_bytes(&self) -> u64 {
        self.frame_bytes
    }

    fn set_rows(&mut self, rows: &[RowSegments]) -> Result<(), CompoundError> {
        let span = |a: i32, b: i32| u32::try_from(b - a + 1).unwrap_or(0);
        self.row_pasted = rows.iter().map(|r| span(r[0], r[1]) + span(r[2], r[3])).collect();
        self.row_twice = rows.iter().map(|r| r[0].max(r[2]) <= r[1].min(r[3])).collect();
        self.rows = Some(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("row table"),
            contents: bytemuck::cast_slice(rows),
            usage: wgpu::BufferUsages::STORAGE,
        }));
        self.bind_groups.clear();
        Ok(())
    }

    fn reset(&mut self) -> Result<(), CompoundError> {
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("reset") });
        for s in &self.slabs {
            encoder.clear_buffer(&s.state, 0, None);
            encoder.clear_buffer(&s.scratch, 0, None);
        }
        self.queue.submit([encoder.finish()]);
        Ok(())
    }

    fn run(&mut self, dispatches: &[Dispatch]) -> Result<RunReport, CompoundError> {
        let mut report = RunReport::default();
        for chunk in dispatches.chunks(DISPATCHES_PER_SUBMIT) {
            // Which splats take the sorted paste, and buffers for the largest of them.
            let mut sorted = Vec::with_capacity(chunk.len());
            for d in chunk {
                let contributions = match d {
                    Dispatch::Splat { params, .. } => self.sort_contributions(params),
                    _ => None,
                };
                if let Some(n) = contributions {
                    self.ensure_sort_capacity(n);
                }
                sorted.push(contributions.is_some());
            }
            let params_buffer = self.params_buffer(chunk.len());
            let stride = self.param_stride as usize;
            let mut bytes = vec![0u8; chunk.len() * stride];
            for (i, d) in chunk.iter().enumerate() {
                let block = match d {
                    Dispatch::Splat { params, .. } | Dispatch::Sum { params, .. } => {
                        bytemuck::bytes_of(params)
                    }
                    Dispatch::Vnn { params, .. } => bytemuck::bytes_of(params),
                };
                bytes[i * stride..i * stride + block.len()].copy_from_slice(block);
            }
            self.queue.write_buffer(&params_buffer, 0, &bytes);
            report.param_bytes += bytes.len() as u64;
            let mut groups = Vec::with_capacity(chunk.len());
            for d in chunk {
                let (slot, slab) = match d {
                    Dispatch::Splat { slot, slab, .. }
                    | Dispatch::Sum { slot, slab, .. }
                    | Dispatch::Vnn { slot, slab, .. } => (*slot, *slab),
                };
                groups.push(self.frame_bind_group(slot.pool, slab, &params_buffer)?);
            }
            let mut encoder = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("compound"),
                });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("compound"),
                    timestamp_writes: None,
                });
                for (i, (d, bg)) in chunk.iter().zip(&groups).enumerate() {
                    let offset = (i * stride) as u32;
                    match d {
                        Dispatch::Splat { params, .. } if sorted[i] => {
                            let Some(sort) = &self.sort else {
                                return Err(gpu_error("sorted paste buffers not allocated"));
                            };
                            let x = params.image[0].div_ceil(64);
                            let y = params.image[1];
                            pass.set_bind_group(0, bg, &[offset]);
                            pass.set_bind_group(1, &sort.write_group, &[]);
                            pass.set_pipeline(&self.sort_count);
                            pass.dispatch_workgroups(x, y, 1);
                            pass.set_pipeline(&self.sort_scan);
                            pass.dispatch_workgroups(1, 1, 1);
                            pass.set_pipeline(&self.sort_scatter);
                            pass.dispatch_workgroups(x, y, 1);
                            pass.set_bind_group(1, &sort.apply_group, &[]);
                            pass.set_pipeline(&self.sort_apply);
                            pass.dispatch_workgroups_indirect(&sort.header, 0);
                        }
                        Dispatch::Splat { params, .. } => {
                            report.gathered_splats += 1;
                            let x = params.image[0].div_ceil(64);
                            let y = params.image[1];
                            pass.set_bind_group(0, bg, &[offset]);
                            pass.set_pipeline(&self.elect);
                            pass.dispatch_workgroups(x, y, 1);
                            pass.set_pipeline(&self.splat);
                            pass.dispatch_workgroups(x, y, 1);
                        }
                        Dispatch::Sum { params, .. } => {
                            pass.set_bind_group(0, bg, &[offset]);
                            pass.set_pipeline(&self.sum);
                            pass.dispatch_workgroups(params.image[0].div_ceil(64), params.image[1], 1);
                        }
                        Dispatch::Vnn { params, .. } => {
                            pass.set_bind_group(0, bg, &[offset]);
                            pass.set_pipeline(&self.vnn);
                            pass.dispatch_workgroups(
                                params.box_size[0].div_ceil(4),
                                params.box_size[1].div_ceil(4),
                                params.box_size[2].div_ceil(4),
                            );
                        }
                    }
                }
            }
            self.queue.submit([encoder.finish()]);
            self.check()?;
        }
        Ok(report)
    }

    fn resolve(&mut self, fill: &[FillParams]) -> Result<Vec<u8>, CompoundError> {
        if self.host_fill.is_some() {
            let states = self.states()?;
            let Some(table) = &self.host_fill else {
                return Err(gpu_error("host hole-filling table missing"));
            };
            let volume = crate::cpu::fill_plus::VolumeStates {
                dims: self.dims,
                states: &states,
            };
            return Ok(crate::cpu::fill_plus::fill_volume(
                &volume,
                &table.elements,
                &table.weights,
                Some(table.reach),
            ));
        }
        let stride = self.param_stride as usize;
        let mut bytes = vec![0u8; fill.len().max(1) * stride];
        for (i, p) in fill.iter().enumerate() {
            bytes[i * stride..i * stride + std::mem::size_of::<FillParams>()]
                .copy_from_slice(bytemuck::bytes_of(p));
        }
        let params = self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("fill params"),
            contents: &bytes,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let (Some(elements), Some(weights)) = (&self.elements, &self.weights) else {
            return Err(gpu_error("fill tables not allocated"));
        };
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("fill_holes"),
            });
        let Some(bricks) = &self.bricks else {
            return Err(gpu_error("brick mask not allocated"));
        };
        let groups: Vec<wgpu::BindGroup> = (0..fill.len())
            .map(|s| {
                let prev = if s > 0 {
                    self.slabs[s - 1].states()
                } else {
                    self.slabs[s].states()
                };
                let next = self.slabs.get(s + 1).map_or(self.slabs[s].states(), Slab::states);
                self.fill_params_bind_group(
                    "fill_holes",
                    &self.fill_layout,
                    &params,
                    &[
                        elements,
                        weights,
                        prev,
                        self.slabs[s].states(),
                        next,
                        &self.slabs[s].out,
                        bricks,
                    ],
                )
            })
            .collect();
        self.encode_resolve_sums(&mut encoder);
        encoder.clear_buffer(bricks, 0, None);
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("fill_holes"),
                timestamp_writes: None,
            });
            // Every slab's bricks are marked before any slab is filled: a hole reads its neighbours'.
            pass.set_pipeline(&self.mark_bricks);
            for (s, bg) in groups.iter().enumerate() {
                let voxel_groups = self.slabs[s].voxels.div_ceil(64).max(1) as u32;
                pass.set_bind_group(0, bg, &[(s * stride) as u32]);
                pass.dispatch_workgroups(voxel_groups.min(65535), voxel_groups.div_ceil(65535), 1);
            }
            pass.set_pipeline(&self.fill);
            for ((s, p), bg) in fill.iter().enumerate().zip(&groups) {
                let word_groups = p.counts[1].div_ceil(64).max(1);
                pass.set_bind_group(0, bg, &[(s * stride) as u32]);
                pass.dispatch_workgroups(word_groups.min(65535), word_groups.div_ceil(65535), 1);
            }
        }
        self.queue.submit([encoder.finish()]);
        self.check()?;
        let mut words = Vec::with_capacity(self.slabs.len());
        let mut counts = Vec::with_capacity(self.slabs.len());
        for s in &self.slabs {
            words.push(self.read_back(&s.out, s.voxels.div_ceil(4) * 4)?);
            counts.push(s.voxels as usize);
        }
        Ok(unpack_slabs(&words, &counts))
    }

    fn wait_idle(&mut self) -> Result<(), CompoundError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(gpu_error)?;
        self.check()
    }

    fn states(&mut self) -> Result<Vec<u32>, CompoundError> {
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("resolve_sums"),
            });
        self.encode_resolve_sums(&mut encoder);
        self.queue.submit([encoder.finish()]);
        self.check()?;
        let mut out = Vec::new();
        for s in &self.slabs {
            let mut w = self.read_back(s.states(), s.voxels * 4)?;
            w.truncate(s.voxels as usize);
            out.extend(w);
        }
        Ok(out)
    }
}
