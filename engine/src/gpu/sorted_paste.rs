//! The sorted paste's side of the GPU backend: which PLUS-mode splats it can take (within the bindings,
//! `sort_apply`'s dispatch and a software adapter's loop cap), and its buffers, grown for the largest
//! frame so far.

use super::GpuKernels;
use super::buffers::whole_buffer_entries;
use super::loop_cap::{contributions_per_voxel, sort_apply_iterations};
use crate::layout::SplatParams;

/// `sort_apply` runs one invocation per touched voxel in workgroups of 64, dispatched along x only
/// (WebGPU's guaranteed 65535 workgroups per dimension), so one frame's contributions into one slab
/// are capped at this; a larger frame takes the leader gather.
const SORT_MAX_CONTRIBUTIONS: u64 = 65535 * 64;

/// The sorted paste's buffers, for up to `capacity` contributions of one frame into one slab.
pub(super) struct SortBuffers {
    capacity: u64,
    pub(super) header: wgpu::Buffer,
    /// lists, entries, header: what `sort_count`, `sort_scan` and `sort_scatter` bind as group 1.
    pub(super) write_group: wgpu::BindGroup,
    /// lists, entries: `sort_apply`'s group 1 (the header is its indirect dispatch buffer then).
    pub(super) apply_group: wgpu::BindGroup,
}

impl GpuKernels {
    /// The contributions a PLUS-mode splat makes at most (each pasted pixel reaches 1 voxel, or 8
    /// corners), or `None` when the sorted paste cannot take the frame: its lists would exceed a
    /// binding or `sort_apply`'s dispatch, its paste order would not fit 32 bits, or (on a software
    /// adapter) a voxel's run could need more loop iterations than the adapter allows.
    pub(super) fn sort_contributions(&self, p: &SplatParams) -> Option<u64> {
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
    pub(super) fn ensure_sort_capacity(&mut self, contributions: u64) {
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
}
