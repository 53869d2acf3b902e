// sort_scatter: the third pass of the sorted paste, one invocation per run of RUN_PIXELS columns of a
// row. Every contribution takes a slot of its voxel's entries (key holds the cursor sort_scan left) and
// writes its place in PLUS's paste order with its value and weight. For nearest, consecutive pixels
// that reach the same voxel take their slots with one atomic, then are walked again to write them. Slots
// within a voxel's entries are taken in whatever order the invocations run; sort_apply restores the
// paste order.
// CPU mirror: engine/src/cpu/sort_scatter.rs.

@group(0) @binding(3) var<storage, read_write> key: array<atomic<u32>>;
@group(1) @binding(1) var<storage, read_write> entries: array<u32>;

// Trilinear (true) or nearest, set per pipeline (see sort_count).
override LINEAR: bool;

// Writes the n nearest contributions to voxel i from columns [first, end) of row y, segment seg.
fn scatter_run(i: i32, n: u32, first: i32, end: i32, y: i32, seg: u32) {
    var slot = atomicAdd(&key[i], n);
    var pos = pixel_position(first, y);
    for (var x = first; x < end; x++) {
        let value = pixel_value(x, y);
        if value >= params.mode.z && nearest_target(pos) == i {
            entries[2u * slot] = paste_order(x, y, seg, 0u);
            entries[2u * slot + 1u] = value;
            slot++;
        }
        pos += params.volume_from_image_x.xyz;
    }
}

// Nearest: one voxel per pixel, the run's voxel (-1 before the first), first column and size kept in
// registers. Columns [first, end) of row y are all in segment seg.
fn scatter_nearest(first: i32, end: i32, y: i32, seg: u32) {
    var voxel = -1;
    var start = 0;
    var n = 0u;
    var pos = pixel_position(first, y);
    for (var x = first; x < end; x++) {
        let i = nearest_target(pos);
        if i >= 0 && pixel_value(x, y) >= params.mode.z {
            if i != voxel {
                if voxel >= 0 {
                    scatter_run(voxel, n, start, x, y, seg);
                }
                voxel = i;
                start = x;
                n = 0u;
            }
            n++;
        }
        pos += params.volume_from_image_x.xyz;
    }
    if voxel >= 0 {
        scatter_run(voxel, n, start, end, y, seg);
    }
}

// Trilinear: every used corner takes its slot on its own (as in sort_count).
fn scatter_linear(first: i32, end: i32, y: i32, seg: u32) {
    var pos = pixel_position(first, y);
    for (var x = first; x < end; x++) {
        let value = pixel_value(x, y);
        let base = cell_base(pos);
        let frac = cell_frac(pos);
        if value >= params.mode.z && cell_inside(base, frac) {
            for (var k = 0u; k < 8u; k++) {
                let t = linear_target(base, frac, k);
                if t.x >= 0 {
                    let slot = atomicAdd(&key[t.x], 1u);
                    entries[2u * slot] = paste_order(x, y, seg, k);
                    entries[2u * slot + 1u] = value | (u32(t.y) << 8u);
                }
            }
        }
        pos += params.volume_from_image_x.xyz;
    }
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let run = run_columns(gid.x + gid.y * groups.x * 64u);
    let row = row_segments(run.z);
    for (var seg = 0u; seg < 2u; seg++) {
        let first = max(run.x, row[2u * seg]);
        let end = min(run.y, row[2u * seg + 1u] + 1);
        if LINEAR {
            scatter_linear(first, end, run.z, seg);
        } else {
            scatter_nearest(first, end, run.z, seg);
        }
    }
}
