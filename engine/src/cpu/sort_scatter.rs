//! Mirror of `shaders/sort_scatter.wgsl`, the third pass of the sorted paste: every contribution takes
//! a slot of its voxel's entries (`key` holds the cursor `sort_scan` left) and writes its place in
//! PLUS's paste order with its value and weight; for nearest, a run of consecutive pixels that reach
//! the same voxel takes its slots with one atomic and is walked again to write them. Threads take
//! slots in any order; `sort_apply` restores the paste order.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{
    INTERPOLATION_LINEAR, RUN_PIXELS, linear_cell, linear_target, nearest_target, paste_order,
    pixel_position, pixel_value, row_segments, run_columns, step_column,
};
use crate::compound::mask::RowSegments;
use crate::layout::SplatParams;

/// A run of one row's nearest contributions to one voxel: the voxel, how many, and the column of the
/// first.
#[derive(Clone, Copy)]
struct Run {
    voxel: usize,
    n: u32,
    start: i32,
}

/// What `sort_scatter` reads and writes for one segment of one row: columns `[first, end)` of row
/// `y`, all in segment `seg`.
struct Segment<'a> {
    p: &'a SplatParams,
    pool: &'a [u32],
    key: &'a [AtomicU32],
    entries: &'a [AtomicU32],
    first: i32,
    end: i32,
    y: i32,
    seg: u32,
}

impl Segment<'_> {
    /// Writes `run`'s contributions, from its first column up to `end`.
    fn scatter_run(&self, run: Run, end: i32) {
        let p = self.p;
        let mut slot = self.key[run.voxel].fetch_add(run.n, Ordering::Relaxed) as usize;
        let mut pos = pixel_position(p, run.start, self.y);
        for x in run.start..end {
            let value = pixel_value(p, self.pool, x, self.y);
            if value >= p.mode[2] && nearest_target(p, pos) == Some(run.voxel) {
                self.write(slot, paste_order(p, x, self.y, self.seg, 0), value);
                slot += 1;
            }
            pos = step_column(p, pos);
        }
    }

    fn write(&self, slot: usize, order: u32, data: u32) {
        self.entries[2 * slot].store(order, Ordering::Relaxed);
        self.entries[2 * slot + 1].store(data, Ordering::Relaxed);
    }

    /// Nearest: one voxel per pixel, the run's voxel, first column and size so far.
    fn scatter_nearest(&self) {
        let p = self.p;
        let mut run: Option<Run> = None;
        let mut pos = pixel_position(p, self.first, self.y);
        for x in self.first..self.end {
            if let Some(i) = nearest_target(p, pos)
                && pixel_value(p, self.pool, x, self.y) >= p.mode[2]
            {
                match &mut run {
                    Some(r) if r.voxel == i => r.n += 1,
                    _ => {
                        if let Some(r) = run {
                            self.scatter_run(r, x);
                        }
                        run = Some(Run {
                            voxel: i,
                            n: 1,
                            start: x,
                        });
                    }
                }
            }
            pos = step_column(p, pos);
        }
        if let Some(r) = run {
            self.scatter_run(r, self.end);
        }
    }

    /// Trilinear: every used corner takes its slot on its own.
    fn scatter_linear(&self) {
        let p = self.p;
        let mut pos = pixel_position(p, self.first, self.y);
        for x in self.first..self.end {
            let value = pixel_value(p, self.pool, x, self.y);
            if value >= p.mode[2]
                && let Some((base, frac)) = linear_cell(p, pos)
            {
                for k in 0..8 {
                    if let Some((i, weight)) = linear_target(p, base, frac, k) {
                        let slot = self.key[i].fetch_add(1, Ordering::Relaxed) as usize;
                        let order = paste_order(p, x, self.y, self.seg, k as u32);
                        self.write(slot, order, value | ((weight as u32) << 8));
                    }
                }
            }
            pos = step_column(p, pos);
        }
    }
}

/// `sort_scatter`: one invocation per run of [`RUN_PIXELS`] columns of a row.
pub fn sort_scatter(
    p: &SplatParams,
    pool: &[u32],
    rows: &[RowSegments],
    key: &[AtomicU32],
    entries: &[AtomicU32],
) {
    let invocations = p.image[0].div_ceil(RUN_PIXELS) * p.image[1];
    (0..invocations).into_par_iter().for_each(|id| {
        let [columns_first, columns_end, y] = run_columns(p, id);
        let row = row_segments(p, rows, y);
        for seg in 0..2u32 {
            let segment = Segment {
                p,
                pool,
                key,
                entries,
                first: columns_first.max(row[2 * seg as usize]),
                end: columns_end.min(row[2 * seg as usize + 1].saturating_add(1)),
                y,
                seg,
            };
            if p.mode[0] == INTERPOLATION_LINEAR {
                segment.scatter_linear();
            } else {
                segment.scatter_nearest();
            }
        }
    });
}
