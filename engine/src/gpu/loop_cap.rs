//! The software adapter's cap on one invocation's loop iterations, and the worst cases of the kernels
//! checked against it: where a frame or a hole-filling table could pass it, the backend takes another
//! path instead of letting llvmpipe cut a loop short.
//!
//! - The sorted paste: a frame whose voxels could take more than about 350 contributions (from its
//!   gather window) goes to the leader gather on a software adapter.
//! - Hole filling: where the elements could need more than the cap in one `fill_holes` invocation
//!   (large elements in series; PLUS's usual STICK 9 needs under 3000), the volume is filled on the
//!   host with the CPU backend's exact filling.
//! - The leader gather has no such guard: a leader walks its voxel's rows and columns, a few thousand
//!   iterations even for frames of 50 x 50 pixels per voxel, far below the cap for any real probe, but
//!   a frame finer still could be cut short on lavapipe.

/// Loop iterations llvmpipe (lavapipe's shader compiler) allows one invocation in total, over all of
/// a shader's loops together (Mesa's `LP_MAX_TGSI_LOOP_ITERATIONS`): past it every loop exits early,
/// silently. Hardware GPUs have no such cap.
pub(super) const SOFTWARE_LOOP_CAP: u64 = 65535;

/// The most loop iterations `sort_apply` can take on a voxel reached by `m` contributions: an insertion
/// sort of a run arriving in reverse order (m (m - 1) / 2 shifts and m - 1 insertions), then m
/// applications.
pub fn sort_apply_iterations(m: u64) -> u64 {
    m * m.saturating_sub(1) / 2 + 2 * m
}

/// The most contributions one voxel can take from one frame: the pixels that reach a voxel lie within
/// `window` columns and rows (`compound::params`), each pasted once, or twice where the row segments
/// overlap.
pub fn contributions_per_voxel(window: [u32; 2], pasted_twice: bool) -> u64 {
    u64::from(window[0]) * u64::from(window[1]) * if pasted_twice { 2 } else { 1 }
}

/// Bricks `fill_holes` tests around a hole at most (its WGSL constant `MAX_BRICKS_CHECKED`).
const MAX_BRICKS_CHECKED: u64 = 125;

/// The most loop iterations one `fill_holes` invocation (4 voxels) can take with these elements: per
/// hole the brick test, then every element in turn, each in its worst case (a stick walking its whole
/// length both ways and ranking all 13 sticks; a kernel visiting its whole cube, `NEAREST_NEIGHBOR`
/// every growing cube up to its size).
pub fn fill_holes_iterations(elements: &[crate::layout::FillElement]) -> u64 {
    use crate::layout::fill_kind;
    let per_voxel: u64 = elements
        .iter()
        .map(|e| {
            let size = u64::from(e.a);
            1 + match e.kind {
                fill_kind::STICK => 26 * size.saturating_sub(1) + 14 * 27,
                fill_kind::NEAREST => (1..=size.saturating_sub(1) / 2).map(|r| (2 * r + 1).pow(3)).sum(),
                _ => size.pow(3) + 8,
            }
        })
        .sum::<u64>()
        + MAX_BRICKS_CHECKED;
    4 * (per_voxel + 1)
}
