//! The GPU backend's buffers: storage and per-dispatch parameter buffers, the bind groups over them,
//! and reading a buffer back to the host.

use super::{GpuKernels, gpu_error};
use crate::compound::CompoundError;
use crate::layout::{FillParams, VnnParams};

/// Bind-group entries for whole buffers, numbered from `first_binding`.
pub(super) fn whole_buffer_entries<'a>(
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

impl GpuKernels {
    pub(super) fn storage_buffer(&self, label: &str, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).div_ceil(16) * 16,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    }

    pub(super) fn params_buffer(&mut self, blocks: usize) -> wgpu::Buffer {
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

    pub(super) fn frame_bind_group(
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

    pub(super) fn read_back(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u32>, CompoundError> {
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
    pub(super) fn fill_params_bind_group(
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
}
