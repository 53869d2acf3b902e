//! Mirror of `shaders/resolve_states.wgsl`: voxel states to grey values when there is no hole
//! filling, 4 voxels per output word; a hole stays 0.

use super::fill_holes::pack_grey_words;
use crate::layout::{FillParams, state_acc, state_value};

/// `resolve_states` over a slab's `states`, into `out` (one word per 4 voxels).
pub fn resolve_states(p: &FillParams, states: &[u32], out: &mut [u32]) {
    pack_grey_words(p, out, |local| {
        let s = states[local];
        if state_acc(s) != 0 { state_value(s) } else { 0 }
    });
}
