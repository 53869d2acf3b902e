// sort_scatter: the third pass of the sorted paste, one invocation per pixel. Every contribution takes
// the next slot of its voxel's run (key holds the cursor sort_scan left) and writes its place in
// PLUS's paste order with its value and weight. Slots within a run are taken in whatever order the
// invocations run; sort_apply restores the paste order.
// CPU mirror: engine/src/cpu/sort_scatter.rs.

@group(0) @binding(3) var<storage, read_write> key: array<atomic<u32>>;
@group(1) @binding(1) var<storage, read_write> entries: array<u32>;

fn scatter(i: i32, order: u32, data: u32) {
    let slot = atomicAdd(&key[i], 1u);
    entries[2u * slot] = order;
    entries[2u * slot + 1u] = data;
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.image.x || gid.y >= params.image.y {
        return;
    }
    let x = i32(gid.x);
    let y = i32(gid.y);
    let row = row_segments(y);
    let value = pixel_value(x, y);
    if segment_hits(row, x) == 0u || value < params.mode.z {
        return;
    }
    let pos = pixel_position(x, y);
    let base = cell_base(pos);
    let frac = cell_frac(pos);
    let linear = params.mode.x == 1u;
    if linear && !cell_inside(base, frac) {
        return;
    }
    for (var seg = 0u; seg < 2u; seg++) {
        if x < row[2u * seg] || x > row[2u * seg + 1u] {
            continue;
        }
        if linear {
            for (var k = 0u; k < 8u; k++) {
                let t = linear_target(base, frac, k);
                if t.x >= 0 {
                    scatter(t.x, paste_order(x, y, seg, k), value | (u32(t.y) << 8u));
                }
            }
        } else {
            let i = nearest_target(pos);
            if i >= 0 {
                scatter(i, paste_order(x, y, seg, 0u), value);
            }
        }
    }
}
