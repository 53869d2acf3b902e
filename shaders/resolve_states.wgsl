// resolve_states: voxel states -> grey values when there is no hole filling, one invocation per output
// word (4 voxels): a hole stays 0. fill_holes gives the same words, but a software adapter runs the
// masked-off hole-filling code of every invocation, so without elements this kernel takes its place.
// CPU mirror: engine/src/cpu/resolve_states.rs.
// `params` (FillParams, binding 0) is fill_common.wgsl's, prepended to this file.

@group(0) @binding(4) var<storage, read> states: array<u32>;
@group(0) @binding(6) var<storage, read_write> out_words: array<u32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let word = gid.x + gid.y * groups.x * 64u;
    if word >= params.counts.y {
        return;
    }
    let slab_voxels = (params.slab.y - params.slab.x) * params.dims.x * params.dims.y;
    var packed = 0u;
    for (var lane = 0u; lane < 4u; lane++) {
        let local = word * 4u + lane;
        if local >= slab_voxels {
            break;
        }
        let s = states[local];
        if (s & 0xFFFFu) != 0u {
            packed |= ((s >> 16u) & 0xFFu) << (8u * lane);
        }
    }
    out_words[word] = packed;
}
