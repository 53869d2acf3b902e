//! Mirror of `shaders/fill_holes.wgsl`: turns voxel states into grey values, filling the voxels that no
//! pixel reached (accumulation 0) with PLUS's hole-filling elements, tried in order. Reads only the
//! unfilled states, so every voxel is independent. One invocation writes one output word (4 voxels).
//!
//! The CPU backend fills with [`super::fill_plus`] (PLUS's arithmetic); this mirror is what the GPU's
//! hole filling is checked against.

use rayon::prelude::*;

use crate::layout::{FillElement, FillParams, STICKS, fill_kind, state_acc, state_value};

/// Where the kernel reads states: this slab and its neighbours (the halo).
pub struct SlabStates<'a> {
    /// Previous slab (or empty).
    pub prev: &'a [u32],
    /// This slab.
    pub cur: &'a [u32],
    /// Next slab (or empty).
    pub next: &'a [u32],
}

impl SlabStates<'_> {
    /// State of voxel (i, j, k), or `None` outside the volume.
    #[inline]
    pub fn get(&self, p: &FillParams, i: i32, j: i32, k: i32) -> Option<u32> {
        let [nx, ny, nz, _] = p.dims;
        if i < 0 || j < 0 || k < 0 || i >= nx as i32 || j >= ny as i32 || k >= nz as i32 {
            return None;
        }
        let k = k as u32;
        let plane = nx as usize * ny as usize;
        let within = j as usize * nx as usize + i as usize;
        if k < p.slab[0] {
            self.prev.get((k - p.slab[2]) as usize * plane + within).copied()
        } else if k < p.slab[1] {
            Some(self.cur[(k - p.slab[0]) as usize * plane + within])
        } else {
            self.next.get((k - p.slab[1]) as usize * plane + within).copied()
        }
    }
}

/// u64 `floor(num / den)` for a quotient that fits in 8 bits (the kernel does it bit by bit).
#[inline]
fn divide_small(num: u64, den: u64) -> u32 {
    (num / den).min(255) as u32
}

fn fill_stick(
    p: &FillParams,
    s: &SlabStates<'_>,
    e: &FillElement,
    weights: &[u32],
    i: i32,
    j: i32,
    k: i32,
) -> Option<u32> {
    let limit = e.a as i32;
    let mut found = [(0u32, 0u32); 13]; // (rank key, value); key 0 = bad stick
    for (n, d) in STICKS.iter().enumerate() {
        let mut fwd = None;
        for step in 1..limit {
            match s.get(p, i + d[0] * step, j + d[1] * step, k + d[2] * step) {
                None => break,
                Some(st) if state_acc(st) != 0 => {
                    fwd = Some((step, state_value(st)));
                    break;
                }
                Some(_) => {}
            }
        }
        let Some((f, fv)) = fwd else { continue };
        let mut rvs = None;
        let mut step = 1;
        while step + f < limit {
            match s.get(p, i - d[0] * step, j - d[1] * step, k - d[2] * step) {
                None => break,
                Some(st) if state_acc(st) != 0 => {
                    rvs = Some((step, state_value(st)));
                    break;
                }
                Some(_) => {}
            }
            step += 1;
        }
        let Some((r, rv)) = rvs else { continue };
        let total = (f + r + 1) as u32;
        let norm2 = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) as u32;
        // Value along the stick, weighted towards the nearer end; sticks rank by length * |direction|.
        let value = (rv * f as u32 + fv * (r as u32 + 1)) / total;
        found[n] = (total * total * norm2, value);
    }
    let mut used = 0;
    let (mut sum, mut sum_w) = (0u32, 0u32);
    while used < e.b {
        let Some(best) = found.iter().filter(|f| f.0 != 0).map(|f| f.0).min() else {
            break;
        };
        // Weight of a stick: weights[key] is 2^20 / (length * |direction|) (precomputed per key).
        let w = weights[e.c as usize + best as usize];
        for f in &mut found {
            if f.0 == best {
                sum += f.1 * w;
                sum_w += w;
                used += 1;
                f.0 = 0;
            }
        }
        if found.iter().all(|f| f.0 == 0) {
            break;
        }
    }
    (sum_w != 0).then(|| sum / sum_w)
}

fn fill_kernel(
    p: &FillParams,
    s: &SlabStates<'_>,
    e: &FillElement,
    weights: &[u32],
    i: i32,
    j: i32,
    k: i32,
) -> Option<u32> {
    let size = e.a as i32;
    let half = (size - 1) / 2;
    if e.kind == fill_kind::NEAREST {
        for range in 1..=half {
            let (mut sum, mut known) = (0u32, 0u32);
            for z in -range..=range {
                for y in -range..=range {
                    for x in -range..=range {
                        if let Some(st) = s.get(p, i + x, j + y, k + z)
                            && state_acc(st) != 0
                        {
                            sum += state_value(st);
                            known += 1;
                        }
                    }
                }
            }
            if known > 0 {
                return (known >= e.b).then(|| sum / known);
            }
        }
        return None;
    }
    let (mut sum, mut sum_w, mut known) = (0u64, 0u64, 0u32);
    for z in -half..=half {
        for y in -half..=half {
            for x in -half..=half {
                let Some(st) = s.get(p, i + x, j + y, k + z) else {
                    continue;
                };
                let acc = state_acc(st);
                if acc == 0 {
                    continue;
                }
                let index = (((z + half) * size + (y + half)) * size + (x + half)) as usize;
                let mut w = u64::from(weights[e.c as usize + index]);
                if e.kind == fill_kind::GAUSSIAN_ACCUMULATION {
                    w *= u64::from(acc);
                }
                sum += w * u64::from(state_value(st));
                sum_w += w;
                known += 1;
            }
        }
    }
    (sum_w != 0 && known >= e.b).then(|| divide_small(sum, sum_w))
}

/// The grey value of voxel (i, j, k).
pub fn fill_voxel(
    p: &FillParams,
    s: &SlabStates<'_>,
    elements: &[FillElement],
    weights: &[u32],
    i: i32,
    j: i32,
    k: i32,
) -> u32 {
    let Some(state) = s.get(p, i, j, k) else { return 0 };
    if state_acc(state) != 0 {
        return state_value(state);
    }
    for e in elements.iter().take(p.counts[0] as usize) {
        if let Some(v) = fill_element(p, s, e, weights, [i, j, k]) {
            return v;
        }
    }
    0
}

/// One hole-filling element at hole `at`: its grey value, or `None` where it fails.
pub fn fill_element(
    p: &FillParams,
    s: &SlabStates<'_>,
    e: &FillElement,
    weights: &[u32],
    at: [i32; 3],
) -> Option<u32> {
    let [i, j, k] = at;
    if e.kind == fill_kind::STICK {
        fill_stick(p, s, e, weights, i, j, k)
    } else {
        fill_kernel(p, s, e, weights, i, j, k)
    }
}

/// `fill_holes`: one invocation per output word of this slab (4 voxels, x fastest). `near`, when given,
/// is `fill_plus::near_known` of the whole volume for the largest reach of `elements`: holes it marks
/// `false` stay 0 without trying the elements (they would all fail).
pub fn fill_holes(
    p: &FillParams,
    s: &SlabStates<'_>,
    elements: &[FillElement],
    weights: &[u32],
    near: Option<&[bool]>,
    out: &mut [u32],
) {
    let plane = p.dims[0] as usize * p.dims[1] as usize;
    pack_grey_words(p, out, |local| {
        let i = (local % p.dims[0] as usize) as i32;
        let j = ((local % plane) / p.dims[0] as usize) as i32;
        let k = (local / plane) as i32 + p.slab[0] as i32;
        let global = p.slab[0] as usize * plane + local;
        if near.is_some_and(|n| !n[global]) {
            // A hole no element reaches stays 0; a known voxel is always "near" itself.
            return 0;
        }
        fill_voxel(p, s, elements, weights, i, j, k)
    });
}

/// The output words of a slab, one invocation per word as the kernels run: 4 grey values, x fastest,
/// `grey(local)` giving the value of the slab's voxel `local`.
pub fn pack_grey_words(p: &FillParams, out: &mut [u32], grey: impl Fn(usize) -> u32 + Sync) {
    let slab_voxels = (p.slab[1] - p.slab[0]) as usize * p.dims[0] as usize * p.dims[1] as usize;
    out.par_iter_mut().enumerate().for_each(|(word, o)| {
        let mut packed = 0u32;
        for lane in 0..4 {
            let local = word * 4 + lane;
            if local >= slab_voxels {
                break;
            }
            packed |= grey(local) << (8 * lane);
        }
        *o = packed;
    });
}
