// mark_bricks: per voxel of a slab, marks its 8x8x8 brick of the volume when the voxel is known
// (accumulation non-zero), so that fill_holes can leave at once the holes that no hole-filling element
// could reach. The bricks are cleared before the first slab. No CPU mirror: the CPU backend computes the
// exact dilated mask of the known voxels instead (engine/src/cpu/fill_plus.rs, near_known); the GPU's
// filled volume is checked against the hole-filling mirror, which searches every hole.
// `params` (FillParams, binding 0) is fill_common.wgsl's, prepended to this file.

@group(0) @binding(4) var<storage, read> states: array<u32>;
@group(0) @binding(7) var<storage, read_write> bricks: array<atomic<u32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let local = gid.x + gid.y * groups.x * 64u;
    let plane = params.dims.x * params.dims.y;
    if local >= (params.slab.y - params.slab.x) * plane || (states[local] & 0xFFFFu) == 0u {
        return;
    }
    let p = vec3<u32>(local % params.dims.x, (local % plane) / params.dims.x, local / plane + params.slab.x);
    let grid = (params.dims.xyz + vec3<u32>(7u)) >> vec3<u32>(3u);
    let b = p >> vec3<u32>(3u);
    let index = (b.z * grid.y + b.y) * grid.x + b.x;
    if atomicLoad(&bricks[index]) == 0u {
        atomicStore(&bricks[index], 1u);
    }
}
