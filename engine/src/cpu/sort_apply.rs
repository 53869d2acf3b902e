//! Mirror of `shaders/sort_apply.wgsl`, the last pass of the sorted paste: one invocation per touched
//! voxel sorts its run of entries into PLUS's paste order (insertion sort: runs are short and arrive
//! nearly in order) and applies them with PLUS's per-step rounding, so that the state is PLUS's
//! sequential result; it then clears the voxel's key for the next frame.

use std::sync::atomic::{AtomicU32, Ordering};

use rayon::prelude::*;

use super::splat_common::{INTERPOLATION_LINEAR, NO_VOXEL, apply_linear, apply_nearest};
use crate::layout::{SplatParams, pack_state, state_acc, state_value};

/// `sort_apply`: `invocations` (the indirect dispatch size `sort_scan` wrote, times 64) in parallel.
pub fn sort_apply(
    p: &SplatParams,
    invocations: u32,
    key: &[AtomicU32],
    state: &[AtomicU32],
    lists: &[AtomicU32],
    entries: &[AtomicU32],
) {
    let load = |a: &AtomicU32| a.load(Ordering::Relaxed);
    (0..invocations as usize).into_par_iter().for_each(|t| {
        let v = load(&lists[2 * t]);
        if v == NO_VOXEL {
            return;
        }
        let (start, end) = (load(&lists[2 * t + 1]) as usize, load(&lists[2 * t + 3]) as usize);
        for i in start + 1..end {
            let (order, data) = (load(&entries[2 * i]), load(&entries[2 * i + 1]));
            let mut j = i;
            while j > start && load(&entries[2 * (j - 1)]) > order {
                entries[2 * j].store(load(&entries[2 * (j - 1)]), Ordering::Relaxed);
                entries[2 * j + 1].store(load(&entries[2 * (j - 1) + 1]), Ordering::Relaxed);
                j -= 1;
            }
            entries[2 * j].store(order, Ordering::Relaxed);
            entries[2 * j + 1].store(data, Ordering::Relaxed);
        }
        let v = v as usize;
        let s = load(&state[v]);
        let (mut out, mut acc) = (state_value(s), state_acc(s));
        for i in start..end {
            let data = load(&entries[2 * i + 1]);
            if p.mode[0] == INTERPOLATION_LINEAR {
                apply_linear(p, &mut out, &mut acc, data & 0xFF, data >> 8);
            } else {
                apply_nearest(p, &mut out, &mut acc, data & 0xFF);
            }
        }
        state[v].store(pack_state(out, acc), Ordering::Relaxed);
        key[v].store(0, Ordering::Relaxed);
    });
}
