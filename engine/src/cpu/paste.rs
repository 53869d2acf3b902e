//! PLUS's forward paste (nearest and trilinear splat) on the CPU, exact and parallel: the CPU backend's
//! splat path.
//!
//! PLUS pastes a frame's pixels one after the other (rows, then each row's two segments, then columns),
//! and MEAN's per-step integer rounding makes a voxel's value depend on the order of its contributions.
//! A frame is pasted here in two parallel phases that keep that order for every voxel:
//!
//! ```text
//!  map:    chunks of rows in parallel; along a row the fixed-point position steps by the per-column
//!          change (PLUS's FULL optimisation, the same integers as pixel_position); each contribution
//!          (voxel, pixel, weight; for nearest a run of the row's pixels on one voxel) is appended to
//!          the bucket owning its voxel
//!            chunk 0: [bucket 0: c c c] [bucket 1: c c] ...      chunk 1: [bucket 0: c] [bucket 1: c c c] ...
//!  apply:  buckets in parallel; a bucket applies its contributions chunk 0 first, then chunk 1, ...
//! ```
//!
//! A voxel belongs to exactly one bucket (a fixed function of its index), so one thread applies all of
//! its contributions, in paste order: the state equals `compound_splat::compound_sequential`'s (PLUS's
//! single-threaded paster) at any thread count. The work is O(contributions); the GPU's leader gather
//! costs O(contributions x window).

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{
    COMPOUNDING_MEAN, INTERPOLATION_LINEAR, apply_linear, apply_nearest, corner_used, corner_voxel,
    corner_weights, row_segments, slab_index,
};
use crate::compound::mask::RowSegments;
use crate::layout::{FIXED_ONE, SplatParams, pack_state, state_acc, state_value};

/// Buckets a frame's contributions are split into (voxel owners). Fixed, so the split does not depend on
/// the thread count; more buckets than threads balance the apply phase.
const BUCKETS: usize = 64;
/// Consecutive voxel indices kept in one bucket (a run of 64 states = 256 bytes, four cache lines).
const RUN_SHIFT: u32 = 6;

/// The reusable per-chunk buckets of the map phase (kept between frames to avoid reallocating).
#[derive(Debug, Default)]
pub struct PasteScratch {
    chunks: Vec<ChunkScratch>,
}

/// The map phase's per-chunk state: its buckets, and room for one row's nearest voxels.
#[derive(Debug, Default)]
struct ChunkScratch {
    buckets: Vec<Vec<Run>>,
    voxels: Vec<u32>,
}

/// A contribution of the map phase, applied by the owner of voxel `index`.
///
/// - Nearest: `count` consecutive pixels of one row, from pixel `pixel` of the frame (row-major), on
///   voxel `index` (a row crosses a voxel in one run, several pixels long where pixels are finer than
///   voxels).
/// - Trilinear: pixel `pixel`'s two corners along x of one (y, z) edge of its cell, `weights[0]` on voxel
///   `index` and `weights[1]` on `index + 1` (fixed point; 0: that corner takes no part). The two are
///   distinct voxels, so their order does not matter; one record instead of two halves the map's writes.
#[derive(Debug, Clone, Copy)]
struct Run {
    index: u32,
    pixel: u32,
    count_or_weights: [u16; 2],
}

#[inline]
fn bucket_of(index: usize) -> usize {
    (index >> RUN_SHIFT) % BUCKETS
}

/// Appends the contributions of row `y` to `buckets`, in paste order. `voxels` is scratch space.
fn map_row(
    p: &SplatParams,
    pixels: &[u8],
    rows: &[RowSegments],
    y: i32,
    buckets: &mut [Vec<Run>],
    voxels: &mut Vec<u32>,
) {
    let w = p.image[0] as i32;
    let row = row_segments(p, rows, y);
    let dims = [p.dims[0] as i32, p.dims[1] as i32, p.dims[2] as i32];
    let linear = p.mode[0] == INTERPOLATION_LINEAR;
    let frame_start = p.image[2] as usize * 4;
    // pixel_position(x, y) = t + y * dy + x * dx in wrapping i32 arithmetic; stepping by dx gives the same
    // integers, since wrapping addition is exact modulo 2^32.
    let at_row: [i32; 3] = std::array::from_fn(|a| {
        p.volume_from_image_t[a].wrapping_add(y.wrapping_mul(p.volume_from_image_y[a]))
    });
    let step = [
        p.volume_from_image_x[0],
        p.volume_from_image_x[1],
        p.volume_from_image_x[2],
    ];
    let row_start = y as usize * p.image[0] as usize;
    for seg in 0..2 {
        let (xs, xe) = (row[2 * seg].max(0), row[2 * seg + 1].min(w - 1));
        if xs > xe {
            continue;
        }
        let start: [i32; 3] = std::array::from_fn(|a| at_row[a].wrapping_add(xs.wrapping_mul(step[a])));
        if linear {
            let mut pos = start;
            for x in xs..=xe {
                let pixel = row_start + x as usize;
                if u32::from(pixels[frame_start + pixel]) >= p.mode[2] {
                    push_linear(p, dims, pos, pixel as u32, buckets);
                }
                for (coordinate, delta) in pos.iter_mut().zip(step) {
                    *coordinate = coordinate.wrapping_add(delta);
                }
            }
            continue;
        }
        nearest_voxels(p, start, step, (xe - xs + 1) as usize, voxels);
        // Nearest: a run is the row's consecutive pixels on one voxel. Rejected pixels stay inside a
        // run (the apply phase skips them), so that runs are only broken by a change of voxel.
        let mut t = 0;
        while t < voxels.len() {
            let index = voxels[t];
            let first = t;
            t += 1;
            while t < voxels.len() && voxels[t] == index && t - first < usize::from(u16::MAX) {
                t += 1;
            }
            if index != OUTSIDE {
                buckets[bucket_of(index as usize)].push(Run {
                    index,
                    pixel: (row_start + xs as usize + first) as u32,
                    count_or_weights: [(t - first) as u16, 0],
                });
            }
        }
    }
}

/// Marks a pixel whose nearest voxel is outside this slab.
const OUTSIDE: u32 = u32::MAX;

/// The slab index of the nearest voxel of `n` consecutive pixels from fixed-point position `start`,
/// `step` apart ([`OUTSIDE`] where outside the slab): one pass without branches, which the compiler
/// vectorises.
fn nearest_voxels(p: &SplatParams, start: [i32; 3], step: [i32; 3], n: usize, voxels: &mut Vec<u32>) {
    voxels.clear();
    voxels.resize(n, 0);
    let [nx, ny, _] = [p.dims[0], p.dims[1], p.dims[2]];
    let (z0, z1) = (p.slab[0], p.slab[1]);
    for (t, out) in voxels.iter_mut().enumerate() {
        let t = t as i32;
        let v: [u32; 3] = std::array::from_fn(|a| {
            (start[a]
                .wrapping_add(t.wrapping_mul(step[a]))
                .wrapping_add(FIXED_ONE / 2)
                >> 14) as u32
        });
        // A negative coordinate wraps to a large u32, so one comparison per axis checks both ends.
        let inside = v[0] < nx && v[1] < ny && v[2] >= z0 && v[2] < z1;
        let index = ((v[2].wrapping_sub(z0)).wrapping_mul(ny).wrapping_add(v[1]))
            .wrapping_mul(nx)
            .wrapping_add(v[0]);
        *out = if inside { index } else { OUTSIDE };
    }
}

#[inline]
fn push_linear(p: &SplatParams, dims: [i32; 3], pos: [i32; 3], pixel: u32, buckets: &mut [Vec<Run>]) {
    let base = [pos[0] >> 14, pos[1] >> 14, pos[2] >> 14];
    let frac = [
        pos[0] & (FIXED_ONE - 1),
        pos[1] & (FIXED_ONE - 1),
        pos[2] & (FIXED_ONE - 1),
    ];
    if !(0..3).all(|a| base[a] >= 0 && base[a] + i32::from(frac[a] != 0) < dims[a]) {
        return;
    }
    let weights = corner_weights(frac);
    let used = |w: i32| if corner_used(p, w) { w as u16 } else { 0 };
    // Corner j has x side bit 2: j and j + 4 are the two x corners of one (y, z) edge.
    for j in (0..4).rev() {
        let (w0, w1) = (used(weights[j]), used(weights[j + 4]));
        if w0 == 0 && w1 == 0 {
            continue;
        }
        let Some(i) = slab_index(p, corner_voxel(base, j)) else {
            continue;
        };
        let (b0, b1) = (bucket_of(i), bucket_of(i + 1));
        if b0 == b1 {
            buckets[b0].push(Run {
                index: i as u32,
                pixel,
                count_or_weights: [w0, w1],
            });
        } else {
            for (b, index, w) in [(b0, i, w0), (b1, i + 1, w1)] {
                if w != 0 {
                    buckets[b].push(Run {
                        index: index as u32,
                        pixel,
                        count_or_weights: [w, 0],
                    });
                }
            }
        }
    }
}

/// `ceil(2^32 / d)` for d in 0..=256 (entry 0 unused): `floor(n / d) = (n * RECIPROCAL[d]) >> 32` for
/// every n < 2^16, since the product's error, below n / 2^32, stays under 1 / d.
static RECIPROCAL: [u64; 257] = {
    let mut table = [0u64; 257];
    let mut d = 1;
    while d <= 256 {
        table[d] = (1u64 << 32).div_ceil(d as u64);
        d += 1;
    }
    table
};

/// [`apply_nearest`] for MEAN without a division: nearest-neighbour contributions weigh 256 each, so a
/// voxel's accumulation is 256 k, and PLUS's `(256 value + out * 256 k) / (256 (k + 1))` is
/// `(value + out k) / (k + 1)`, a quotient below 2^16 by a divisor of at most 256.
#[inline]
fn mean_nearest(p: &SplatParams, out: &mut u32, acc: &mut u32, value: u32) {
    if *acc <= 65279 && acc.is_multiple_of(256) {
        let k = *acc / 256;
        *out = ((u64::from(value + *out * k) * RECIPROCAL[k as usize + 1]) >> 32) as u32;
        *acc += 256;
    } else {
        apply_nearest(p, out, acc, value);
    }
}

/// Pastes one frame into one slab's states (see the module docs). `pixels` is the frame pool as bytes.
pub fn paste_frame(
    p: &SplatParams,
    pixels: &[u8],
    rows: &[RowSegments],
    state: &[AtomicU32],
    scratch: &mut PasteScratch,
) {
    let h = p.image[1] as usize;
    if h == 0 || p.image[0] == 0 {
        return;
    }
    let chunk_rows = h.div_ceil(4 * rayon::current_num_threads()).max(8);
    let chunk_count = h.div_ceil(chunk_rows);
    scratch.chunks.resize_with(chunk_count, || ChunkScratch {
        buckets: vec![Vec::new(); BUCKETS],
        voxels: Vec::new(),
    });
    let chunks = &mut scratch.chunks[..chunk_count];
    chunks.par_iter_mut().enumerate().for_each(|(c, chunk)| {
        for b in &mut chunk.buckets {
            b.clear();
        }
        let y_end = ((c + 1) * chunk_rows).min(h);
        for y in c * chunk_rows..y_end {
            map_row(p, pixels, rows, y as i32, &mut chunk.buckets, &mut chunk.voxels);
        }
    });
    let chunks = &*chunks;
    let linear = p.mode[0] == INTERPOLATION_LINEAR;
    let reject_below = p.mode[2];
    let mean = p.mode[1] == COMPOUNDING_MEAN;
    let frame_start = p.image[2] as usize * 4;
    (0..BUCKETS).into_par_iter().for_each(|b| {
        for chunk in chunks {
            for run in &chunk.buckets[b] {
                let i = run.index as usize;
                let first = frame_start + run.pixel as usize;
                if linear {
                    let value = u32::from(pixels[first]);
                    for (voxel, weight) in [i, i + 1].into_iter().zip(run.count_or_weights) {
                        if weight != 0 {
                            let s = state[voxel].load(Ordering::Relaxed);
                            let (mut out, mut acc) = (state_value(s), state_acc(s));
                            apply_linear(p, &mut out, &mut acc, value, u32::from(weight));
                            state[voxel].store(pack_state(out, acc), Ordering::Relaxed);
                        }
                    }
                    continue;
                }
                let s = state[i].load(Ordering::Relaxed);
                let (mut out, mut acc) = (state_value(s), state_acc(s));
                let run_pixels = &pixels[first..first + usize::from(run.count_or_weights[0])];
                if mean {
                    for &value in run_pixels {
                        let value = u32::from(value);
                        if value >= reject_below {
                            mean_nearest(p, &mut out, &mut acc, value);
                        }
                    }
                } else {
                    for &value in run_pixels {
                        let value = u32::from(value);
                        if value >= reject_below {
                            apply_nearest(p, &mut out, &mut acc, value);
                        }
                    }
                }
                state[i].store(pack_state(out, acc), Ordering::Relaxed);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::SplatParams;

    /// Every (running mean, count, value) a nearest-neighbour MEAN voxel can hold gives PLUS's quotient.
    #[test]
    fn division_free_mean_equals_plus_division() {
        let p = SplatParams {
            mode: [0, COMPOUNDING_MEAN, 0, 0],
            ..SplatParams::default()
        };
        let mut mismatches = 0u32;
        for k in 0..=255u32 {
            for start in 0..=255u32 {
                for value in 0..=255u32 {
                    let (mut out, mut acc) = (start, k * 256);
                    let (mut expected_out, mut expected_acc) = (start, k * 256);
                    mean_nearest(&p, &mut out, &mut acc, value);
                    apply_nearest(&p, &mut expected_out, &mut expected_acc, value);
                    mismatches += u32::from(out != expected_out || acc != expected_acc);
                }
            }
        }
        assert_eq!(mismatches, 0, "grey levels differing from PLUS's division");
    }
}
