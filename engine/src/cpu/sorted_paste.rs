//! The sorted paste's four mirrors run in order on host buffers, as the GPU backend encodes one
//! PLUS-mode splat: `sort_count`, `sort_scan`, `sort_scatter`, `sort_apply` (indirect). The parity
//! tests check it against PLUS's literal paste loop, so that the kernels' algorithm is proven on every
//! machine, with or without a GPU.

use std::sync::atomic::{AtomicU32, Ordering};

use super::{sort_apply, sort_count, sort_scan, sort_scatter};
use crate::compound::mask::RowSegments;
use crate::layout::SplatParams;

/// The sorted paste's lists, entries and header (see `shaders/splat_common.wgsl`), for up to
/// `capacity` contributions of one frame into one slab.
pub struct SortBuffers {
    lists: Vec<AtomicU32>,
    entries: Vec<AtomicU32>,
    header: [AtomicU32; 4],
}

impl SortBuffers {
    /// Zeroed buffers for `capacity` contributions.
    pub fn new(capacity: usize) -> Self {
        let zeroed = |n: usize| (0..n).map(|_| AtomicU32::new(0)).collect::<Vec<_>>();
        Self {
            lists: zeroed(2 * (capacity + 64) + 2),
            entries: zeroed(2 * capacity),
            header: Default::default(),
        }
    }
}

/// One frame's PLUS-mode splat into one slab (`key` zeroed before, and zeroed again after).
pub fn paste_sorted(
    p: &SplatParams,
    pool: &[u32],
    rows: &[RowSegments],
    key: &[AtomicU32],
    state: &[AtomicU32],
    buffers: &SortBuffers,
) {
    let SortBuffers {
        lists,
        entries,
        header,
    } = buffers;
    sort_count::sort_count(p, pool, rows, key, lists, header);
    sort_scan::sort_scan(key, lists, header);
    sort_scatter::sort_scatter(p, pool, rows, key, entries);
    let invocations = header[0].load(Ordering::Relaxed) * 64;
    sort_apply::sort_apply(p, invocations, key, state, lists, entries);
}
