// sort_count: the first pass of the sorted paste, one invocation per pixel. Every contribution of a
// pasted pixel counts one for its voxel in key (twice where both row segments hold the pixel: PLUS's
// optimised paster pastes it twice), and the first to count a voxel appends it to the frame's touched
// list, so that the following passes cost O(contributions) whatever the pose.
// CPU mirror: engine/src/cpu/sort_count.rs.

@group(0) @binding(3) var<storage, read_write> key: array<atomic<u32>>;
@group(1) @binding(0) var<storage, read_write> lists: array<u32>;
@group(1) @binding(2) var<storage, read_write> header: array<atomic<u32>>;

fn count(i: i32, hits: u32) {
    let before = atomicAdd(&key[i], hits);
    if before == 0u {
        let slot = atomicAdd(&header[HEADER_TOUCHED], 1u);
        lists[2u * slot] = u32(i);
    }
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.image.x || gid.y >= params.image.y {
        return;
    }
    let x = i32(gid.x);
    let y = i32(gid.y);
    let hits = segment_hits(row_segments(y), x);
    if hits == 0u || pixel_value(x, y) < params.mode.z {
        return;
    }
    let pos = pixel_position(x, y);
    if params.mode.x == 1u {
        let base = cell_base(pos);
        let frac = cell_frac(pos);
        if !cell_inside(base, frac) {
            return;
        }
        for (var k = 0u; k < 8u; k++) {
            let t = linear_target(base, frac, k);
            if t.x >= 0 {
                count(t.x, hits);
            }
        }
    } else {
        let i = nearest_target(pos);
        if i >= 0 {
            count(i, hits);
        }
    }
}
