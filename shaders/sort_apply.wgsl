// sort_apply: one invocation per touched voxel sorts its run of entries into PLUS's paste order
// (insertion sort: runs are short and arrive nearly in order) and applies them with PLUS's per-step
// rounding, so the state is PLUS's sequential result; it then clears the voxel's key for the next
// frame. Dispatched indirectly with the size sort_scan wrote. A run of n entries costs at most
// n (n - 1) / 2 + 2 n loop iterations (the host keeps that within llvmpipe's loop cap).
// CPU mirror: engine/src/cpu/sort_apply.rs.

@group(0) @binding(3) var<storage, read_write> key: array<atomic<u32>>;
@group(0) @binding(4) var<storage, read_write> state: array<u32>;
@group(1) @binding(0) var<storage, read> lists: array<u32>;
@group(1) @binding(1) var<storage, read_write> entries: array<u32>;

// Trilinear (true) or nearest, set per pipeline (see sort_count).
override LINEAR: bool;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = gid.x;
    let v = lists[2u * t];
    if v == NO_VOXEL {
        return;
    }
    let start = lists[2u * t + 1u];
    let end = lists[2u * t + 3u];
    for (var i = start + 1u; i < end; i++) {
        let order = entries[2u * i];
        let data = entries[2u * i + 1u];
        var j = i;
        loop {
            if j == start {
                break;
            }
            let previous = entries[2u * (j - 1u)];
            if previous <= order {
                break;
            }
            entries[2u * j] = previous;
            entries[2u * j + 1u] = entries[2u * (j - 1u) + 1u];
            j--;
        }
        entries[2u * j] = order;
        entries[2u * j + 1u] = data;
    }
    let s0 = state[v];
    var s = vec2<u32>((s0 >> 16u) & 0xFFu, s0 & 0xFFFFu);
    for (var i = start; i < end; i++) {
        let data = entries[2u * i + 1u];
        if LINEAR {
            s = apply_linear(s, data & 0xFFu, data >> 8u);
        } else {
            s = apply_nearest(s, data & 0xFFu);
        }
    }
    state[v] = (s.x << 16u) | s.y;
    atomicStore(&key[v], 0u);
}
