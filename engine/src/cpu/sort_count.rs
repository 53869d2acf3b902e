//! Mirror of `shaders/sort_count.wgsl`, the first pass of the sorted paste: every contribution of a
//! pasted pixel counts one for its voxel in `key` (twice where both row segments hold the pixel), and
//! the first to count a voxel appends it to the touched list.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{
    HEADER_TOUCHED, INTERPOLATION_LINEAR, linear_cell, linear_target, nearest_target, pixel_position,
    pixel_value, row_segments, segment_hits,
};
use crate::compound::mask::RowSegments;
use crate::layout::SplatParams;

fn count(key: &[AtomicU32], lists: &[AtomicU32], header: &[AtomicU32], i: usize, hits: u32) {
    if key[i].fetch_add(hits, Ordering::Relaxed) == 0 {
        let slot = header[HEADER_TOUCHED].fetch_add(1, Ordering::Relaxed) as usize;
        lists[2 * slot].store(i as u32, Ordering::Relaxed);
    }
}

/// `sort_count`: one invocation per pixel.
pub fn sort_count(
    p: &SplatParams,
    pool: &[u32],
    rows: &[RowSegments],
    key: &[AtomicU32],
    lists: &[AtomicU32],
    header: &[AtomicU32],
) {
    let (w, h) = (p.image[0] as i32, p.image[1] as i32);
    (0..h).into_par_iter().for_each(|y| {
        let row = row_segments(p, rows, y);
        for x in 0..w {
            let hits = segment_hits(&row, x);
            if hits == 0 || pixel_value(p, pool, x, y) < p.mode[2] {
                continue;
            }
            let pos = pixel_position(p, x, y);
            if p.mode[0] == INTERPOLATION_LINEAR {
                let Some((base, frac)) = linear_cell(p, pos) else {
                    continue;
                };
                for k in 0..8 {
                    if let Some((i, _)) = linear_target(p, base, frac, k) {
                        count(key, lists, header, i, hits);
                    }
                }
            } else if let Some(i) = nearest_target(p, pos) {
                count(key, lists, header, i, hits);
            }
        }
    });
}
