// sort_scan: one workgroup turns the touched voxels' counts into the first entry of each (an exclusive
// prefix sum in touched-list order), leaves that offset in key as the voxel's write cursor for
// sort_scatter, writes sort_apply's dispatch size and clears the touched counter for the next frame.
// CPU mirror: engine/src/cpu/sort_scan.rs.

@group(0) @binding(3) var<storage, read_write> key: array<atomic<u32>>;
@group(1) @binding(0) var<storage, read_write> lists: array<u32>;
@group(1) @binding(2) var<storage, read_write> header: array<atomic<u32>>;

const SCAN_THREADS: u32 = 256u;
var<workgroup> chunk_sums: array<u32, 256>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(local_invocation_index) li: u32) {
    let touched = atomicLoad(&header[HEADER_TOUCHED]);
    let per = (touched + SCAN_THREADS - 1u) / SCAN_THREADS;
    let first = min(li * per, touched);
    let last = min(first + per, touched);
    var sum = 0u;
    for (var t = first; t < last; t++) {
        sum += atomicLoad(&key[lists[2u * t]]);
    }
    chunk_sums[li] = sum;
    workgroupBarrier();
    // Hillis-Steele inclusive scan of the 256 chunk sums.
    for (var d = 1u; d < SCAN_THREADS; d <<= 1u) {
        var add = 0u;
        if li >= d {
            add = chunk_sums[li - d];
        }
        workgroupBarrier();
        chunk_sums[li] += add;
        workgroupBarrier();
    }
    var offset = chunk_sums[li] - sum;
    for (var t = first; t < last; t++) {
        let v = lists[2u * t];
        let count = atomicLoad(&key[v]);
        lists[2u * t + 1u] = offset;
        atomicStore(&key[v], offset);
        offset += count;
    }
    if li == SCAN_THREADS - 1u {
        lists[2u * touched + 1u] = chunk_sums[li];
    }
    if li < 64u {
        lists[2u * (touched + li)] = NO_VOXEL;
    }
    storageBarrier();
    if li == 0u {
        atomicStore(&header[0], (touched + 63u) / 64u);
        atomicStore(&header[1], 1u);
        atomicStore(&header[2], 1u);
        atomicStore(&header[HEADER_TOUCHED], 0u);
    }
}
