//! Mirror of `shaders/sort_scatter.wgsl`, the third pass of the sorted paste: every contribution takes
//! the next slot of its voxel's run (`key` holds the cursor `sort_scan` left) and writes its place in
//! PLUS's paste order with its value and weight. Threads take slots in any order; `sort_apply`
//! restores the paste order.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{
    INTERPOLATION_LINEAR, linear_cell, linear_target, nearest_target, paste_order, pixel_position,
    pixel_value, row_segments, segment_hits,
};
use crate::compound::mask::RowSegments;
use crate::layout::SplatParams;

fn scatter(key: &[AtomicU32], entries: &[AtomicU32], i: usize, order: u32, data: u32) {
    let slot = key[i].fetch_add(1, Ordering::Relaxed) as usize;
    entries[2 * slot].store(order, Ordering::Relaxed);
    entries[2 * slot + 1].store(data, Ordering::Relaxed);
}

/// `sort_scatter`: one invocation per pixel.
pub fn sort_scatter(
    p: &SplatParams,
    pool: &[u32],
    rows: &[RowSegments],
    key: &[AtomicU32],
    entries: &[AtomicU32],
) {
    let (w, h) = (p.image[0] as i32, p.image[1] as i32);
    (0..h).into_par_iter().for_each(|y| {
        let row = row_segments(p, rows, y);
        for x in 0..w {
            let value = pixel_value(p, pool, x, y);
            if segment_hits(&row, x) == 0 || value < p.mode[2] {
                continue;
            }
            let pos = pixel_position(p, x, y);
            // Trilinear: the pixel's cell, or nothing to paste when a corner is outside the volume.
            let cell = if p.mode[0] == INTERPOLATION_LINEAR {
                let Some(cell) = linear_cell(p, pos) else {
                    continue;
                };
                Some(cell)
            } else {
                None
            };
            for seg in 0..2u32 {
                if x < row[2 * seg as usize] || x > row[2 * seg as usize + 1] {
                    continue;
                }
                if let Some((base, frac)) = cell {
                    for k in 0..8 {
                        if let Some((i, weight)) = linear_target(p, base, frac, k) {
                            let order = paste_order(p, x, y, seg, k as u32);
                            scatter(key, entries, i, order, value | ((weight as u32) << 8));
                        }
                    }
                } else if let Some(i) = nearest_target(p, pos) {
                    scatter(key, entries, i, paste_order(p, x, y, seg, 0), value);
                }
            }
        }
    });
}
