//! Opening the device: the adapter's limits, the bind-group layouts the kernels share, and one compute
//! pipeline per WGSL kernel.

use std::collections::HashMap;

use super::adapter::{AdapterPolicy, compute_backends, is_software_adapter, pick_adapter};
use super::loop_cap::SOFTWARE_LOOP_CAP;
use super::{ByInterpolation, GpuKernels, POOL_BUFFER_BYTES};
use crate::backend::{BackendInfo, BackendKind};
use crate::compound::CompoundError;
use crate::layout::{FillParams, VnnParams};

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

/// A compute pipeline of `kernel`'s `main` over `layouts`, its overrides set to `constants`.
fn create_pipeline(
    device: &wgpu::Device,
    kernel: marus_shaders::Kernel,
    layouts: &[&wgpu::BindGroupLayout],
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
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
        compilation_options: wgpu::PipelineCompilationOptions {
            constants,
            ..Default::default()
        },
        cache: None,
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
        let pipeline_with = |kernel, layouts: &[&wgpu::BindGroupLayout], constants: &[(&str, f64)]| {
            create_pipeline(&device, kernel, layouts, constants)
        };
        let pipeline = |kernel, layouts: &[&wgpu::BindGroupLayout]| pipeline_with(kernel, layouts, &[]);
        // One pipeline per interpolation: the kernel's LINEAR override.
        let by_interpolation = |kernel, layouts: &[&wgpu::BindGroupLayout]| ByInterpolation {
            nearest: pipeline_with(kernel, layouts, &[("LINEAR", 0.0)]),
            linear: pipeline_with(kernel, layouts, &[("LINEAR", 1.0)]),
        };
        let elect = pipeline(marus_shaders::COMPOUND_ELECT, &[&frame_layout]);
        let splat = pipeline(marus_shaders::COMPOUND_SPLAT, &[&frame_layout]);
        let sum = pipeline(marus_shaders::COMPOUND_SUM, &[&frame_layout]);
        let resolve_sums = pipeline(marus_shaders::RESOLVE_SUMS, &[&resolve_layout]);
        let vnn = pipeline(marus_shaders::COMPOUND_VNN, &[&frame_layout]);
        let fill = pipeline(marus_shaders::FILL_HOLES, &[&fill_layout]);
        let mark_bricks = pipeline(marus_shaders::MARK_BRICKS, &[&fill_layout]);
        let resolve_states = pipeline(marus_shaders::RESOLVE_STATES, &[&fill_layout]);
        let sort_count = by_interpolation(marus_shaders::SORT_COUNT, &[&frame_layout, &sort_write_layout]);
        let sort_scan = pipeline(marus_shaders::SORT_SCAN, &[&frame_layout, &sort_write_layout]);
        let sort_scatter =
            by_interpolation(marus_shaders::SORT_SCATTER, &[&frame_layout, &sort_write_layout]);
        let sort_apply = by_interpolation(marus_shaders::SORT_APPLY, &[&frame_layout, &sort_apply_layout]);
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
            resolve_states,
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
}
