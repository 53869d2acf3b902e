// compound_elect: every pasted pixel bids for the voxels it reaches; the first pixel in scan order
// (smallest id, stored inverted under atomicMax so that 0 = nobody) leads each voxel for this frame.
// CPU mirror: engine/src/cpu/compound_elect.rs.

@group(0) @binding(3) var<storage, read_write> leader: array<atomic<u32>>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = i32(gid.x);
    let y = i32(gid.y);
    if gid.x >= params.image.x || gid.y >= params.image.y {
        return;
    }
    let t = pixel_targets(x, y);
    let bid = ~(gid.y * params.image.x + gid.x);
    for (var k = 0u; k < t.count; k++) {
        atomicMax(&leader[t.index[k]], bid);
    }
}
