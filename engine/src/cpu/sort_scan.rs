//! Mirror of `shaders/sort_scan.wgsl`, the second pass of the sorted paste (one workgroup of 256): the
//! touched voxels' counts become the first entry of each (an exclusive prefix sum in touched-list
//! order), left in `key` as the voxel's write cursor; `sort_apply`'s dispatch size is written and the
//! touched counter cleared for the next frame.

use std::sync::atomic::{AtomicU32, Ordering};

use super::splat_common::{HEADER_TOUCHED, NO_VOXEL};

/// Invocations of the one workgroup.
const SCAN_THREADS: u32 = 256;

/// `sort_scan`: the workgroup's invocations run one after the other between its barriers.
pub fn sort_scan(key: &[AtomicU32], lists: &[AtomicU32], header: &[AtomicU32]) {
    let load = |a: &AtomicU32| a.load(Ordering::Relaxed);
    let touched = load(&header[HEADER_TOUCHED]);
    let per = touched.div_ceil(SCAN_THREADS);
    let chunk = |li: u32| {
        let first = (li * per).min(touched);
        first..(first + per).min(touched)
    };
    let sums: Vec<u32> = (0..SCAN_THREADS)
        .map(|li| {
            chunk(li)
                .map(|t| load(&key[load(&lists[2 * t as usize]) as usize]))
                .sum()
        })
        .collect();
    // The workgroup's inclusive scan of the chunk sums, then each chunk from its exclusive offset.
    let inclusive: Vec<u32> = sums
        .iter()
        .scan(0u32, |running, s| {
            *running += s;
            Some(*running)
        })
        .collect();
    for li in 0..SCAN_THREADS {
        let mut offset = inclusive[li as usize] - sums[li as usize];
        for t in chunk(li) {
            let v = load(&lists[2 * t as usize]) as usize;
            let count = load(&key[v]);
            lists[2 * t as usize + 1].store(offset, Ordering::Relaxed);
            key[v].store(offset, Ordering::Relaxed);
            offset += count;
        }
    }
    lists[2 * touched as usize + 1].store(inclusive[SCAN_THREADS as usize - 1], Ordering::Relaxed);
    for li in 0..64 {
        lists[2 * (touched + li) as usize].store(NO_VOXEL, Ordering::Relaxed);
    }
    header[0].store(touched.div_ceil(64), Ordering::Relaxed);
    header[1].store(1, Ordering::Relaxed);
    header[2].store(1, Ordering::Relaxed);
    header[HEADER_TOUCHED].store(0, Ordering::Relaxed);
}
