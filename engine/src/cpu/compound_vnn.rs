//! Mirror of `shaders/compound_vnn.wgsl`: backward (gather) compounding. Every voxel of the frame's box
//! projects onto the frame plane; if the plane is nearer than any earlier frame's (and within the
//! maximum distance) and the projection falls on a pasted pixel, the voxel takes that pixel.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use crate::compound::mask::{RowSegments, row_contains};
use crate::layout::{VNN_ONE, VnnParams, pack_state};

#[inline]
fn dot(row: &[i32; 4], i: i32, j: i32, k: i32) -> i32 {
    row[3]
        .wrapping_add(row[0].wrapping_mul(i))
        .wrapping_add(row[1].wrapping_mul(j))
        .wrapping_add(row[2].wrapping_mul(k))
}

/// The pixel value a voxel takes from this frame and its distance, or `None`.
#[inline]
pub fn vnn_sample(
    p: &VnnParams,
    pool: &[u32],
    rows: &[RowSegments],
    i: i32,
    j: i32,
    k: i32,
) -> Option<(u32, u32)> {
    let distance = dot(&p.image_from_volume_w, i, j, k).unsigned_abs();
    if distance > p.mode[0] {
        return None;
    }
    let column = (dot(&p.image_from_volume_u, i, j, k) + VNN_ONE / 2) >> 12;
    let row = (dot(&p.image_from_volume_v, i, j, k) + VNN_ONE / 2) >> 12;
    if column < 0 || row < 0 || column >= p.image[0] as i32 || row >= p.image[1] as i32 {
        return None;
    }
    if !row_contains(&rows[p.image[3] as usize + row as usize], column) {
        return None;
    }
    let index = p.image[2] as usize * 4 + row as usize * p.image[0] as usize + column as usize;
    let value = (pool[index / 4] >> ((index % 4) * 8)) & 0xFF;
    (value >= p.mode[1]).then_some((value, distance))
}

/// `compound_vnn`: one invocation per voxel of the box (inside this slab).
pub fn compound_vnn(
    p: &VnnParams,
    pool: &[u32],
    rows: &[RowSegments],
    distance: &[AtomicU32],
    state: &[AtomicU32],
) {
    let [sx, sy, sz, _] = p.box_size;
    (0..sz).into_par_iter().for_each(|dz| {
        let k = p.box_min[2] + dz;
        if k < p.slab[0] || k >= p.slab[1] {
            return;
        }
        for dy in 0..sy {
            let j = p.box_min[1] + dy;
            for dx in 0..sx {
                let i = p.box_min[0] + dx;
                let Some((value, d)) = vnn_sample(p, pool, rows, i as i32, j as i32, k as i32) else {
                    continue;
                };
                let index = ((k - p.slab[0]) as usize * p.dims[1] as usize + j as usize) * p.dims[0] as usize
                    + i as usize;
                // Distances are stored inverted (0 = no frame yet): nearer means larger.
                if !d > distance[index].load(Ordering::Relaxed) {
                    distance[index].store(!d, Ordering::Relaxed);
                    state[index].store(pack_state(value, 256), Ordering::Relaxed);
                }
            }
        }
    });
}
