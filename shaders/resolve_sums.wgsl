// resolve_sums: the order-free MEAN's voxel states from its sums, for fill_holes: grey value =
// weighted / weight rounded half up (255 where the sum may have wrapped), accumulation =
// min(weight, 65535) as PLUS keeps it. CPU mirror: engine/src/cpu/resolve_sums.rs.
// `params` (FillParams, binding 0) is fill_common.wgsl's, prepended to this file.

@group(0) @binding(1) var<storage, read> weight: array<u32>;
@group(0) @binding(2) var<storage, read> weighted: array<u32>;
@group(0) @binding(3) var<storage, read_write> state: array<u32>;

// Above this weight (2^32 / 255, i.e. 65 793 full contributions) weight x 255 may exceed u32.
const MAX_EXACT_WEIGHT: u32 = 16843009u;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * 65535u * 64u;
    let voxels = (params.slab.y - params.slab.x) * params.dims.x * params.dims.y;
    if i >= voxels {
        return;
    }
    let w = weight[i];
    if w == 0u {
        state[i] = 0u;
        return;
    }
    var value = 255u;
    if w < MAX_EXACT_WEIGHT {
        let s = weighted[i];
        let q = s / w;
        let r = s % w;
        value = min(select(q, q + 1u, r >= w - r), 255u);
    }
    state[i] = (value << 16u) | min(w, 65535u);
}
