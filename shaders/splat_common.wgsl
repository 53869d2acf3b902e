// Shared by compound_elect.wgsl and compound_splat.wgsl (prepended by the marus-shaders crate).
// CPU mirror: engine/src/cpu/splat_common.rs. PLUS's fixed point: 2^14 per voxel.

struct SplatParams {
    volume_from_image_x: vec4<i32>,
    volume_from_image_y: vec4<i32>,
    volume_from_image_t: vec4<i32>,
    dims: vec4<u32>,
    slab: vec4<u32>,
    image: vec4<u32>,
    window: vec4<u32>,
    mode: vec4<u32>,
}

@group(0) @binding(0) var<uniform> params: SplatParams;
@group(0) @binding(1) var<storage, read> pool: array<u32>;
@group(0) @binding(2) var<storage, read> rows: array<vec4<i32>>;

const FIXED_ONE: i32 = 16384;
const MIN_COMPOUND_WEIGHT: i32 = 2048;

fn pixel_position(x: i32, y: i32) -> vec3<i32> {
    return params.volume_from_image_t.xyz + y * params.volume_from_image_y.xyz + x * params.volume_from_image_x.xyz;
}

// Nearest voxel (xyz) and w = 1 when inside the volume.
fn nearest_voxel(pos: vec3<i32>) -> vec4<i32> {
    let v = (pos + vec3<i32>(FIXED_ONE / 2)) >> vec3<u32>(14u);
    let d = vec3<i32>(params.dims.xyz);
    let inside = all(v >= vec3<i32>(0)) && all(v < d);
    return vec4<i32>(v, select(0, 1, inside));
}

fn cell_base(pos: vec3<i32>) -> vec3<i32> {
    return pos >> vec3<u32>(14u);
}

fn cell_frac(pos: vec3<i32>) -> vec3<i32> {
    return pos & vec3<i32>(FIXED_ONE - 1);
}

fn cell_inside(base: vec3<i32>, frac: vec3<i32>) -> bool {
    let d = vec3<i32>(params.dims.xyz);
    let upper = base + select(vec3<i32>(0), vec3<i32>(1), frac != vec3<i32>(0));
    return all(base >= vec3<i32>(0)) && all(upper < d);
}

fn fixed_mul(a: i32, b: i32) -> i32 {
    return (a * b + FIXED_ONE / 2) >> 14u;
}

fn corner_weight(frac: vec3<i32>, j: u32) -> i32 {
    let r = vec3<i32>(FIXED_ONE) - frac;
    let wy = select(r.y, frac.y, ((j >> 1u) & 1u) == 1u);
    let wz = select(r.z, frac.z, (j & 1u) == 1u);
    let wx = select(r.x, frac.x, ((j >> 2u) & 1u) == 1u);
    return fixed_mul(wx, fixed_mul(wy, wz));
}

fn corner_voxel(base: vec3<i32>, j: u32) -> vec3<i32> {
    return base + vec3<i32>(i32((j >> 2u) & 1u), i32((j >> 1u) & 1u), i32(j & 1u));
}

fn corner_used(weight: i32) -> bool {
    if params.mode.y == 0u {
        return weight != 0;
    }
    return weight >= MIN_COMPOUND_WEIGHT;
}

// Slab-local index, or -1 outside this slab.
fn slab_index(v: vec3<i32>) -> i32 {
    let z = u32(v.z);
    if z < params.slab.x || z >= params.slab.y {
        return -1;
    }
    return i32(((z - params.slab.x) * params.dims.y + u32(v.y)) * params.dims.x + u32(v.x));
}

fn pixel_value(x: i32, y: i32) -> u32 {
    let index = params.image.z * 4u + u32(y) * params.image.x + u32(x);
    return (pool[index / 4u] >> ((index % 4u) * 8u)) & 0xFFu;
}

fn row_segments(y: i32) -> vec4<i32> {
    return rows[params.image.w + u32(y)];
}

// floor(a / b) and ceil(a / b) for b > 0 (WGSL's integer division truncates toward zero).
fn floor_div(a: i32, b: i32) -> i32 {
    let q = a / b;
    return select(q, q - 1, a % b != 0 && a < 0);
}

fn ceil_div(a: i32, b: i32) -> i32 {
    let q = a / b;
    return select(q, q + 1, a % b != 0 && a > 0);
}

// The columns x of a row whose position c + x * step on one axis lies in [lo, hi], as (first, last);
// first > last when there are none. Positions stay within 2^29 (params.rs), so no difference overflows.
fn column_range(c: i32, step: i32, lo: i32, hi: i32) -> vec2<i32> {
    if step > 0 {
        return vec2<i32>(ceil_div(lo - c, step), floor_div(hi - c, step));
    }
    if step < 0 {
        return vec2<i32>(ceil_div(c - hi, -step), floor_div(c - lo, -step));
    }
    return select(vec2<i32>(1, 0), vec2<i32>(-1073741824, 1073741824), c >= lo && c <= hi);
}

// The columns of row y whose pixels can reach voxel v: for nearest, those rounding to v; for linear,
// those whose cell has v as a corner (base in [v - 1, v] on every axis).
fn voxel_columns(v: vec3<i32>, y: i32) -> vec2<i32> {
    let c = params.volume_from_image_t.xyz + y * params.volume_from_image_y.xyz;
    var lo = v * FIXED_ONE - vec3<i32>(FIXED_ONE / 2);
    var hi = v * FIXED_ONE + vec3<i32>(FIXED_ONE / 2 - 1);
    if params.mode.x == 1u {
        lo = (v - vec3<i32>(1)) * FIXED_ONE;
        hi = v * FIXED_ONE + vec3<i32>(FIXED_ONE - 1);
    }
    var range = vec2<i32>(-1073741824, 1073741824);
    for (var a = 0; a < 3; a++) {
        let r = column_range(c[a], params.volume_from_image_x[a], lo[a], hi[a]);
        range = vec2<i32>(max(range.x, r.x), min(range.y, r.y));
    }
    return range;
}

fn row_contains(row: vec4<i32>, x: i32) -> bool {
    return (x >= row.x && x <= row.y) || (x >= row.z && x <= row.w);
}

fn fixed_divide_round(num: u32, a: u32) -> u32 {
    let q0 = num / a;
    let r0 = num % a;
    let r1 = r0 << 7u;
    let q1 = r1 / a;
    let r2 = (r1 % a) << 7u;
    let q2 = r2 / a;
    let rem = r2 % a;
    var fixed = (q0 << 14u) | (q1 << 7u) | q2;
    if 2u * rem > a || (2u * rem == a && (fixed & 1u) == 1u) {
        fixed += 1u;
    }
    return (fixed + 8192u) >> 14u;
}

// (grey value, accumulation) after one nearest-neighbour contribution.
fn apply_nearest(state: vec2<u32>, value: u32) -> vec2<u32> {
    var out = state.x;
    var acc = state.y;
    if params.mode.y == 0u {
        if acc <= 65279u {
            let new_acc = acc + 256u;
            out = (value * 256u + out * acc) / new_acc;
            acc = new_acc;
        } else {
            out = (value + 255u * out) >> 8u;
        }
    } else {
        if params.mode.y == 1u {
            out = max(out, value);
        } else {
            out = value;
        }
        if (params.mode.w & 1u) == 1u {
            acc = min(acc + 256u, 65535u);
        } else {
            acc = 256u;
        }
    }
    return vec2<u32>(out, acc);
}

// (grey value, accumulation) after one trilinear contribution of fixed-point weight w.
fn apply_linear(state: vec2<u32>, value: u32, w: u32) -> vec2<u32> {
    var out = state.x;
    var acc = state.y;
    if params.mode.y == 0u {
        let r = acc * 64u;
        let a = w + r;
        let num = w * value + r * out;
        out = fixed_divide_round(num, a);
        let scaled = a * 256u;
        acc = select(65535u, (scaled + 8192u) >> 14u, scaled < (65535u << 14u));
    } else if params.mode.y == 1u {
        if value > out {
            out = value;
            acc = (w * 256u + 8192u) >> 14u;
        }
    } else {
        out = value;
        acc = (w * 256u + 8192u) >> 14u;
    }
    return vec2<u32>(out, acc);
}

// The slab-local voxels pixel (x, y) contributes to (count in .count), PLUS's corner order.
struct Targets {
    count: u32,
    index: array<i32, 8>,
}

fn pixel_targets(x: i32, y: i32) -> Targets {
    var t: Targets;
    t.count = 0u;
    if !row_contains(row_segments(y), x) || pixel_value(x, y) < params.mode.z {
        return t;
    }
    let pos = pixel_position(x, y);
    if params.mode.x == 1u {
        let base = cell_base(pos);
        let frac = cell_frac(pos);
        if cell_inside(base, frac) {
            for (var k = 0u; k < 8u; k++) {
                let j = 7u - k;
                if corner_used(corner_weight(frac, j)) {
                    let i = slab_index(corner_voxel(base, j));
                    if i >= 0 {
                        t.index[t.count] = i;
                        t.count += 1u;
                    }
                }
            }
        }
    } else {
        let v = nearest_voxel(pos);
        if v.w == 1 {
            let i = slab_index(v.xyz);
            if i >= 0 {
                t.index[0] = i;
                t.count = 1u;
            }
        }
    }
    return t;
}

// A pixel's trilinear contribution k (0..8, PLUS's corner order) from its cell: the slab-local voxel
// (-1 when the corner is unused or outside this slab) and the fixed-point weight.
fn linear_target(base: vec3<i32>, frac: vec3<i32>, k: u32) -> vec2<i32> {
    let j = 7u - k;
    let w = corner_weight(frac, j);
    if !corner_used(w) {
        return vec2<i32>(-1, 0);
    }
    return vec2<i32>(slab_index(corner_voxel(base, j)), w);
}

// A pixel's nearest-neighbour voxel, slab-local (-1 when outside the volume or this slab).
fn nearest_target(pos: vec3<i32>) -> i32 {
    let v = nearest_voxel(pos);
    if v.w == 0 {
        return -1;
    }
    return slab_index(v.xyz);
}

// The sorted paste (sort_count, sort_scan, sort_scatter, sort_apply) keeps, in bind group 1:
//   lists:  per touched voxel t, lists[2t] = its slab-local index and lists[2t + 1] = the first of its
//           entries; after the last touched voxel, lists[2T + 1] = the number of entries and 64 slots
//           marked NO_VOXEL (the indirect dispatch of sort_apply rounds T up to whole workgroups);
//   entries: per contribution, (paste order, value | weight << 8), grouped by voxel;
//   header: sort_apply's indirect dispatch size (x, y, z) and the touched-voxel counter.
const NO_VOXEL: u32 = 0xFFFFFFFFu;
const HEADER_TOUCHED: u32 = 3u;

// How many of the row's segments hold column x (PLUS's optimised paster pastes a pixel that both hold
// twice).
fn segment_hits(row: vec4<i32>, x: i32) -> u32 {
    return select(0u, 1u, x >= row.x && x <= row.y) + select(0u, 1u, x >= row.z && x <= row.w);
}

// sort_count and sort_scatter give each invocation RUN_PIXELS columns of one row: neighbouring pixels
// mostly reach the same nearest voxel, so a run of them costs one atomic instead of one each (on a
// software adapter, atomics on shared voxels were most of those passes).
const RUN_PIXELS: i32 = 16;

// Invocation id's columns [x, y) of row z, in a grid flattened over the rows' runs; empty past the frame.
fn run_columns(id: u32) -> vec3<i32> {
    let width = i32(params.image.x);
    let runs = u32((width + RUN_PIXELS - 1) / RUN_PIXELS);
    if runs == 0u || id / runs >= params.image.y {
        return vec3<i32>(0, 0, 0);
    }
    let first = i32(id % runs) * RUN_PIXELS;
    return vec3<i32>(first, min(first + RUN_PIXELS, width), i32(id / runs));
}

// A contribution's place in PLUS's paste order: rows, segment a before b, columns, corners.
fn paste_order(x: i32, y: i32, seg: u32, k: u32) -> u32 {
    return ((u32(y) * 2u + seg) * params.image.x + u32(x)) * 8u + k;
}
