//! The GPU backend behind the [`Kernels`] trait: allocating a volume's slabs, uploading frames and row
//! tables, encoding each dispatch's kernels (the sorted paste or the leader gather, the order-free sums,
//! VNN), and resolving the volume with `mark_bricks` and `fill_holes` (`resolve_states` without hole
//! filling; on the host where the loop cap requires it).

use wgpu::util::DeviceExt;

use super::loop_cap::fill_holes_iterations;
use super::{DISPATCHES_PER_SUBMIT, GpuKernels, Slab, gpu_error};
use crate::backend::{BackendInfo, Dispatch, FrameSlot, Kernels, RunReport, pack_pixels, unpack_slabs};
use crate::compound::CompoundError;
use crate::compound::fill::FillTable;
use crate::compound::mask::RowSegments;
use crate::cpu::splat_common::RUN_PIXELS;
use crate::image::GrayImage;
use crate::layout::{FillParams, SplatParams};

/// The workgroups (x, y) of a one-dimensional grid of `invocations` in workgroups of 64, folded into y
/// past WebGPU's 65535 workgroups per dimension (the kernels index `gid.x + gid.y * groups.x * 64`).
fn folded_groups(invocations: u64) -> [u32; 2] {
    let groups = invocations.div_ceil(64).max(1);
    [groups.min(65535) as u32, groups.div_ceil(65535) as u32]
}

/// The workgroups of `sort_count` and `sort_scatter`: one invocation per run of [`RUN_PIXELS`] columns
/// of a row.
fn run_groups(p: &SplatParams) -> [u32; 2] {
    folded_groups(u64::from(p.image[0].div_ceil(RUN_PIXELS)) * u64::from(p.image[1]))
}

impl GpuKernels {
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
            let [x, y] = folded_groups(s.voxels);
            pass.set_bind_group(0, &bg, &[(i * stride) as u32]);
            pass.dispatch_workgroups(x, y, 1);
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
                            let [x, y] = run_groups(params);
                            pass.set_bind_group(0, bg, &[offset]);
                            pass.set_bind_group(1, &sort.write_group, &[]);
                            pass.set_pipeline(self.sort_count.of(params));
                            pass.dispatch_workgroups(x, y, 1);
                            pass.set_pipeline(&self.sort_scan);
                            pass.dispatch_workgroups(1, 1, 1);
                            pass.set_pipeline(self.sort_scatter.of(params));
                            pass.dispatch_workgroups(x, y, 1);
                            pass.set_bind_group(1, &sort.apply_group, &[]);
                            pass.set_pipeline(self.sort_apply.of(params));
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
        // Without hole-filling elements resolve_states only resolves the states: no brick is read.
        let fills_holes = fill.iter().any(|p| p.counts[0] > 0);
        if fills_holes {
            encoder.clear_buffer(bricks, 0, None);
        }
        {
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("fill_holes"),
                timestamp_writes: None,
            });
            // Every slab's bricks are marked before any slab is filled: a hole reads its neighbours'.
            pass.set_pipeline(&self.mark_bricks);
            for (s, bg) in groups.iter().enumerate().filter(|_| fills_holes) {
                let [x, y] = folded_groups(self.slabs[s].voxels);
                pass.set_bind_group(0, bg, &[(s * stride) as u32]);
                pass.dispatch_workgroups(x, y, 1);
            }
            pass.set_pipeline(if fills_holes {
                &self.fill
            } else {
                &self.resolve_states
            });
            for ((s, p), bg) in fill.iter().enumerate().zip(&groups) {
                let [x, y] = folded_groups(u64::from(p.counts[1]));
                pass.set_bind_group(0, bg, &[(s * stride) as u32]);
                pass.dispatch_workgroups(x, y, 1);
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
