//! The CPU backend's hole filling against PLUS's STICK filler written out literally (the loops of
//! `FillHolesInVolumeElement::applySticks`, voxel by voxel, in f64): on random sparse volumes, stick
//! lengths and stick counts every voxel is identical; and the known-voxel dilation that lets the filler
//! skip unreachable holes equals a brute-force neighbourhood search.

#![allow(clippy::unwrap_used, missing_docs)]

use marus_engine::compound::HoleFillingElement;
use marus_engine::compound::fill::FillTable;
use marus_engine::cpu::fill_plus::{VolumeStates, fill_volume, near_known};
use marus_engine::layout::{STICKS, pack_state};
use proptest::prelude::*;

/// PLUS's applySticks for the hole at `at`, transcribed: `None` where every stick fails.
// PLUS groups the sticks by exact equality of their f64 weights; the transcription must too.
#[allow(clippy::float_cmp)]
fn plus_apply_sticks(
    known: &[bool],
    values: &[u8],
    dims: [i32; 3],
    at: [i32; 3],
    limit: i32,
    to_use: u32,
) -> Option<u8> {
    let index = |p: [i32; 3]| (p[2] * dims[1] * dims[0] + p[1] * dims[0] + p[0]) as usize;
    let inside = |p: [i32; 3]| (0..3).all(|a| p[a] >= 0 && p[a] < dims[a]);
    let mut weights = [0.0f64; 13];
    let mut stick_values = [0u8; 13];
    // PLUS's walk from the hole along `sign * d`: the first known voxel within `max_steps - 1` steps.
    let first_known = |d: [i32; 3], sign: i32, max_steps: i32| {
        let mut p = at;
        let mut j = 1;
        while j < max_steps {
            p = [p[0] + sign * d[0], p[1] + sign * d[1], p[2] + sign * d[2]];
            if !inside(p) {
                return None;
            }
            if known[index(p)] {
                return Some((j, values[index(p)]));
            }
            j += 1;
        }
        None
    };
    for (i, d) in STICKS.iter().enumerate() {
        let Some((fwd_trav, fwd_val)) = first_known(*d, 1, limit) else {
            weights[i] = 0.0;
            continue;
        };
        // PLUS's backward loop runs while `j + fwd_trav < limit`.
        let Some((rvs_trav, rvs_val)) = first_known(*d, -1, limit - fwd_trav) else {
            weights[i] = 0.0;
            continue;
        };
        let total_distance = f64::from(fwd_trav + rvs_trav + 1);
        let weight_fwd = f64::from(rvs_trav + 1) / total_distance;
        let weight_rvs = 1.0 - weight_fwd;
        let real_distance = total_distance * f64::from(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        weights[i] = 1.0 / real_distance;
        stick_values[i] = (weight_rvs * f64::from(rvs_val) + weight_fwd * f64::from(fwd_val)) as u8;
    }
    let (mut used, mut sum_values, mut sum_weights) = (0u32, 0.0f64, 0.0f64);
    while used < to_use {
        let mut max_weight = 0.0f64;
        for &w in &weights {
            if w > max_weight {
                max_weight = w;
            }
        }
        if max_weight == 0.0 {
            break;
        }
        for i in 0..13 {
            if weights[i] == max_weight {
                sum_values += f64::from(stick_values[i]) * weights[i];
                sum_weights += weights[i];
                used += 1;
                weights[i] = 0.0;
            }
        }
    }
    (sum_weights != 0.0).then(|| (sum_values / sum_weights) as u8)
}

/// A random sparse volume: dims, and per voxel whether it is known and its grey value.
fn volume() -> impl Strategy<Value = ([u32; 3], Vec<(bool, u8)>)> {
    ((3u32..22, 3u32..22, 3u32..22), 0.01f64..0.5).prop_flat_map(|((nx, ny, nz), density)| {
        let n = (nx * ny * nz) as usize;
        (
            Just([nx, ny, nz]),
            prop::collection::vec((prop::bool::weighted(density), any::<u8>()), n),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn stick_filling_equals_plus_apply_sticks(
        (dims, cells) in volume(),
        // Above 147 the keys no longer fit the 16-bit row pass, and a scalar pass takes over.
        length_limit in prop_oneof![2u32..=16, 148u32..=160],
        sticks_to_use in 1u32..=4,
    ) {
        let known: Vec<bool> = cells.iter().map(|c| c.0).collect();
        let values: Vec<u8> = cells.iter().map(|c| c.1).collect();
        // A known voxel's accumulation is non-zero; PLUS reads the grey value only where it is.
        let states: Vec<u32> = cells
            .iter()
            .map(|&(k, v)| if k { pack_state(u32::from(v), 256) } else { 0 })
            .collect();
        let table = FillTable::new(&[HoleFillingElement::Stick { length_limit, sticks_to_use }]);
        let volume = VolumeStates { dims, states: &states };
        let got = fill_volume(&volume, &table.elements, &table.weights, Some(table.reach));
        let got_without_near = fill_volume(&volume, &table.elements, &table.weights, None);
        let d = dims.map(|x| x as i32);
        let mut mismatches = 0usize;
        let mut filled = 0usize;
        for z in 0..d[2] {
            for y in 0..d[1] {
                for x in 0..d[0] {
                    let i = ((z * d[1] + y) * d[0] + x) as usize;
                    let want = if known[i] {
                        values[i]
                    } else {
                        let v = plus_apply_sticks(&known, &values, d, [x, y, z], length_limit as i32, sticks_to_use);
                        filled += usize::from(v.is_some());
                        v.unwrap_or(0)
                    };
                    mismatches += usize::from(got[i] != want) + usize::from(got_without_near[i] != want);
                }
            }
        }
        prop_assert_eq!(mismatches, 0, "voxels differing from PLUS ({} holes filled by PLUS)", filled);
    }

    #[test]
    fn near_known_equals_a_brute_force_search((dims, cells) in volume(), reach in 0u32..6) {
        let known: Vec<bool> = cells.iter().map(|c| c.0).collect();
        let near = near_known(known.clone(), dims, reach);
        let d = dims.map(|x| x as i32);
        let r = reach as i32;
        let mut mismatches = 0usize;
        for z in 0..d[2] {
            for y in 0..d[1] {
                for x in 0..d[0] {
                    let mut any = false;
                    for zz in (z - r).max(0)..=(z + r).min(d[2] - 1) {
                        for yy in (y - r).max(0)..=(y + r).min(d[1] - 1) {
                            for xx in (x - r).max(0)..=(x + r).min(d[0] - 1) {
                                any |= known[((zz * d[1] + yy) * d[0] + xx) as usize];
                            }
                        }
                    }
                    mismatches += usize::from(near[((z * d[1] + y) * d[0] + x) as usize] != any);
                }
            }
        }
        prop_assert_eq!(mismatches, 0, "voxels whose nearness differs");
    }
}
