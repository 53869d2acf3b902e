// compound_vnn: backward (gather) compounding. Every voxel of the frame's box projects onto the frame
// plane; if the plane is nearer than any earlier frame's (distances stored inverted, 0 = none) and
// within the maximum distance, and the projection is a pasted pixel, the voxel takes that pixel.
// CPU mirror: engine/src/cpu/compound_vnn.rs.

struct VnnParams {
    image_from_volume_u: vec4<i32>,
    image_from_volume_v: vec4<i32>,
    image_from_volume_w: vec4<i32>,
    dims: vec4<u32>,
    slab: vec4<u32>,
    box_min: vec4<u32>,
    box_size: vec4<u32>,
    image: vec4<u32>,
    mode: vec4<u32>,
}

@group(0) @binding(0) var<uniform> params: VnnParams;
@group(0) @binding(1) var<storage, read> pool: array<u32>;
@group(0) @binding(2) var<storage, read> rows: array<vec4<i32>>;
@group(0) @binding(3) var<storage, read_write> distance: array<u32>;
@group(0) @binding(4) var<storage, read_write> state: array<u32>;

fn row_dot(row: vec4<i32>, p: vec3<i32>) -> i32 {
    return row.w + row.x * p.x + row.y * p.y + row.z * p.z;
}

@compute @workgroup_size(4, 4, 4)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if any(gid >= params.box_size.xyz) {
        return;
    }
    let q = params.box_min.xyz + gid;
    if q.z < params.slab.x || q.z >= params.slab.y {
        return;
    }
    let p = vec3<i32>(q);
    let d = u32(abs(row_dot(params.image_from_volume_w, p)));
    if d > params.mode.x {
        return;
    }
    let column = (row_dot(params.image_from_volume_u, p) + 2048) >> 12u;
    let row = (row_dot(params.image_from_volume_v, p) + 2048) >> 12u;
    if column < 0 || row < 0 || column >= i32(params.image.x) || row >= i32(params.image.y) {
        return;
    }
    let segs = rows[params.image.w + u32(row)];
    if !((column >= segs.x && column <= segs.y) || (column >= segs.z && column <= segs.w)) {
        return;
    }
    let index = params.image.z * 4u + u32(row) * params.image.x + u32(column);
    let value = (pool[index / 4u] >> ((index % 4u) * 8u)) & 0xFFu;
    if value < params.mode.y {
        return;
    }
    let i = ((q.z - params.slab.x) * params.dims.y + q.y) * params.dims.x + q.x;
    if ~d > distance[i] {
        distance[i] = ~d;
        state[i] = (value << 16u) | 256u;
    }
}
