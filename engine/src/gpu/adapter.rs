//! Which wgpu adapter the GPU backend opens: a hardware one first, a software rasteriser only where the
//! caller allows it, since the kernels run slower there than the CPU backend does.

use crate::compound::CompoundError;

/// The wgpu backends searched for an adapter: `WGPU_BACKEND` when set (e.g. `gl`), else the primary
/// ones (Vulkan, Metal, DX12). OpenGL is left out by default: its compute support is the weakest, and
/// probing it (EGL) tries to reach a Wayland display, which prints an error on every headless machine.
pub(super) fn compute_backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY)
}

/// Which adapters a [`GpuKernels`](super::GpuKernels) may open.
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
pub(super) fn pick_adapter(
    instance: &wgpu::Instance,
    policy: AdapterPolicy,
) -> Result<wgpu::Adapter, CompoundError> {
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
