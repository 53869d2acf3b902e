//! Mirror of `shaders/compound_elect.wgsl`: every pasted pixel bids for the voxels it reaches; the
//! first pixel in scan order (the smallest pixel id) becomes each voxel's leader for this frame. Bids are
//! `!pixel_id` under an atomic max, so the zeroed buffer means "no leader".

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{
    INTERPOLATION_LINEAR, corner_used, corner_voxel, corner_weights, linear_cell, nearest_voxel,
    pixel_position, pixel_value, row_segments, slab_index,
};
use crate::compound::mask::{RowSegments, row_contains};
use crate::layout::SplatParams;

/// The voxels (slab-local indices) that pixel (x, y) contributes to, in PLUS's corner order.
pub fn pixel_targets(
    p: &SplatParams,
    pool: &[u32],
    rows: &[RowSegments],
    x: i32,
    y: i32,
    out: &mut Vec<usize>,
) {
    out.clear();
    if !row_contains(&row_segments(p, rows, y), x) || pixel_value(p, pool, x, y) < p.mode[2] {
        return;
    }
    let pos = pixel_position(p, x, y);
    if p.mode[0] == INTERPOLATION_LINEAR {
        if let Some((base, frac)) = linear_cell(p, pos) {
            let weights = corner_weights(frac);
            for j in (0..8).rev() {
                if corner_used(p, weights[j])
                    && let Some(i) = slab_index(p, corner_voxel(base, j))
                {
                    out.push(i);
                }
            }
        }
    } else if let Some(v) = nearest_voxel(p, pos)
        && let Some(i) = slab_index(p, v)
    {
        out.push(i);
    }
}

/// `compound_elect`: one invocation per pixel.
pub fn compound_elect(p: &SplatParams, pool: &[u32], rows: &[RowSegments], leader: &[AtomicU32]) {
    let (w, h) = (p.image[0] as i32, p.image[1] as i32);
    (0..h).into_par_iter().for_each(|y| {
        let mut targets = Vec::with_capacity(8);
        for x in 0..w {
            pixel_targets(p, pool, rows, x, y, &mut targets);
            let pixel_id = (y * w + x) as u32;
            for &i in &targets {
                leader[i].fetch_max(!pixel_id, Ordering::Relaxed);
            }
        }
    });
}
