//! The CPU backend's parallel paste and the GPU's sorted paste (its kernels' CPU mirrors) against PLUS's
//! literal sequential paster (`compound_sequential`, the loop of PLUS's `vtkIGSIOPasteSliceIntoVolume`
//! in the engine's fixed point): on random frames, poses, masks, pixel-rejection thresholds and slab
//! splits, every voxel's grey value and accumulation are identical; the order-free MEAN's sums of the
//! CPU backend's walk equal the `compound_sum` kernel's mirror's; the CPU walk is checked in both its
//! compilations (the clone chosen for this CPU, AVX2 where it has it, and the portable one); and a
//! whole compounding run gives the same bytes on 1, 2 and 4 threads.

#![allow(clippy::unwrap_used, missing_docs)]

use std::sync::atomic::{AtomicU32, Ordering};

use marus_engine::compound::mask::row_table;
use marus_engine::compound::params::splat_frame;
use marus_engine::compound::{
    BackendChoice, CompoundConfig, Compounder, CompounderOptions, Compounding, FanMask, HoleFillingElement,
    Method, PixelMask, PlusOptimization,
};
use marus_engine::cpu::clones::Build;
use marus_engine::cpu::compound_splat::compound_sequential;
use marus_engine::cpu::compound_sum::compound_sum;
use marus_engine::cpu::paste::{PasteScratch, paste_frame, paste_frames, sum_frame};
use marus_engine::cpu::sorted_paste::{SortBuffers, paste_sorted};
use marus_engine::layout::{SUBTRACT_FLAG, SplatParams};
use marus_engine::{GrayImage, TrackedFrame, VolumeGeometry};
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

const DIMS: [u32; 3] = [28, 24, 20];

fn methods() -> impl Strategy<Value = (Method, Compounding)> {
    (
        prop_oneof![Just(Method::Nearest), Just(Method::Linear)],
        prop_oneof![
            Just(Compounding::Mean),
            Just(Compounding::Maximum),
            Just(Compounding::Latest)
        ],
    )
}

/// A frame pose that crosses the volume: random rotation, a centre inside the box, 0.05-0.4 voxels per
/// pixel (pixels finer than voxels, as in real sweeps, up to nearly one voxel per 2 pixels).
fn pose() -> impl Strategy<Value = Matrix4<f64>> {
    (
        (-3.2f64..3.2, -1.6f64..1.6, -3.2f64..3.2),
        (4.0f64..24.0, 4.0f64..20.0, 3.0f64..17.0),
        0.05f64..0.4,
    )
        .prop_map(|((r, p, y), (tx, ty, tz), scale)| {
            let rotation = UnitQuaternion::from_euler_angles(r, p, y);
            let centre = Isometry3::from_parts(Translation3::new(tx, ty, tz), rotation).to_homogeneous();
            // Image centre at the pose's origin.
            let to_centre = Matrix4::new_translation(&Vector3::new(-20.0 * scale, -15.0 * scale, 0.0));
            centre * to_centre * Matrix4::new_nonuniform_scaling(&Vector3::new(scale, scale, 1.0))
        })
}

fn mask() -> impl Strategy<Value = (PixelMask, PlusOptimization)> {
    (
        any::<bool>(),
        any::<bool>(),
        prop_oneof![Just(None), (1u8..120).prop_map(Some)],
        prop_oneof![Just(PlusOptimization::Full), Just(PlusOptimization::None)],
    )
        .prop_map(|(clip, fan, reject, optimization)| {
            let mask = PixelMask {
                clip_rectangle: clip.then_some(([3, 2], [30, 24])),
                fan: fan.then_some(FanMask {
                    angles_deg: [-35.0, 40.0],
                    origin_px: [20.0, -4.0],
                    radius_start_px: 6.0,
                    radius_stop_px: 32.0,
                }),
                pixel_rejection_threshold: reject.map(f64::from),
            };
            (mask, optimization)
        })
}

fn params_of(volume_from_image: &Matrix4<f64>, config: &CompoundConfig) -> Option<SplatParams> {
    splat_frame(volume_from_image, DIMS, [40, 30, 0, 0], config)
        .ok()
        .map(|f| f.params)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    /// Three frames pasted one after the other into a split volume (one slab boundary at `split`):
    /// the parallel paste (frame by frame, and the three as one batch), the sorted paste and PLUS's
    /// sequential loop agree on every state, byte for byte.
    #[test]
    fn parallel_and_sorted_pastes_equal_plus_sequential_paste(
        (method, compounding) in methods(),
        (mask, optimization) in mask(),
        poses in prop::collection::vec(pose(), 3),
        pixels in prop::collection::vec(any::<u8>(), 40 * 30),
        split in 1u32..19,
    ) {
        let config = CompoundConfig {
            method,
            compounding,
            mask,
            optimization,
            ..CompoundConfig::default()
        };
        let rows = row_table(&config.mask, optimization, 40, 30);
        let pool = marus_engine::backend::pack_pixels(&pixels);
        let bytes: &[u8] = bytemuck::cast_slice(&pool);
        let plane = (DIMS[0] * DIMS[1]) as usize;
        let mut scratch = PasteScratch::default();
        // Every pixel pasted twice (both row segments) with 8 corners bounds one frame's contributions.
        let sort_buffers = SortBuffers::new(40 * 30 * 2 * 8);
        let mut touched = 0;
        for slab in [[0, split], [split, DIMS[2]]] {
            let n = (slab[1] - slab[0]) as usize * plane;
            let mut sequential = vec![0u32; n];
            let zeroed = || (0..n).map(|_| AtomicU32::new(0)).collect::<Vec<_>>();
            let (parallel, portable, batched, sorted, key) = (zeroed(), zeroed(), zeroed(), zeroed(), zeroed());
            // The order-free sums: the owner-per-voxel walk against the `compound_sum` kernel's mirror,
            // adding every frame and then taking the first out again.
            let (kernel_weighted, kernel_weight) = (zeroed(), zeroed());
            let walks = [(Build::ForThisCpu, zeroed(), zeroed()), (Build::Portable, zeroed(), zeroed())];
            let mut placed = Vec::new();
            for pose in &poses {
                let Some(mut p) = params_of(pose, &config) else { continue };
                p.slab = [slab[0], slab[1], 0, 0];
                // PLUS's loop with PLUS's own rejection threshold: the parameters may raise it where
                // that provably changes nothing (trilinear MAXIMUM's 0-valued pixels).
                let mut plus = p;
                plus.mode[2] = config.mask.reject_below();
                compound_sequential(&plus, &pool, &rows, &mut sequential);
                paste_frame(&p, bytes, &rows, &parallel, &mut scratch, Build::ForThisCpu);
                paste_frame(&p, bytes, &rows, &portable, &mut scratch, Build::Portable);
                paste_sorted(&p, &pool, &rows, &key, &sorted, &sort_buffers);
                placed.push(p);
            }
            paste_frames(&placed, bytes, &rows, &batched, &mut scratch, Build::ForThisCpu);
            let mut sum_passes = placed.clone();
            if let Some(first) = placed.first() {
                let mut out = *first;
                out.mode[3] |= SUBTRACT_FLAG;
                sum_passes.push(out);
            }
            for p in &sum_passes {
                compound_sum(p, &pool, &rows, &kernel_weighted, &kernel_weight);
                for (build, walk_weighted, walk_weight) in &walks {
                    sum_frame(p, bytes, &rows, walk_weighted, walk_weight, &mut scratch, *build);
                }
            }
            let load = |v: &[AtomicU32]| v.iter().map(|a| a.load(Ordering::Relaxed)).collect::<Vec<_>>();
            for (build, walk_weighted, walk_weight) in &walks {
                for (name, kernel, walk) in [("weight", &kernel_weight, walk_weight), ("weighted", &kernel_weighted, walk_weighted)] {
                    let differing = load(kernel).iter().zip(&load(walk)).filter(|(a, b)| a != b).count();
                    prop_assert_eq!(differing, 0, "order-free {} ({:?}): {:?} slab {:?}", name, build, method, slab);
                }
            }
            touched += sequential.iter().filter(|s| **s != 0).count();
            let differing = sequential.iter().zip(&load(&parallel)).filter(|(a, b)| a != b).count();
            prop_assert_eq!(differing, 0, "parallel: {:?}/{:?} slab {:?}", method, compounding, slab);
            let differing = sequential.iter().zip(&load(&batched)).filter(|(a, b)| a != b).count();
            prop_assert_eq!(differing, 0, "parallel, frames as one batch: {:?}/{:?} slab {:?}", method, compounding, slab);
            let differing = sequential.iter().zip(&load(&portable)).filter(|(a, b)| a != b).count();
            prop_assert_eq!(differing, 0, "parallel, portable build: {:?}/{:?} slab {:?}", method, compounding, slab);
            let differing = sequential.iter().zip(&load(&sorted)).filter(|(a, b)| a != b).count();
            prop_assert_eq!(differing, 0, "sorted: {:?}/{:?} slab {:?}", method, compounding, slab);
            // The sorted paste leaves its keys cleared for the next frame.
            prop_assert!(load(&key).iter().all(|k| *k == 0));
        }
        // Most random poses reach the box; the agreement above must not be an empty one overall.
        prop_assume!(touched > 0);
    }
}

/// A tilted sweep through the box, 60 frames of 90 x 70 pixels.
fn sweep() -> Vec<TrackedFrame> {
    (0..60)
        .map(|i| {
            let z = 2.0 + 0.25 * f64::from(i);
            let rotation = UnitQuaternion::from_euler_angles(0.3 * (f64::from(i) * 0.3).sin(), 0.1, 0.05);
            let pose = Isometry3::from_parts(Translation3::new(1.0, 0.5, z), rotation).to_homogeneous();
            let reference_from_image = pose * Matrix4::new_nonuniform_scaling(&Vector3::new(0.2, 0.2, 1.0));
            let pixels: Vec<u8> = (0..90 * 70).map(|k| ((k * 37 + i * 11) % 251) as u8).collect();
            TrackedFrame::new(GrayImage::new(90, 70, pixels).unwrap(), reference_from_image, 0.0)
        })
        .collect()
}

fn states_on(threads: usize, frames: &[TrackedFrame], config: &CompoundConfig) -> (Vec<u32>, Vec<u8>) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let geometry =
            VolumeGeometry::new(Vector3::new(0.0, 0.0, 0.0), Vector3::repeat(0.3), [70, 60, 60]).unwrap();
        let options = CompounderOptions {
            backend: BackendChoice::Cpu,
            ..CompounderOptions::default()
        };
        let mut c = Compounder::new(geometry, config.clone(), options).unwrap();
        for f in frames {
            c.add_frame(f).unwrap();
        }
        let states = c.states().unwrap();
        (states, c.snapshot().unwrap().voxels)
    })
}

/// The CPU backend is deterministic at every thread count: 1, 2 and 4 threads give the same states and
/// the same hole-filled volume, for each method and compounding rule.
#[test]
fn one_two_and_four_threads_give_identical_bytes() {
    let frames = sweep();
    for method in [Method::Nearest, Method::Linear] {
        for compounding in [Compounding::Mean, Compounding::Maximum, Compounding::Latest] {
            let config = CompoundConfig {
                method,
                compounding,
                hole_filling: vec![HoleFillingElement::Stick {
                    length_limit: 9,
                    sticks_to_use: 1,
                }],
                ..CompoundConfig::default()
            };
            let (one, one_volume) = states_on(1, &frames, &config);
            let touched = one.iter().filter(|s| **s != 0).count();
            assert!(
                touched > 10_000,
                "{method:?}/{compounding:?}: {touched} voxels touched"
            );
            for threads in [2, 4] {
                let (states, volume) = states_on(threads, &frames, &config);
                let differing = one.iter().zip(&states).filter(|(a, b)| a != b).count();
                assert_eq!(differing, 0, "{method:?}/{compounding:?}: {threads} threads vs 1");
                let differing = one_volume.iter().zip(&volume).filter(|(a, b)| a != b).count();
                assert_eq!(
                    differing, 0,
                    "{method:?}/{compounding:?}: volume on {threads} threads vs 1"
                );
            }
        }
    }
}
