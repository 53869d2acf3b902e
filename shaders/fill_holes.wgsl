// fill_holes: voxel states -> grey values, filling voxels no pixel reached (accumulation 0) with PLUS's
// hole-filling elements, tried in order; reads only unfilled states, so voxels are independent. One
// invocation writes one output word (4 voxels). A hole with no known voxel in any brick within the
// elements' reach (params.counts.z) stays 0 at once: every element would fail there, so the result is
// the same, without searching the empty space around a sparse sweep.
// CPU mirror: engine/src/cpu/fill_holes.rs (which searches every hole: the GPU's skip is checked
// against it).
// `params` (FillParams, binding 0) is fill_common.wgsl's, prepended to this file.

@group(0) @binding(1) var<storage, read> elements: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> weights: array<u32>;
@group(0) @binding(3) var<storage, read> prev_states: array<u32>;
@group(0) @binding(4) var<storage, read> states: array<u32>;
@group(0) @binding(5) var<storage, read> next_states: array<u32>;
@group(0) @binding(6) var<storage, read_write> out_words: array<u32>;
// Per 8x8x8 brick of the volume, non-zero where mark_bricks found a known voxel.
@group(0) @binding(7) var<storage, read_write> bricks: array<u32>;

const STICKS = array<vec3<i32>, 13>(
    vec3<i32>(1, 0, 0), vec3<i32>(0, 1, 0), vec3<i32>(0, 0, 1),
    vec3<i32>(1, 1, 0), vec3<i32>(1, 0, 1), vec3<i32>(0, 1, 1),
    vec3<i32>(1, -1, 0), vec3<i32>(1, 0, -1), vec3<i32>(0, 1, -1),
    vec3<i32>(1, 1, 1), vec3<i32>(-1, 1, 1), vec3<i32>(1, -1, 1), vec3<i32>(-1, -1, 1),
);

// State of a voxel; .y = 0 outside the volume.
fn get_state(p: vec3<i32>) -> vec2<u32> {
    if any(p < vec3<i32>(0)) || any(p >= vec3<i32>(params.dims.xyz)) {
        return vec2<u32>(0u, 0u);
    }
    let k = u32(p.z);
    let plane = params.dims.x * params.dims.y;
    let within = u32(p.y) * params.dims.x + u32(p.x);
    if k < params.slab.x {
        return vec2<u32>(prev_states[(k - params.slab.z) * plane + within], 1u);
    }
    if k < params.slab.y {
        return vec2<u32>(states[(k - params.slab.x) * plane + within], 1u);
    }
    return vec2<u32>(next_states[(k - params.slab.y) * plane + within], 1u);
}

fn acc_of(s: u32) -> u32 {
    return s & 0xFFFFu;
}

fn value_of(s: u32) -> u32 {
    return (s >> 16u) & 0xFFu;
}

// u64 as (lo, hi).
fn add64(a: vec2<u32>, b: vec2<u32>) -> vec2<u32> {
    let lo = a.x + b.x;
    return vec2<u32>(lo, a.y + b.y + select(0u, 1u, lo < a.x));
}

fn mul32(a: u32, b: u32) -> vec2<u32> {
    let al = a & 0xFFFFu;
    let ah = a >> 16u;
    let bl = b & 0xFFFFu;
    let bh = b >> 16u;
    let ll = al * bl;
    let lh = al * bh;
    let hl = ah * bl;
    let hh = ah * bh;
    let mid = lh + hl;
    let mid_carry = select(0u, 1u, mid < lh);
    let lo = ll + (mid << 16u);
    let lo_carry = select(0u, 1u, lo < ll);
    return vec2<u32>(lo, hh + (mid >> 16u) + (mid_carry << 16u) + lo_carry);
}

fn le64(a: vec2<u32>, b: vec2<u32>) -> bool {
    return a.y < b.y || (a.y == b.y && a.x <= b.x);
}

fn mul64_small(a: vec2<u32>, s: u32) -> vec2<u32> {
    return add64(mul32(a.x, s), vec2<u32>(0u, a.y * s));
}

// floor(num / den) for a quotient below 256.
fn divide_small(num: vec2<u32>, den: vec2<u32>) -> u32 {
    var q = 0u;
    for (var b = 7; b >= 0; b--) {
        let c = q | (1u << u32(b));
        if le64(mul64_small(den, c), num) {
            q = c;
        }
    }
    return q;
}

// Result in .x, success in .y.
fn fill_stick(e: vec4<u32>, p: vec3<i32>) -> vec2<u32> {
    let limit = i32(e.x);
    var key: array<u32, 13>;
    var val: array<u32, 13>;
    for (var n = 0; n < 13; n++) {
        key[n] = 0u;
        val[n] = 0u;
        let d = STICKS[n];
        var f = 0;
        var fv = 0u;
        for (var step = 1; step < limit; step++) {
            let s = get_state(p + d * step);
            if s.y == 0u {
                break;
            }
            if acc_of(s.x) != 0u {
                f = step;
                fv = value_of(s.x);
                break;
            }
        }
        if f == 0 {
            continue;
        }
        var r = 0;
        var rv = 0u;
        for (var step = 1; step + f < limit; step++) {
            let s = get_state(p - d * step);
            if s.y == 0u {
                break;
            }
            if acc_of(s.x) != 0u {
                r = step;
                rv = value_of(s.x);
                break;
            }
        }
        if r == 0 {
            continue;
        }
        let total = u32(f + r + 1);
        let norm2 = u32(dot(d, d));
        val[n] = (rv * u32(f) + fv * u32(r + 1)) / total;
        key[n] = total * total * norm2;
    }
    var used = 0u;
    var sum = 0u;
    var sum_w = 0u;
    loop {
        if used >= e.y {
            break;
        }
        var best = 0xFFFFFFFFu;
        for (var n = 0; n < 13; n++) {
            if key[n] != 0u {
                best = min(best, key[n]);
            }
        }
        if best == 0xFFFFFFFFu {
            break;
        }
        let w = weights[e.w + best];
        for (var n = 0; n < 13; n++) {
            if key[n] == best {
                sum += val[n] * w;
                sum_w += w;
                used += 1u;
                key[n] = 0u;
            }
        }
    }
    if sum_w == 0u {
        return vec2<u32>(0u, 0u);
    }
    return vec2<u32>(sum / sum_w, 1u);
}

fn fill_kernel(e: vec4<u32>, kind: u32, p: vec3<i32>) -> vec2<u32> {
    let size = i32(e.x);
    let half = (size - 1) / 2;
    if kind == 1u {
        for (var range = 1; range <= half; range++) {
            var sum = 0u;
            var known = 0u;
            for (var z = -range; z <= range; z++) {
                for (var y = -range; y <= range; y++) {
                    for (var x = -range; x <= range; x++) {
                        let s = get_state(p + vec3<i32>(x, y, z));
                        if s.y == 1u && acc_of(s.x) != 0u {
                            sum += value_of(s.x);
                            known += 1u;
                        }
                    }
                }
            }
            if known > 0u {
                if known >= e.y {
                    return vec2<u32>(sum / known, 1u);
                }
                return vec2<u32>(0u, 0u);
            }
        }
        return vec2<u32>(0u, 0u);
    }
    var sum = vec2<u32>(0u, 0u);
    var sum_w = vec2<u32>(0u, 0u);
    var known = 0u;
    for (var z = -half; z <= half; z++) {
        for (var y = -half; y <= half; y++) {
            for (var x = -half; x <= half; x++) {
                let s = get_state(p + vec3<i32>(x, y, z));
                if s.y == 0u {
                    continue;
                }
                let acc = acc_of(s.x);
                if acc == 0u {
                    continue;
                }
                let index = u32(((z + half) * size + (y + half)) * size + (x + half));
                var w = vec2<u32>(weights[e.w + index], 0u);
                if kind == 3u {
                    w = mul32(w.x, acc);
                }
                sum = add64(sum, mul64_small(w, value_of(s.x)));
                sum_w = add64(sum_w, w);
                known += 1u;
            }
        }
    }
    if (sum_w.x == 0u && sum_w.y == 0u) || known < e.y {
        return vec2<u32>(0u, 0u);
    }
    return vec2<u32>(divide_small(sum, sum_w), 1u);
}

// Whether a known voxel may lie within `reach` of p (Chebyshev distance): some brick overlapping the
// cube around p holds one. Conservative: a cube over more than MAX_BRICKS_CHECKED bricks counts as
// near.
const BRICK_SHIFT: u32 = 3u;
const MAX_BRICKS_CHECKED: i32 = 125;

fn maybe_near_known(p: vec3<i32>, reach: i32) -> bool {
    let last = vec3<i32>(params.dims.xyz) - vec3<i32>(1);
    let lo = max(p - vec3<i32>(reach), vec3<i32>(0)) >> vec3<u32>(BRICK_SHIFT);
    let hi = min(p + vec3<i32>(reach), last) >> vec3<u32>(BRICK_SHIFT);
    let span = hi - lo + vec3<i32>(1);
    if span.x * span.y * span.z > MAX_BRICKS_CHECKED {
        return true;
    }
    let grid = (vec3<i32>(params.dims.xyz) + vec3<i32>(7)) >> vec3<u32>(BRICK_SHIFT);
    for (var z = lo.z; z <= hi.z; z++) {
        for (var y = lo.y; y <= hi.y; y++) {
            for (var x = lo.x; x <= hi.x; x++) {
                if bricks[u32((z * grid.y + y) * grid.x + x)] != 0u {
                    return true;
                }
            }
        }
    }
    return false;
}

fn fill_voxel(p: vec3<i32>) -> u32 {
    let s = get_state(p);
    if acc_of(s.x) != 0u {
        return value_of(s.x);
    }
    if params.counts.x == 0u || !maybe_near_known(p, i32(params.counts.z)) {
        return 0u;
    }
    for (var n = 0u; n < params.counts.x; n++) {
        let e = elements[n];
        var r: vec2<u32>;
        if e.x == 0u {
            r = fill_stick(e.yzww, p);
        } else {
            r = fill_kernel(e.yzww, e.x, p);
        }
        if r.y == 1u {
            return r.x;
        }
    }
    return 0u;
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let word = gid.x + gid.y * groups.x * 64u;
    if word >= params.counts.y {
        return;
    }
    let plane = params.dims.x * params.dims.y;
    let slab_voxels = (params.slab.y - params.slab.x) * plane;
    var packed = 0u;
    for (var lane = 0u; lane < 4u; lane++) {
        let local = word * 4u + lane;
        if local >= slab_voxels {
            break;
        }
        let p = vec3<i32>(i32(local % params.dims.x), i32((local % plane) / params.dims.x), i32(local / plane + params.slab.x));
        packed |= fill_voxel(p) << (8u * lane);
    }
    out_words[word] = packed;
}
