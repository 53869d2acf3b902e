//! The CPU backend's hole filling: PLUS's `vtkIGSIOFillHolesInVolume` over the whole volume at once, in
//! PLUS's own arithmetic where it is exactly reproducible.
//!
//! STICK elements are computed as PLUS computes them, in `f64`: each stick's value is truncated to a
//! grey level (PLUS keeps it in the volume's scalar type), the sticks of the best score are averaged with
//! weights `1 / (length * |direction|)` in PLUS's order, and the mean is truncated. The result is
//! PLUS's byte for byte; [`super::fill_holes`], the mirror of the WGSL kernel (which has no `f64`),
//! computes the same sticks in fixed point and can differ from it by one grey level.
//!
//! The sticks are searched a row of voxels at a time: for each of the 13 directions and each step, one
//! pass over the row finds which voxels' walks end there. The passes read contiguous rows of a flat copy
//! of the volume (grey value and a known bit, two bytes a voxel), so the compiler vectorises them, where
//! PLUS walks every hole's 26 half-sticks voxel by voxel. Kernel elements (nearest neighbour, Gaussian,
//! inverse distance), whose weights PLUS computes with `pow`/`exp` in mixed precision, use the mirror's
//! integer arithmetic.

use rayon::prelude::*;

use super::clones::{Build, with_cpu_clones};
use super::fill_holes::{self, SlabStates};
use crate::layout::{FillElement, FillParams, STICKS, fill_kind, state_acc, state_value};

/// `|direction|^2` of each stick direction.
const NORM2: [u32; 13] = [1, 1, 1, 2, 2, 2, 2, 2, 2, 3, 3, 3, 3];

/// A voxel as the sticks read it: `KNOWN | grey` for a voxel some pixel reached, 0 for a hole.
const KNOWN: u16 = 0x100;

/// The whole volume's states, ready for [`fill_volume`].
pub struct VolumeStates<'a> {
    /// Volume dimensions (x fastest).
    pub dims: [u32; 3],
    /// Every voxel's packed state (grey << 16 | accumulation), x fastest.
    pub states: &'a [u32],
}

/// A voxel's grey level without hole filling: its value where it has a contribution, 0 elsewhere.
#[inline]
pub fn grey(state: u32) -> u8 {
    if state_acc(state) != 0 {
        state_value(state) as u8
    } else {
        0
    }
}

/// The grey volume (x fastest): known voxels keep their value, holes get the first element that fills
/// them, or 0. With `reach` (the elements' largest, `FillTable::reach`), holes that [`near_known`] marks
/// out of reach are 0 without trying any element; without it every hole tries them (the same bytes,
/// slower). Each voxel depends only on the states, so the bytes do not depend on the thread count.
pub fn fill_volume(
    v: &VolumeStates<'_>,
    elements: &[FillElement],
    weights: &[u32],
    reach: Option<u32>,
) -> Vec<u8> {
    if elements.is_empty() {
        return v.states.par_iter().map(|&s| grey(s)).collect();
    }
    let [nx, ny, nz] = v.dims.map(|d| d as usize);
    let mut out = vec![0u8; nx * ny * nz];
    if out.is_empty() {
        return out;
    }
    let cells: Vec<u16> = v
        .states
        .par_iter()
        .map(|&s| {
            if state_acc(s) != 0 {
                KNOWN | u16::from(grey(s))
            } else {
                0
            }
        })
        .collect();
    let near = reach.map(|r| near_known(cells.par_iter().map(|&c| c != 0).collect(), v.dims, r));
    let near = near.as_deref();
    // The kernel elements run the mirror's code on the whole volume as one slab.
    let whole = FillParams {
        dims: [v.dims[0], v.dims[1], v.dims[2], 0],
        slab: [0, v.dims[2], 0, v.dims[2]],
        counts: [elements.len() as u32, 0, 0, 0],
    };
    let view = SlabStates {
        prev: &[],
        cur: v.states,
        next: &[],
    };
    let longest = elements
        .iter()
        .filter(|e| e.kind == fill_kind::STICK)
        .map(|e| e.a)
        .max()
        .unwrap_or(0);
    let rows = RowSticks::new(v.dims, longest);
    out.par_chunks_mut(nx).enumerate().for_each_init(
        || (Vec::new(), RowScratch::new(nx)),
        |(pending, scratch), (row, line)| {
            let (j, k) = (row % ny, row / ny);
            let base = row * nx;
            pending.clear();
            for (i, o) in line.iter_mut().enumerate() {
                let cell = cells[base + i];
                if cell != 0 {
                    *o = cell as u8;
                } else if near.is_none_or(|n| n[base + i]) {
                    pending.push(i);
                }
            }
            for e in elements {
                if pending.is_empty() {
                    break;
                }
                if e.kind == fill_kind::STICK {
                    rows.search(&cells, j, k, e.a, scratch);
                }
                pending.retain(|&i| {
                    let filled = if e.kind == fill_kind::STICK {
                        rows.stick(scratch, i, e.a, e.b)
                    } else {
                        fill_holes::fill_element(&whole, &view, e, weights, [i as i32, j as i32, k as i32])
                    };
                    if let Some(value) = filled {
                        line[i] = value as u8;
                    }
                    filled.is_none()
                });
            }
        },
    );
    out
}

/// For every voxel of a `dims` volume (x fastest) whether a `known` voxel lies within Chebyshev
/// distance `reach`: a separable dilation, along x within each row, then along y and z with running
/// counts over whole rows and planes (contiguous, so the compiler vectorises them). Every element looks
/// at most its reach away (a stick `length - 1` steps, a kernel `(size - 1) / 2` voxels) and fails where
/// nothing is known that near, so the holes this marks `false` are 0 without walking the empty space
/// around a sparse sweep voxel by voxel.
pub fn near_known(known: Vec<bool>, dims: [u32; 3], reach: u32) -> Vec<bool> {
    let [nx, ny, nz] = dims.map(|d| d as usize);
    let r = reach as usize;
    let plane = nx * ny;
    if plane * nz == 0 {
        return known;
    }
    let mut mask: Vec<u8> = known.into_par_iter().map(u8::from).collect();
    // Along x, row by row.
    mask.par_chunks_mut(nx).for_each(|row| {
        let mut prefix = Vec::with_capacity(nx + 1);
        prefix.push(0u32);
        for &m in row.iter() {
            prefix.push(prefix[prefix.len() - 1] + u32::from(m));
        }
        for (t, m) in row.iter_mut().enumerate() {
            *m = u8::from(prefix[(t + r + 1).min(nx)] > prefix[t.saturating_sub(r)]);
        }
    });
    // Along y within each plane, and along z across planes: the same running window over lines of
    // `width` cells `n` apart.
    let dilate_lines = |lines: &mut [u8], n: usize, width: usize| {
        let source = lines.to_vec();
        let mut count = vec![0u32; width];
        let add = |count: &mut [u32], line: &[u8], sign: bool| {
            for (c, &m) in count.iter_mut().zip(line) {
                if sign {
                    *c += u32::from(m);
                } else {
                    *c -= u32::from(m);
                }
            }
        };
        for t in 0..r.min(n) {
            add(&mut count, &source[t * width..(t + 1) * width], true);
        }
        for t in 0..n {
            if t + r < n {
                add(&mut count, &source[(t + r) * width..(t + r + 1) * width], true);
            }
            if t > r {
                add(&mut count, &source[(t - r - 1) * width..(t - r) * width], false);
            }
            for (m, &c) in lines[t * width..(t + 1) * width].iter_mut().zip(&count) {
                *m = u8::from(c > 0);
            }
        }
    };
    mask.par_chunks_mut(plane).for_each(|p| dilate_lines(p, ny, nx));
    // Along z: split the planes into column strips so that both threads work; each strip is dilated
    // on its own copy.
    let strips = rayon::current_num_threads().max(1) * 4;
    let strip = plane.div_ceil(strips);
    let dilated: Vec<(usize, Vec<u8>)> = (0..plane)
        .step_by(strip)
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|start| {
            let width = strip.min(plane - start);
            let mut lines: Vec<u8> = (0..nz)
                .flat_map(|z| mask[z * plane + start..z * plane + start + width].iter().copied())
                .collect();
            dilate_lines(&mut lines, nz, width);
            (start, lines)
        })
        .collect();
    for (start, lines) in dilated {
        let width = lines.len() / nz;
        for z in 0..nz {
            mask[z * plane + start..z * plane + start + width]
                .copy_from_slice(&lines[z * width..(z + 1) * width]);
        }
    }
    mask.into_par_iter().map(|m| m != 0).collect()
}

/// Where each voxel of a row finds the first known voxel along each stick direction, both ways, and
/// its best sticks.
struct RowScratch {
    nx: usize,
    /// `[direction * nx + voxel]`: `steps << 8 | grey` of the first known voxel forward, 0 where none
    /// is within the limit.
    fwd: Vec<u16>,
    /// The same backward.
    rvs: Vec<u16>,
    /// Per voxel: the lowest key of its sticks (`u32::MAX`: no stick).
    best: Vec<u32>,
    /// Per voxel: bit n set where direction n's stick has the lowest key.
    group: Vec<u16>,
}

impl RowScratch {
    fn new(nx: usize) -> Self {
        Self {
            nx,
            fwd: vec![0u16; STICKS.len() * nx],
            rvs: vec![0u16; STICKS.len() * nx],
            best: vec![u32::MAX; nx],
            group: vec![0u16; nx],
        }
    }

    fn fwd(&self, n: usize, i: usize) -> u16 {
        self.fwd[n * self.nx + i]
    }

    fn rvs(&self, n: usize, i: usize) -> u16 {
        self.rvs[n * self.nx + i]
    }
}

/// The longest stick length limit whose keys fit in 16 bits (147^2 * 3 < 65535).
const MAX_LIMIT_16: u32 = 147;

/// [`stick_key`] in 16 bits (`u16::MAX`: no stick) for limits up to [`MAX_LIMIT_16`], without branches
/// so that it vectorises over a row.
#[inline]
fn stick_key16(fwd: u16, rvs: u16, limit: u16, norm2: u16) -> u16 {
    let (f, r) = (fwd >> 8, rvs >> 8);
    let total = f + r + 1;
    // Integer ands, not `&&`: no branch, so the row loop vectorises.
    let valid = u16::from(f != 0) & u16::from(r != 0) & u16::from(total <= limit);
    total.wrapping_mul(total).wrapping_mul(norm2) | valid.wrapping_sub(1)
}

/// A stick's key (length^2 * |direction|^2), or `u32::MAX` where either end is missing or the stick is
/// longer than `limit`.
#[inline]
fn stick_key(fwd: u16, rvs: u16, limit: u32, norm2: u32) -> u32 {
    let (f, r) = (u32::from(fwd >> 8), u32::from(rvs >> 8));
    let total = f + r + 1;
    let valid = f != 0 && r != 0 && total <= limit;
    if valid { total * total * norm2 } else { u32::MAX }
}

/// The 13 stick directions of one volume, and PLUS's stick weights.
struct RowSticks {
    dims: [usize; 3],
    /// `weight[total][n]`: PLUS's `1 / (total * sqrt(|direction|^2))`, evaluated as PLUS does.
    weight: Vec<[f64; 13]>,
}

impl RowSticks {
    fn new(dims: [u32; 3], longest: u32) -> Self {
        Self {
            dims: dims.map(|d| d as usize),
            weight: (0..=longest)
                .map(|total| {
                    NORM2.map(|n2| {
                        let real_distance = f64::from(total) * f64::from(n2).sqrt();
                        1.0 / real_distance
                    })
                })
                .collect(),
        }
    }

    /// Fills `scratch` for row (j, k): the first known voxel within `max_steps` along `sign * STICKS[n]`
    /// for every voxel of the row and every direction.
    fn search(&self, cells: &[u16], j: usize, k: usize, limit: u32, scratch: &mut RowScratch) {
        let limit = limit as usize;
        for n in 0..STICKS.len() {
            // PLUS walks forward at most `limit - 1` steps, then backward at most `limit - 1 - forward`.
            let lanes = n * scratch.nx..(n + 1) * scratch.nx;
            self.first_known(
                cells,
                [j, k],
                n,
                1,
                limit.saturating_sub(1),
                &mut scratch.fwd[lanes.clone()],
            );
            self.first_known(
                cells,
                [j, k],
                n,
                -1,
                limit.saturating_sub(2),
                &mut scratch.rvs[lanes],
            );
        }
        // A stick's weight falls as its key rises, and two sticks have the same weight exactly when
        // they have the same key (the ratio of two keys of different directions is never a square),
        // so the keys rank the sticks as PLUS's weights do.
        let (nx, limit) = (scratch.nx, limit as u32);
        scratch.best.fill(u32::MAX);
        scratch.group.fill(0);
        if limit <= MAX_LIMIT_16 {
            // Keys fit in 16 bits: the whole row at once, eight lanes a vector.
            let mut best = vec![u16::MAX; nx];
            for (n, &norm2) in NORM2.iter().enumerate() {
                let lanes = n * nx..(n + 1) * nx;
                for ((b, &f), &r) in best
                    .iter_mut()
                    .zip(&scratch.fwd[lanes.clone()])
                    .zip(&scratch.rvs[lanes])
                {
                    *b = (*b).min(stick_key16(f, r, limit as u16, norm2 as u16));
                }
            }
            for (n, &norm2) in NORM2.iter().enumerate() {
                let lanes = n * nx..(n + 1) * nx;
                let bit = 1u16 << n;
                for (((g, &b), &f), &r) in scratch
                    .group
                    .iter_mut()
                    .zip(&best)
                    .zip(&scratch.fwd[lanes.clone()])
                    .zip(&scratch.rvs[lanes])
                {
                    *g |= bit & u16::from(stick_key16(f, r, limit as u16, norm2 as u16) == b).wrapping_neg();
                }
            }
            for (out, &b) in scratch.best.iter_mut().zip(&best) {
                *out = if b == u16::MAX { u32::MAX } else { u32::from(b) };
            }
        } else {
            for i in 0..nx {
                let keys: [u32; 13] =
                    std::array::from_fn(|n| stick_key(scratch.fwd(n, i), scratch.rvs(n, i), limit, NORM2[n]));
                let best = keys.iter().copied().min().unwrap_or(u32::MAX);
                scratch.best[i] = best;
                if best != u32::MAX {
                    scratch.group[i] = (0..STICKS.len())
                        .filter(|&n| keys[n] == best)
                        .fold(0, |g, n| g | (1 << n));
                }
            }
        }
    }

    fn first_known(
        &self,
        cells: &[u16],
        [j, k]: [usize; 2],
        n: usize,
        sign: isize,
        max_steps: usize,
        found: &mut [u16],
    ) {
        let [nx, ny, nz] = self.dims.map(|d| d as isize);
        let [dx, dy, dz] = STICKS[n].map(|c| c as isize * sign);
        found.fill(0);
        // Steps are kept in 8 bits (the stick length limit is at most 255).
        for s in 1..=max_steps.min(255) as isize {
            let (jj, kk) = (j as isize + s * dy, k as isize + s * dz);
            let shift = s * dx;
            if jj < 0 || jj >= ny || kk < 0 || kk >= nz || shift.abs() >= nx {
                // Every further step is outside the volume too.
                break;
            }
            let source = &cells[((kk * ny + jj) * nx) as usize..][..nx as usize];
            // Voxel i reads source[i + shift], for the i that keep it inside the row.
            let (lo, hi) = if shift >= 0 { (0, nx - shift) } else { (-shift, nx) };
            let (lo, hi) = (lo as usize, hi as usize);
            let source = &source[(lo as isize + shift) as usize..(hi as isize + shift) as usize];
            keep_first_hits(Build::ForThisCpu, &mut found[lo..hi], source, (s as u16) << 8);
        }
    }

    /// PLUS's `applySticks` for voxel `i` of the row last searched, with stick length limit `limit`
    /// and `to_use` sticks.
    fn stick(&self, scratch: &RowScratch, i: usize, limit: u32, to_use: u32) -> Option<u32> {
        let mut best = scratch.best[i];
        if best == u32::MAX {
            return None;
        }
        // PLUS's loop: take every stick of the highest weight (lowest key), until `to_use` are taken,
        // summing in PLUS's order (by direction).
        let (mut used, mut sum_values, mut sum_weights) = (0u32, 0.0f64, 0.0f64);
        let mut group = scratch.group[i];
        loop {
            for n in 0..STICKS.len() {
                if group & (1 << n) == 0 {
                    continue;
                }
                let (fwd, rvs) = (scratch.fwd(n, i), scratch.rvs(n, i));
                let (f, r) = (u32::from(fwd >> 8), u32::from(rvs >> 8));
                let total = f + r + 1;
                // As PLUS: weights in double, the stick's value truncated to the scalar type.
                let total_distance = f64::from(total);
                let weight_fwd = f64::from(r + 1) / total_distance;
                let weight_rvs = 1.0 - weight_fwd;
                let value = (weight_rvs * f64::from(rvs & 0xFF) + weight_fwd * f64::from(fwd & 0xFF)) as u8;
                let weight = self.weight[total as usize][n];
                sum_values += f64::from(value) * weight;
                sum_weights += weight;
                used += 1;
            }
            if used >= to_use {
                break;
            }
            // The next group: the lowest key above this one.
            let keys: [u32; 13] =
                std::array::from_fn(|n| stick_key(scratch.fwd(n, i), scratch.rvs(n, i), limit, NORM2[n]));
            let Some(next) = keys.iter().copied().filter(|&k| k > best && k != u32::MAX).min() else {
                break;
            };
            best = next;
            group = (0..STICKS.len())
                .filter(|&n| keys[n] == best)
                .fold(0u16, |g, n| g | (1 << n));
        }
        Some((sum_values / sum_weights) as u8 as u32)
    }
}

with_cpu_clones! {
    /// [`keep_first_hits_portable`], compiled as `build` says.
    fn keep_first_hits = keep_first_hits_portable(found: &mut [u16], source: &[u16], step: u16);
}

/// One step of a stick search along a row: each voxel whose `found` is still empty takes `step` and the
/// grey level of its `source` cell if that cell is known. Branch-free, so that it vectorises.
#[expect(
    clippy::inline_always,
    reason = "the body of both compilations (with_cpu_clones!): the AVX2 clone compiles it only inlined"
)]
#[inline(always)]
fn keep_first_hits_portable(found: &mut [u16], source: &[u16], step: u16) {
    for (f, &cell) in found.iter_mut().zip(source) {
        let hit = u16::from(cell != 0).wrapping_neg() & u16::from(*f == 0).wrapping_neg();
        *f |= (step | (cell & 0xFF)) & hit;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stick search's step gives the same marks in the clone chosen for this CPU and in the
    /// portable compilation, on rows of every length up to a few vectors, with and without earlier hits.
    #[test]
    fn stick_step_clones_agree() {
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let mut hits = 0;
        for n in 0..200 {
            // A third of the cells known, a third of the voxels already found.
            let source: Vec<u16> = (0..n)
                .map(|_| {
                    if next() % 3 == 0 {
                        (next() % 256) as u16 | 0x100
                    } else {
                        0
                    }
                })
                .collect();
            let found: Vec<u16> = (0..n)
                .map(|_| {
                    if next() % 3 == 0 {
                        (next() % 65536) as u16
                    } else {
                        0
                    }
                })
                .collect();
            let step = ((next() % 255 + 1) as u16) << 8;
            let (mut for_cpu, mut portable) = (found.clone(), found.clone());
            keep_first_hits(Build::ForThisCpu, &mut for_cpu, &source, step);
            keep_first_hits(Build::Portable, &mut portable, &source, step);
            assert_eq!(for_cpu, portable, "row of {n} voxels");
            hits += for_cpu.iter().zip(&found).filter(|(a, b)| a != b).count();
        }
        assert!(
            hits > 2000,
            "only {hits} voxels took a step: the rows test too little"
        );
    }
}
