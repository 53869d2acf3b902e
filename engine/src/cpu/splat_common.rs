//! Mirror of `shaders/splat_common.wgsl`: where a pixel lands and with which weights, in PLUS's
//! fixed-point arithmetic (the functions keep the shader's names and shape).

use crate::compound::mask::RowSegments;
use crate::layout::{FIXED_ONE, SplatParams};

/// Interpolation codes of `SplatParams::mode[0]`.
pub const INTERPOLATION_LINEAR: u32 = 1;
/// Compounding codes of `SplatParams::mode[1]`.
pub const COMPOUNDING_MEAN: u32 = 0;
/// MAXIMUM.
pub const COMPOUNDING_MAX: u32 = 1;
/// PLUS's trilinear MAXIMUM/LATEST only use corners with a weight of at least 1/8.
pub const MIN_COMPOUND_WEIGHT: i32 = FIXED_ONE / 8;

/// The fixed-point volume position of pixel (x, y).
#[inline]
pub fn pixel_position(p: &SplatParams, x: i32, y: i32) -> [i32; 3] {
    let mut out = [0i32; 3];
    for (axis, o) in out.iter_mut().enumerate() {
        *o = p.volume_from_image_t[axis]
            .wrapping_add(y.wrapping_mul(p.volume_from_image_y[axis]))
            .wrapping_add(x.wrapping_mul(p.volume_from_image_x[axis]));
    }
    out
}

/// Nearest voxel of a position if it is inside the volume (PLUS's `fixed::round`).
#[inline]
pub fn nearest_voxel(p: &SplatParams, pos: [i32; 3]) -> Option<[i32; 3]> {
    let v = [
        (pos[0] + FIXED_ONE / 2) >> 14,
        (pos[1] + FIXED_ONE / 2) >> 14,
        (pos[2] + FIXED_ONE / 2) >> 14,
    ];
    let inside = (0..3).all(|a| v[a] >= 0 && v[a] < p.dims[a] as i32);
    inside.then_some(v)
}

/// The lower corner and fractions of the trilinear cell of a position if all 8 corners are inside
/// (PLUS's bounds test: floor >= 0 and ceil <= last index).
#[inline]
pub fn linear_cell(p: &SplatParams, pos: [i32; 3]) -> Option<([i32; 3], [i32; 3])> {
    let base = [pos[0] >> 14, pos[1] >> 14, pos[2] >> 14];
    let frac = [
        pos[0] & (FIXED_ONE - 1),
        pos[1] & (FIXED_ONE - 1),
        pos[2] & (FIXED_ONE - 1),
    ];
    let inside = (0..3).all(|a| base[a] >= 0 && base[a] + i32::from(frac[a] != 0) < p.dims[a] as i32);
    inside.then_some((base, frac))
}

/// PLUS's `fixed * fixed` (`fast_multiply`).
#[inline]
pub fn fixed_mul(a: i32, b: i32) -> i32 {
    (a * b + FIXED_ONE / 2) >> 14
}

/// The 8 trilinear weights in PLUS's corner order: bit 2 = x side, bit 1 = y side, bit 0 = z side.
#[inline]
pub fn corner_weights(frac: [i32; 3]) -> [i32; 8] {
    let [fx, fy, fz] = frac;
    let (rx, ry, rz) = (FIXED_ONE - fx, FIXED_ONE - fy, FIXED_ONE - fz);
    let ryrz = fixed_mul(ry, rz);
    let ryfz = fixed_mul(ry, fz);
    let fyrz = fixed_mul(fy, rz);
    let fyfz = fixed_mul(fy, fz);
    [
        fixed_mul(rx, ryrz),
        fixed_mul(rx, ryfz),
        fixed_mul(rx, fyrz),
        fixed_mul(rx, fyfz),
        fixed_mul(fx, ryrz),
        fixed_mul(fx, ryfz),
        fixed_mul(fx, fyrz),
        fixed_mul(fx, fyfz),
    ]
}

/// The voxel of corner `j` of a cell.
#[inline]
pub fn corner_voxel(base: [i32; 3], j: usize) -> [i32; 3] {
    [
        base[0] + ((j >> 2) & 1) as i32,
        base[1] + ((j >> 1) & 1) as i32,
        base[2] + (j & 1) as i32,
    ]
}

/// Whether a corner weight takes part: every non-zero weight for MEAN, at least 1/8 otherwise.
#[inline]
pub fn corner_used(p: &SplatParams, weight: i32) -> bool {
    if p.mode[1] == COMPOUNDING_MEAN {
        weight != 0
    } else {
        weight >= MIN_COMPOUND_WEIGHT
    }
}

/// Slab-local index of a voxel, or `None` outside this slab.
#[inline]
pub fn slab_index(p: &SplatParams, v: [i32; 3]) -> Option<usize> {
    let z = v[2] as u32;
    (z >= p.slab[0] && z < p.slab[1]).then(|| {
        ((z - p.slab[0]) as usize * p.dims[1] as usize + v[1] as usize) * p.dims[0] as usize + v[0] as usize
    })
}

/// Pixel value at (x, y) of the frame stored from word `p.image[2]` of the pool.
#[inline]
pub fn pixel_value(p: &SplatParams, pool: &[u32], x: i32, y: i32) -> u32 {
    let index = p.image[2] as usize * 4 + y as usize * p.image[0] as usize + x as usize;
    (pool[index / 4] >> ((index % 4) * 8)) & 0xFF
}

/// Row `y` of the frame's row table.
#[inline]
pub fn row_segments(p: &SplatParams, rows: &[RowSegments], y: i32) -> RowSegments {
    rows[p.image[3] as usize + y as usize]
}

/// `floor(a / b)` for `b > 0` (Rust's and WGSL's `/` truncate toward zero).
#[inline]
pub fn floor_div(a: i32, b: i32) -> i32 {
    let q = a / b;
    if a % b != 0 && a < 0 { q - 1 } else { q }
}

/// `ceil(a / b)` for `b > 0`.
#[inline]
pub fn ceil_div(a: i32, b: i32) -> i32 {
    let q = a / b;
    if a % b != 0 && a > 0 { q + 1 } else { q }
}

/// "Every column" for [`column_range`] (columns are far below 2^30).
pub const ALL_COLUMNS: [i32; 2] = [-(1 << 30), 1 << 30];

/// The columns x of a row whose position `c + x * step` on one axis lies in `[lo, hi]`, as
/// `[first, last]` (first > last when there are none). Positions stay within 2^29 (`params.rs`), so no
/// difference overflows.
#[inline]
pub fn column_range(c: i32, step: i32, lo: i32, hi: i32) -> [i32; 2] {
    match step.signum() {
        1 => [ceil_div(lo - c, step), floor_div(hi - c, step)],
        -1 => [ceil_div(c - hi, -step), floor_div(c - lo, -step)],
        _ if c >= lo && c <= hi => ALL_COLUMNS,
        _ => [1, 0],
    }
}

/// The columns of row `y` whose pixels can reach voxel `v`: for nearest, those rounding to `v`; for
/// linear, those whose cell has `v` as a corner (base in `[v - 1, v]` on every axis).
#[inline]
pub fn voxel_columns(p: &SplatParams, v: [i32; 3], y: i32) -> [i32; 2] {
    let mut range = ALL_COLUMNS;
    for (a, &va) in v.iter().enumerate() {
        let c = p.volume_from_image_t[a].wrapping_add(y.wrapping_mul(p.volume_from_image_y[a]));
        let (lo, hi) = if p.mode[0] == INTERPOLATION_LINEAR {
            ((va - 1) * FIXED_ONE, va * FIXED_ONE + (FIXED_ONE - 1))
        } else {
            (
                va * FIXED_ONE - FIXED_ONE / 2,
                va * FIXED_ONE + (FIXED_ONE / 2 - 1),
            )
        };
        let r = column_range(c, p.volume_from_image_x[a], lo, hi);
        range = [range[0].max(r[0]), range[1].min(r[1])];
    }
    range
}

/// PLUS's `(num / a)` in `fixed`, rounded to the nearest grey level: `fixed::divide` rounds the
/// quotient half-to-even to 2^-14, then `Round` rounds that half up. Exact in u32.
#[inline]
pub fn fixed_divide_round(num: u32, a: u32) -> u32 {
    let q0 = num / a;
    let r0 = num % a;
    let r1 = r0 << 7;
    let q1 = r1 / a;
    let r2 = (r1 % a) << 7;
    let q2 = r2 / a;
    let rem = r2 % a;
    let mut fixed = (q0 << 14) | (q1 << 7) | q2;
    if 2 * rem > a || (2 * rem == a && (fixed & 1) == 1) {
        fixed += 1;
    }
    (fixed + 8192) >> 14
}

/// One nearest-neighbour contribution (PLUS `vtkFreehand2OptimizedNNHelper`), on (value, acc).
#[inline]
pub fn apply_nearest(p: &SplatParams, out: &mut u32, acc: &mut u32, value: u32) {
    match p.mode[1] {
        COMPOUNDING_MEAN => {
            if *acc <= 65279 {
                let new_acc = *acc + 256;
                *out = (value * 256 + *out * *acc) / new_acc;
                *acc = new_acc;
            } else {
                // PLUS's overflow path: recursive filter with weights 1/256 and 255/256 (exact in f64).
                *out = (value + 255 * *out) >> 8;
            }
        }
        COMPOUNDING_MAX => {
            if value > *out {
                *out = value;
            }
            *acc = if p.mode[3] & 1 == 1 {
                (*acc + 256).min(65535)
            } else {
                256
            };
        }
        _ => {
            *out = value;
            *acc = if p.mode[3] & 1 == 1 {
                (*acc + 256).min(65535)
            } else {
                256
            };
        }
    }
}

/// One trilinear contribution with fixed-point weight `w` (PLUS `vtkTrilinearInterpolation`, F = fixed).
#[inline]
pub fn apply_linear(p: &SplatParams, out: &mut u32, acc: &mut u32, value: u32, w: u32) {
    match p.mode[1] {
        COMPOUNDING_MEAN => {
            let r = *acc * 64; // fixed(acc / 256)
            let a = w + r;
            let num = w * value + r * *out;
            *out = fixed_divide_round(num, a);
            let scaled = a * 256;
            *acc = if scaled < (65535 << 14) {
                (scaled + 8192) >> 14
            } else {
                65535
            };
        }
        COMPOUNDING_MAX => {
            if value > *out {
                *out = value;
                *acc = (w * 256 + 8192) >> 14;
            }
        }
        _ => {
            *out = value;
            *acc = (w * 256 + 8192) >> 14;
        }
    }
}

/// The sorted paste's end-of-list mark in `lists` (`NO_VOXEL`).
pub const NO_VOXEL: u32 = u32::MAX;
/// Index of the touched-voxel counter in the sorted paste's header (after the dispatch size x, y, z).
pub const HEADER_TOUCHED: usize = 3;

/// A pixel's trilinear contribution `k` (0..8, PLUS's corner order) from its cell: the slab-local voxel
/// (`None` when the corner is unused or outside this slab) and the fixed-point weight.
#[inline]
pub fn linear_target(p: &SplatParams, base: [i32; 3], frac: [i32; 3], k: usize) -> Option<(usize, i32)> {
    let j = 7 - k;
    let w = corner_weights(frac)[j];
    if !corner_used(p, w) {
        return None;
    }
    slab_index(p, corner_voxel(base, j)).map(|i| (i, w))
}

/// A pixel's nearest-neighbour voxel, slab-local (`None` outside the volume or this slab).
#[inline]
pub fn nearest_target(p: &SplatParams, pos: [i32; 3]) -> Option<usize> {
    nearest_voxel(p, pos).and_then(|v| slab_index(p, v))
}

/// Columns per invocation of `sort_count` and `sort_scatter`: neighbouring pixels mostly reach the
/// same nearest voxel, so a run of them costs one atomic instead of one each (on a software adapter,
/// atomics on shared voxels were most of those passes).
pub const RUN_PIXELS: u32 = 16;

/// Invocation `id`'s columns `[first, end)` of row `y`, as `[first, end, y]`, in a grid flattened
/// over the rows' runs; empty past the frame.
#[inline]
pub fn run_columns(p: &SplatParams, id: u32) -> [i32; 3] {
    let width = p.image[0] as i32;
    let runs = p.image[0].div_ceil(RUN_PIXELS);
    if runs == 0 || id / runs >= p.image[1] {
        return [0, 0, 0];
    }
    let first = (id % runs * RUN_PIXELS) as i32;
    [first, (first + RUN_PIXELS as i32).min(width), (id / runs) as i32]
}

/// The position one column to the right of `pos` (what `pixel_position` gives for `x + 1`: integer
/// sums, so stepping is exact).
#[inline]
pub fn step_column(p: &SplatParams, pos: [i32; 3]) -> [i32; 3] {
    [0, 1, 2].map(|a| pos[a].wrapping_add(p.volume_from_image_x[a]))
}

/// How many of the row's segments hold column `x` (PLUS's optimised paster pastes a pixel both hold
/// twice).
#[inline]
pub fn segment_hits(row: &RowSegments, x: i32) -> u32 {
    u32::from(x >= row[0] && x <= row[1]) + u32::from(x >= row[2] && x <= row[3])
}

/// A contribution's place in PLUS's paste order: rows, segment `a` before `b`, columns, corners.
#[inline]
pub fn paste_order(p: &SplatParams, x: i32, y: i32, seg: u32, k: u32) -> u32 {
    ((y as u32 * 2 + seg) * p.image[0] + x as u32) * 8 + k
}
