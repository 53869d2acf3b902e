//! Mirror of `shaders/resolve_states.wgsl`: voxel states to grey values when there is no hole
//! filling, 4 voxels per output word; a hole stays 0.

use rayon::prelude::*;

use crate::layout::FillParams;

/// `resolve_states` over a slab's `states`, into `out` (one word per 4 voxels).
pub fn resolve_states(p: &FillParams, states: &[u32], out: &mut [u32]) {
    let slab_voxels = (p.slab[1] - p.slab[0]) as usize * p.dims[0] as usize * p.dims[1] as usize;
    out.par_iter_mut().enumerate().for_each(|(word, o)| {
        let mut packed = 0u32;
        for lane in 0..4 {
            let local = word * 4 + lane;
            if local >= slab_voxels {
                break;
            }
            let s = states[local];
            if s & 0xFFFF != 0 {
                packed |= ((s >> 16) & 0xFF) << (8 * lane);
            }
        }
        *o = packed;
    });
}
