// sort_count: the first pass of the sorted paste, one invocation per run of RUN_PIXELS columns of a row.
// Every contribution of a pasted pixel counts one for its voxel in key (twice where both row segments
// hold the pixel: PLUS's optimised paster pastes it twice); for nearest, consecutive pixels that reach
// the same voxel are counted with one atomic. The first to count a voxel appends it to the frame's
// touched list, so that the following passes cost O(contributions) whatever the pose.
// CPU mirror: engine/src/cpu/sort_count.rs.

@group(0) @binding(3) var<storage, read_write> key: array<atomic<u32>>;
@group(1) @binding(0) var<storage, read_write> lists: array<u32>;
@group(1) @binding(2) var<storage, read_write> header: array<atomic<u32>>;

// Trilinear (true) or nearest: set per pipeline (params.mode.x says the same), so that each pipeline
// holds one of the two paths; a software adapter runs the masked-off side of a branch too.
override LINEAR: bool;

fn count(i: i32, hits: u32) {
    let before = atomicAdd(&key[i], hits);
    if before == 0u {
        let slot = atomicAdd(&header[HEADER_TOUCHED], 1u);
        lists[2u * slot] = u32(i);
    }
}

// Nearest: one voxel per pixel, the run's voxel (-1 before the first) and hits kept in registers.
fn count_nearest(run: vec3<i32>, row: vec4<i32>) {
    let y = run.z;
    var voxel = -1;
    var hits = 0u;
    var pos = pixel_position(run.x, y);
    for (var x = run.x; x < run.y; x++) {
        let n = segment_hits(row, x);
        if n != 0u && pixel_value(x, y) >= params.mode.z {
            let i = nearest_target(pos);
            if i >= 0 {
                if i != voxel {
                    if voxel >= 0 {
                        count(voxel, hits);
                    }
                    voxel = i;
                    hits = 0u;
                }
                hits += n;
            }
        }
        pos += params.volume_from_image_x.xyz;
    }
    if voxel >= 0 {
        count(voxel, hits);
    }
}

// Trilinear: every used corner counted on its own (coalescing eight runs at once kept them in memory
// on a software adapter, which cost more than it saved).
fn count_linear(run: vec3<i32>, row: vec4<i32>) {
    let y = run.z;
    var pos = pixel_position(run.x, y);
    for (var x = run.x; x < run.y; x++) {
        let n = segment_hits(row, x);
        let base = cell_base(pos);
        let frac = cell_frac(pos);
        if n != 0u && pixel_value(x, y) >= params.mode.z && cell_inside(base, frac) {
            for (var k = 0u; k < 8u; k++) {
                let i = linear_target(base, frac, k).x;
                if i >= 0 {
                    count(i, n);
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
    if LINEAR {
        count_linear(run, row);
    } else {
        count_nearest(run, row);
    }
}
