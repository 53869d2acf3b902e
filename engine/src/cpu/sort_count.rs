//! Mirror of `shaders/sort_count.wgsl`, the first pass of the sorted paste: every contribution of a
//! pasted pixel counts one for its voxel in `key` (twice where both row segments hold the pixel), for
//! nearest a run of consecutive pixels that reach the same voxel with one atomic, and the first to
//! count a voxel appends it to the touched list.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{
    HEADER_TOUCHED, INTERPOLATION_LINEAR, RUN_PIXELS, linear_cell, linear_target, nearest_target,
    pixel_position, pixel_value, row_segments, run_columns, segment_hits, step_column,
};
use crate::compound::mask::RowSegments;
use crate::layout::SplatParams;

/// The buffers `sort_count` writes.
struct Counts<'a> {
    key: &'a [AtomicU32],
    lists: &'a [AtomicU32],
    header: &'a [AtomicU32],
}

impl Counts<'_> {
    fn count(&self, i: usize, hits: u32) {
        if self.key[i].fetch_add(hits, Ordering::Relaxed) == 0 {
            let slot = self.header[HEADER_TOUCHED].fetch_add(1, Ordering::Relaxed) as usize;
            self.lists[2 * slot].store(i as u32, Ordering::Relaxed);
        }
    }
}

/// Nearest: one voxel per pixel, the run's voxel and hits so far.
fn count_nearest(p: &SplatParams, pool: &[u32], run: [i32; 3], row: &RowSegments, out: &Counts) {
    let [first, end, y] = run;
    let mut counted = None;
    let mut pos = pixel_position(p, first, y);
    for x in first..end {
        let n = segment_hits(row, x);
        if n != 0
            && pixel_value(p, pool, x, y) >= p.mode[2]
            && let Some(i) = nearest_target(p, pos)
        {
            match &mut counted {
                Some((voxel, hits)) if *voxel == i => *hits += n,
                _ => {
                    if let Some((voxel, hits)) = counted {
                        out.count(voxel, hits);
                    }
                    counted = Some((i, n));
                }
            }
        }
        pos = step_column(p, pos);
    }
    if let Some((voxel, hits)) = counted {
        out.count(voxel, hits);
    }
}

/// Trilinear: every used corner counted on its own.
fn count_linear(p: &SplatParams, pool: &[u32], run: [i32; 3], row: &RowSegments, out: &Counts) {
    let [first, end, y] = run;
    let mut pos = pixel_position(p, first, y);
    for x in first..end {
        let n = segment_hits(row, x);
        if n != 0
            && pixel_value(p, pool, x, y) >= p.mode[2]
            && let Some((base, frac)) = linear_cell(p, pos)
        {
            for k in 0..8 {
                if let Some((i, _)) = linear_target(p, base, frac, k) {
                    out.count(i, n);
                }
            }
        }
        pos = step_column(p, pos);
    }
}

/// `sort_count`: one invocation per run of [`RUN_PIXELS`] columns of a row.
pub fn sort_count(
    p: &SplatParams,
    pool: &[u32],
    rows: &[RowSegments],
    key: &[AtomicU32],
    lists: &[AtomicU32],
    header: &[AtomicU32],
) {
    let out = Counts { key, lists, header };
    let invocations = p.image[0].div_ceil(RUN_PIXELS) * p.image[1];
    (0..invocations).into_par_iter().for_each(|id| {
        let run = run_columns(p, id);
        let row = row_segments(p, rows, run[2]);
        if p.mode[0] == INTERPOLATION_LINEAR {
            count_linear(p, pool, run, &row, &out);
        } else {
            count_nearest(p, pool, run, &row, &out);
        }
    });
}
