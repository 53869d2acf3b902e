//! Compounding engine: parity of the CPU and GPU backends on every kernel, exactness of the leader
//! gather against PLUS's sequential paste, and measured properties on synthetic sweeps of a known
//! phantom (a bright sphere in a darker box).
//!
//! GPU tests run on whatever wgpu adapter exists (lavapipe here and in CI); they skip with a printed
//! reason only when there is none and `MARUS_REQUIRE_GPU` is unset. On a parity failure both volumes
//! and their difference are written to a temp dir whose path is printed.

#![allow(clippy::unwrap_used, clippy::too_many_lines, missing_docs)]

mod support;

use std::sync::atomic::AtomicU32;

use marus_engine::backend::unpack_slabs;
use marus_engine::compound::fill::FillTable;
use marus_engine::compound::mask::row_table;
use marus_engine::compound::params::splat_frame;
use marus_engine::compound::{
    Accumulation, BackendChoice, CompoundConfig, Compounder, CompounderOptions, Compounding, FanMask,
    HoleFillingElement, Method, PixelMask, PlusOptimization,
};
use marus_engine::cpu::fill_holes::{SlabStates, fill_holes};
use marus_engine::cpu::resolve_states::resolve_states;
use marus_engine::cpu::{compound_elect, compound_splat};
use marus_engine::layout::{FillParams, SplatParams, VnnParams};
use marus_engine::{GrayImage, TrackedFrame, Volume, VolumeGeometry};
use nalgebra::{Isometry3, Matrix4, Translation3, UnitQuaternion, Vector3};
use support::gpu_available;

const SPHERE_CENTRE_MM: [f64; 3] = [12.0, 10.0, 10.0];
const SPHERE_RADIUS_MM: f64 = 5.0;
const PIXEL_MM: f64 = 0.2;
const IMAGE_W: u32 = 120;
const IMAGE_H: u32 = 100;

/// Phantom grey value at a point: 200 inside the sphere, a 40..80 texture outside.
fn phantom(p: Vector3<f64>) -> u8 {
    let c = Vector3::from(SPHERE_CENTRE_MM);
    if (p - c).norm() <= SPHERE_RADIUS_MM {
        200
    } else {
        (40.0 + 40.0 * (0.5 + 0.5 * (p.x * 1.3).sin() * (p.y * 0.7).cos())) as u8
    }
}

/// A frame in the plane z = `z_mm` (slightly tilted), imaging the phantom.
fn frame_at(z_mm: f64, tilt_rad: f64) -> TrackedFrame {
    let rotation = UnitQuaternion::from_euler_angles(tilt_rad, 0.5 * tilt_rad, 0.1);
    let pose = Isometry3::from_parts(Translation3::new(0.5, -0.5, z_mm), rotation).to_homogeneous();
    let scale = Matrix4::new_nonuniform_scaling(&Vector3::new(PIXEL_MM, PIXEL_MM, 1.0));
    let reference_from_image = pose * scale;
    let pixels: Vec<u8> = (0..IMAGE_H)
        .flat_map(|y| (0..IMAGE_W).map(move |x| (x, y)))
        .map(|(x, y)| {
            let p = reference_from_image * nalgebra::Vector4::new(f64::from(x), f64::from(y), 0.0, 1.0);
            phantom(p.xyz())
        })
        .collect();
    TrackedFrame::new(
        GrayImage::new(IMAGE_W, IMAGE_H, pixels).unwrap(),
        reference_from_image,
        0.0,
    )
}

fn sweep(spacing_mm: f64, count: usize, tilt_rad: f64) -> Vec<TrackedFrame> {
    (0..count)
        .map(|i| frame_at(2.0 + spacing_mm * i as f64, tilt_rad * (i as f64 * 0.7).sin()))
        .collect()
}

fn geometry(spacing_mm: f64) -> VolumeGeometry {
    let dims = [
        (24.0 / spacing_mm) as u32,
        (20.0 / spacing_mm) as u32,
        (18.0 / spacing_mm) as u32,
    ];
    VolumeGeometry::new(Vector3::new(0.0, -1.0, 1.0), Vector3::repeat(spacing_mm), dims).unwrap()
}

fn backends(test: &str) -> Vec<BackendChoice> {
    let mut b = vec![BackendChoice::Cpu];
    if gpu_available(test) {
        b.push(BackendChoice::Gpu);
    }
    b
}

fn run(
    frames: &[TrackedFrame],
    geometry: &VolumeGeometry,
    config: &CompoundConfig,
    backend: BackendChoice,
    max_binding: Option<u64>,
) -> (Volume, Vec<u32>, Compounder) {
    let options = CompounderOptions {
        backend,
        max_binding_bytes: max_binding,
        ..CompounderOptions::default()
    };
    let mut c = Compounder::new(geometry.clone(), config.clone(), options).unwrap();
    for f in frames {
        c.add_frame(f).unwrap();
    }
    let v = c.snapshot().unwrap();
    let s = c.states().unwrap();
    (v, s, c)
}

/// The mirror of the GPU's resolve run on `states` as one slab: `fill_holes`, or `resolve_states`
/// when there are no hole-filling elements.
fn mirror_fill(states: &[u32], dims: [u32; 3], config: &CompoundConfig) -> Vec<u8> {
    let table = FillTable::new(&config.hole_filling);
    let words = states.len().div_ceil(4);
    let p = FillParams {
        dims: [dims[0], dims[1], dims[2], 0],
        slab: [0, dims[2], 0, dims[2]],
        counts: [table.elements.len() as u32, words as u32, 0, 0],
    };
    let view = SlabStates {
        prev: &[],
        cur: states,
        next: &[],
    };
    let mut out = vec![0u32; words];
    if table.elements.is_empty() {
        resolve_states(&p, states, &mut out);
    } else {
        fill_holes(&p, &view, &table.elements, &table.weights, None, &mut out);
    }
    unpack_slabs(&[out], &[states.len()])
}

/// Writes both volumes and their difference when they differ; returns the directory.
fn dump(name: &str, a: &Volume, b: &Volume) -> String {
    let dir = std::env::temp_dir().join(format!("marus-parity-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let diff = Volume {
        geometry: a.geometry.clone(),
        voxels: a
            .voxels
            .iter()
            .zip(&b.voxels)
            .map(|(x, y)| x.abs_diff(*y))
            .collect(),
    };
    let opts = marus_engine::io::VolumeWriteOptions::default();
    for (file, v) in [("cpu.mha", a), ("gpu.mha", b), ("difference.mha", &diff)] {
        marus_engine::io::write_volume(&dir.join(file), v, opts).unwrap();
    }
    dir.display().to_string()
}

/// The largest grey-level difference between two volumes of the same lattice.
fn max_grey_difference(a: &Volume, b: &Volume) -> u8 {
    a.voxels
        .iter()
        .zip(&b.voxels)
        .map(|(x, y)| x.abs_diff(*y))
        .max()
        .unwrap_or(0)
}

fn holes(states: &[u32]) -> usize {
    states
        .iter()
        .filter(|s| marus_engine::layout::state_acc(**s) == 0)
        .count()
}

#[test]
fn leader_gather_equals_plus_sequential_paste() {
    // One oblique frame, every method and compounding rule: the parallel gather must reproduce the
    // sequential PLUS loop bit for bit (grey value and accumulation of every voxel).
    let g = geometry(0.5);
    let frame = frame_at(9.0, 0.4);
    let mut compared = 0;
    for method in [Method::Nearest, Method::Linear] {
        for compounding in [Compounding::Mean, Compounding::Maximum, Compounding::Latest] {
            let config = CompoundConfig {
                method,
                compounding,
                ..CompoundConfig::default()
            };
            let volume_from_image = g.volume_from_reference() * frame.reference_from_image;
            let rows = row_table(&config.mask, PlusOptimization::Full, IMAGE_W, IMAGE_H);
            let image = [IMAGE_W, IMAGE_H, 0, 0];
            let mut p: SplatParams = splat_frame(&volume_from_image, g.dims, image, &config)
                .unwrap()
                .params;
            p.slab = [0, g.dims[2], 0, 0];
            let pool = marus_engine::backend::pack_pixels(frame.image.pixels());
            let n = g.voxel_count() as usize;
            // Two passes of the same frame so that MEAN's recurrence starts from non-zero states.
            let mut sequential = vec![0u32; n];
            compound_splat::compound_sequential(&p, &pool, &rows, &mut sequential);
            compound_splat::compound_sequential(&p, &pool, &rows, &mut sequential);
            let leader: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
            let state: Vec<AtomicU32> = (0..n).map(|_| AtomicU32::new(0)).collect();
            for _ in 0..2 {
                compound_elect::compound_elect(&p, &pool, &rows, &leader);
                compound_splat::compound_splat(&p, &pool, &rows, &leader, &state);
            }
            let gathered: Vec<u32> = state
                .iter()
                .map(|a| a.load(std::sync::atomic::Ordering::Relaxed))
                .collect();
            let touched = sequential.iter().filter(|s| **s != 0).count();
            let differing = sequential.iter().zip(&gathered).filter(|(a, b)| a != b).count();
            println!("{method:?}/{compounding:?}: {touched} voxels touched, {differing} differ");
            assert!(
                touched > 1000,
                "{method:?}/{compounding:?}: the frame must reach the volume"
            );
            assert_eq!(
                differing, 0,
                "{method:?}/{compounding:?}: gather differs from PLUS's sequential paste"
            );
            compared += 1;
        }
    }
    assert_eq!(compared, 6);
}

/// A small xorshift generator: the GPU parity test below draws its frames and poses from a fixed seed,
/// so that a failure reproduces.
struct Xorshift(u64);

impl Xorshift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Random `size` frames at random poses, any orientation, through a 28 x 24 x 60 box of 1 mm voxels,
/// `scale` voxels per pixel.
fn random_frames(seed: u64, count: usize, size: [u32; 2], scale: [f64; 2]) -> Vec<TrackedFrame> {
    let mut rng = Xorshift(seed);
    (0..count)
        .map(|_| {
            let rotation = UnitQuaternion::from_euler_angles(
                rng.uniform(-3.2, 3.2),
                rng.uniform(-1.6, 1.6),
                rng.uniform(-3.2, 3.2),
            );
            let centre = Translation3::new(
                rng.uniform(4.0, 24.0),
                rng.uniform(4.0, 20.0),
                rng.uniform(4.0, 56.0),
            );
            let scale = rng.uniform(scale[0], scale[1]);
            let half = [f64::from(size[0]) / 2.0 * scale, f64::from(size[1]) / 2.0 * scale];
            let to_centre = Matrix4::new_translation(&Vector3::new(-half[0], -half[1], 0.0));
            let reference_from_image = Isometry3::from_parts(centre, rotation).to_homogeneous()
                * to_centre
                * Matrix4::new_nonuniform_scaling(&Vector3::new(scale, scale, 1.0));
            let pixels: Vec<u8> = (0..size[0] * size[1]).map(|_| (rng.next() >> 56) as u8).collect();
            TrackedFrame::new(
                GrayImage::new(size[0], size[1], pixels).unwrap(),
                reference_from_image,
                0.0,
            )
        })
        .collect()
}

#[test]
fn gpu_sorted_paste_and_leader_gather_equal_the_cpu_paste() {
    // The GPU's PLUS-mode splat is the sorted paste (sort_count, sort_scan, sort_scatter, sort_apply),
    // or the leader gather where a frame's contribution lists would not fit a binding or, on a
    // software adapter, where a voxel's run could exceed llvmpipe's loop cap. Both must give the CPU
    // backend's states, which are PLUS's literal paste loop's (compound_paste.rs), on random frames and
    // poses, for every method and compounding rule, with and without a fan and a rejection threshold
    // (PLUS's optimised paster pastes some fan pixels twice). Small frames (40 x 30) go through
    // several slabs; large ones (200 x 150, up to 150 pixels per voxel) spread each voxel's
    // contributions over many workgroups, so that they arrive out of paste order.
    if !gpu_available("gpu_sorted_paste_and_leader_gather_equal_the_cpu_paste") {
        return;
    }
    let g = VolumeGeometry::new(Vector3::zeros(), Vector3::repeat(1.0), [28, 24, 60]).unwrap();
    let small = random_frames(0x9E37_79B9_7F4A_7C15, 24, [40, 30], [0.05, 0.4]);
    let large = random_frames(0x2545_F491_4F6C_DD1D, 6, [200, 150], [0.08, 0.2]);
    // 80 kB slabs hold a whole small frame's lists; 3 kB ones (one z-plane) do not (the gather).
    let (sorted_binding, gather_binding) = (80_000, 3_000);
    let (mut sorted_splats, mut gathered_splats) = (0, 0);
    for method in [Method::Nearest, Method::Linear] {
        for compounding in [Compounding::Mean, Compounding::Maximum, Compounding::Latest] {
            for fan in [false, true] {
                let mask = PixelMask {
                    clip_rectangle: None,
                    fan: fan.then_some(FanMask {
                        angles_deg: [-35.0, 40.0],
                        origin_px: [20.0, -4.0],
                        radius_start_px: 6.0,
                        radius_stop_px: 32.0,
                    }),
                    pixel_rejection_threshold: fan.then_some(40.0),
                };
                let config = CompoundConfig {
                    method,
                    compounding,
                    accumulation: Accumulation::Plus,
                    mask,
                    optimization: PlusOptimization::Full,
                    ..CompoundConfig::default()
                };
                let name = format!("{method:?}/{compounding:?}/fan {fan}");
                let mut check = |frames: &[TrackedFrame], binding: Option<u64>, what: &str, reach: usize| {
                    let (_, cpu, _) = run(frames, &g, &config, BackendChoice::Cpu, binding);
                    let (_, gpu, c) = run(frames, &g, &config, BackendChoice::Gpu, binding);
                    let splats = c.stats().dispatches;
                    let gathered = c.stats().gathered_splats;
                    sorted_splats += splats - gathered;
                    gathered_splats += gathered;
                    let touched = cpu.iter().filter(|s| **s != 0).count();
                    let differing = cpu.iter().zip(&gpu).filter(|(a, b)| a != b).count();
                    println!(
                        "{name}, {what}: {} slabs, {splats} splats ({gathered} gathered), {touched} voxels touched, {differing} differ",
                        c.slabs().len()
                    );
                    assert!(
                        touched > reach,
                        "{name}, {what}: the frames must reach the volume"
                    );
                    assert_eq!(
                        differing, 0,
                        "{name}, {what}: GPU paste differs from the CPU paste"
                    );
                    (c.slabs().len(), gathered)
                };
                // The fan (sized for the small frames) leaves few voxels to the large ones.
                let (slabs, _) = check(&small, Some(sorted_binding), "small frames", 500);
                assert!(slabs >= 3, "{name}: {slabs} slabs");
                let (_, gathered) = check(&small, Some(gather_binding), "small frames, tiny slabs", 500);
                assert!(gathered > 0, "{name}: the gather ran");
                check(&large, None, "large frames", 20);
            }
        }
    }
    println!("{sorted_splats} splats sorted, {gathered_splats} gathered");
    assert!(sorted_splats > 300, "the sorted paste ran");
}

#[test]
fn hole_filling_past_the_software_loop_cap_is_done_on_the_host() {
    // llvmpipe leaves every loop of an invocation once 65535 iterations are spent; large hole-filling
    // elements in series can need more in one fill_holes invocation. On a software adapter the GPU
    // backend then fills on the host with the CPU backend's exact filling (the same bytes as the CPU
    // backend); on hardware the kernel runs (within a grey level).
    use marus_engine::gpu::{GpuKernels, fill_holes_iterations};
    let plus_table = FillTable::new(&[HoleFillingElement::Stick {
        length_limit: 9,
        sticks_to_use: 1,
    }]);
    let large = vec![
        HoleFillingElement::Stick {
            length_limit: 64,
            sticks_to_use: 3,
        },
        HoleFillingElement::NearestNeighbor {
            size: 15,
            min_known_ratio: 0.0,
        },
        HoleFillingElement::Gaussian {
            size: 15,
            stdev: 2.0,
            min_known_ratio: 0.0,
        },
        HoleFillingElement::DistanceWeightInverse {
            size: 15,
            min_known_ratio: 0.0,
        },
    ];
    let large_table = FillTable::new(&large);
    println!(
        "worst-case fill_holes loop iterations: PLUS's STICK 9 {}, the large table {}",
        fill_holes_iterations(&plus_table.elements),
        fill_holes_iterations(&large_table.elements)
    );
    assert!(fill_holes_iterations(&plus_table.elements) < 65535 / 10);
    assert!(fill_holes_iterations(&large_table.elements) > 65535);
    if !gpu_available("hole_filling_past_the_software_loop_cap_is_done_on_the_host") {
        return;
    }
    let software = GpuKernels::new().unwrap().is_software();
    let g = geometry(0.6);
    // A sparse sweep (frames 2.2 mm apart), so that the elements search far.
    let frames = sweep(2.2, 5, 0.2);
    let config = CompoundConfig {
        method: Method::Nearest,
        accumulation: Accumulation::Plus,
        hole_filling: large,
        ..CompoundConfig::default()
    };
    let (cpu, _, _) = run(&frames, &g, &config, BackendChoice::Cpu, None);
    let (gpu, _, _) = run(&frames, &g, &config, BackendChoice::Gpu, None);
    let differing = cpu.voxels.iter().zip(&gpu.voxels).filter(|(a, b)| a != b).count();
    let max_grey = max_grey_difference(&cpu, &gpu);
    let filled = cpu.voxels.iter().filter(|v| **v != 0).count();
    println!("software adapter {software}: {filled} non-zero voxels, {differing} differ, max {max_grey}");
    assert!(filled > 10_000, "the elements fill the sparse sweep");
    if software {
        assert_eq!(differing, 0, "filled on the host: the CPU backend's bytes");
    } else {
        assert!(max_grey <= 1, "the GPU kernel: within a grey level");
    }
}

fn hole_filling_variants() -> Vec<(&'static str, Vec<HoleFillingElement>)> {
    vec![
        ("none", vec![]),
        (
            "stick",
            vec![HoleFillingElement::Stick {
                length_limit: 5,
                sticks_to_use: 2,
            }],
        ),
        (
            "nearest",
            vec![HoleFillingElement::NearestNeighbor {
                size: 5,
                min_known_ratio: 0.1,
            }],
        ),
        (
            "gaussian",
            vec![HoleFillingElement::Gaussian {
                size: 3,
                stdev: 1.0,
                min_known_ratio: 0.0,
            }],
        ),
        (
            "gaussian_accumulation+inverse_distance",
            vec![
                HoleFillingElement::GaussianAccumulation {
                    size: 3,
                    stdev: 0.8,
                    min_known_ratio: 0.3,
                },
                HoleFillingElement::DistanceWeightInverse {
                    size: 5,
                    min_known_ratio: 0.0,
                },
            ],
        ),
    ]
}

#[test]
fn cpu_and_gpu_agree_on_every_kernel() {
    if !gpu_available("cpu_and_gpu_agree_on_every_kernel") {
        return;
    }
    let g = geometry(0.6);
    let frames = sweep(1.1, 9, 0.3);
    let mut cases = Vec::new();
    for method in [Method::Nearest, Method::Linear] {
        for compounding in [Compounding::Mean, Compounding::Maximum, Compounding::Latest] {
            cases.push((method, compounding));
        }
    }
    cases.push((Method::VoxelNearest, Compounding::Mean));
    for (method, compounding) in cases {
        for (fill_name, hole_filling) in hole_filling_variants() {
            // Hole-filling variants on one splat method keep the test short; every method gets "none" and "stick".
            if method != Method::Nearest && !matches!(fill_name, "none" | "stick") {
                continue;
            }
            let config = CompoundConfig {
                method,
                compounding,
                hole_filling,
                vnn_max_distance_mm: 0.8,
                ..CompoundConfig::default()
            };
            let (cpu, cpu_states, _) = run(&frames, &g, &config, BackendChoice::Cpu, None);
            let (gpu, gpu_states, _) = run(&frames, &g, &config, BackendChoice::Gpu, None);
            let state_diffs = cpu_states.iter().zip(&gpu_states).filter(|(a, b)| a != b).count();
            let max_grey = max_grey_difference(&cpu, &gpu);
            let name = format!("{method:?}-{compounding:?}-{fill_name}");
            let where_dumped = if state_diffs != 0 || max_grey > 1 {
                dump(&name, &cpu, &gpu)
            } else {
                String::new()
            };
            assert!(
                state_diffs == 0 && max_grey <= 1,
                "{name}: {state_diffs} voxel states differ, max grey difference {max_grey}; volumes in {where_dumped}"
            );
            // The GPU's resolve and hole filling are their CPU mirrors', to the bit (the CPU backend fills in PLUS's
            // f64 arithmetic instead, hence the one grey level above).
            let mirrored = mirror_fill(&gpu_states, g.dims, &config);
            let mirror_diffs = mirrored.iter().zip(&gpu.voxels).filter(|(a, b)| a != b).count();
            assert_eq!(
                mirror_diffs, 0,
                "{name}: GPU hole filling differs from its mirror"
            );
            let filled = cpu.voxels.iter().filter(|v| **v != 0).count();
            println!("{name}: states identical, max grey difference {max_grey}, {filled} non-zero voxels");
        }
    }
}

#[test]
fn sphere_reconstructs_within_a_tenth_of_a_millimetre() {
    // Dense sweep (0.3 mm apart) at 0.5 mm voxels: the volume of voxels above 128 gives the sphere's
    // radius; the phantom's is 5 mm.
    let g = geometry(0.5);
    let frames = sweep(0.3, 50, 0.05);
    let config = CompoundConfig {
        hole_filling: vec![HoleFillingElement::Stick {
            length_limit: 5,
            sticks_to_use: 1,
        }],
        ..CompoundConfig::default()
    };
    for backend in backends("sphere_reconstructs_within_a_tenth_of_a_millimetre") {
        let (v, _, c) = run(&frames, &g, &config, backend, None);
        let bright = v.voxels.iter().filter(|x| **x > 128).count() as f64;
        let radius = (3.0 * bright * 0.125 / (4.0 * std::f64::consts::PI)).cbrt();
        println!(
            "{}: sphere radius {radius:.3} mm (phantom {SPHERE_RADIUS_MM} mm)",
            c.backend_info()
        );
        assert!((radius - SPHERE_RADIUS_MM).abs() < 0.1, "radius {radius} mm");
        // Centre of mass of the bright voxels, mm.
        let mut centre = Vector3::zeros();
        for (i, x) in v.voxels.iter().enumerate() {
            if *x > 128 {
                let [nx, ny, _] = g.dims;
                let (ii, jj, kk) = (
                    i % nx as usize,
                    (i / nx as usize) % ny as usize,
                    i / (nx * ny) as usize,
                );
                centre += g.voxel_centre_mm(ii as f64, jj as f64, kk as f64);
            }
        }
        let error = (centre / bright - Vector3::from(SPHERE_CENTRE_MM)).norm();
        println!("  centre error {error:.3} mm");
        assert!(error < 0.1, "centre off by {error} mm");
    }
}

#[test]
fn vnn_fills_a_sparse_sweep_where_pnn_leaves_holes_and_hole_filling_closes_them() {
    let g = geometry(0.5);
    let frames = sweep(1.5, 10, 0.0);
    // Voxels between the first and last frame plane and inside the image footprint.
    let inside: Vec<usize> = (0..g.voxel_count() as usize)
        .filter(|&i| {
            let [nx, ny, _] = g.dims;
            let (ii, jj, kk) = (
                i % nx as usize,
                (i / nx as usize) % ny as usize,
                i / (nx * ny) as usize,
            );
            let p = g.voxel_centre_mm(ii as f64, jj as f64, kk as f64);
            p.z > 2.5 && p.z < 14.5 && p.x > 4.0 && p.x < 20.0 && p.y > 3.0 && p.y < 16.0
        })
        .collect();
    let count = |states: &[u32]| {
        inside
            .iter()
            .filter(|&&i| marus_engine::layout::state_acc(states[i]) == 0)
            .count()
    };
    for backend in backends("vnn_fills_a_sparse_sweep") {
        let pnn = CompoundConfig::default();
        let vnn = CompoundConfig {
            method: Method::VoxelNearest,
            vnn_max_distance_mm: 1.0,
            ..CompoundConfig::default()
        };
        let (_, pnn_states, _) = run(&frames, &g, &pnn, backend, None);
        let (vnn_volume, vnn_states, _) = run(&frames, &g, &vnn, backend, None);
        let (pnn_holes, vnn_holes) = (count(&pnn_states), count(&vnn_states));
        println!(
            "{backend:?}: {} voxels in the swept region: PNN leaves {pnn_holes} holes, VNN {vnn_holes}",
            inside.len()
        );
        assert!(
            pnn_holes * 2 > inside.len(),
            "PNN should leave most voxels of a 1.5 mm sweep empty"
        );
        assert_eq!(
            vnn_holes, 0,
            "VNN must leave no hole when frames are 1.5 mm apart and the reach is 1 mm"
        );
        assert!(holes(&vnn_states) < holes(&pnn_states));
        // VNN values are the phantom's: the sphere centre voxel is bright.
        let c = Vector3::from(SPHERE_CENTRE_MM);
        let centre = g.volume_from_reference() * c.push(1.0);
        let index = g.index(
            centre.x.round() as u32,
            centre.y.round() as u32,
            centre.z.round() as u32,
        );
        assert_eq!(vnn_volume.voxels[index], 200);

        // Hole filling on the PNN result: NEAREST_NEIGHBOR (size 5) reaches 1 voxel.. 2 voxels away,
        // STICK (length 5) bridges the 3-voxel gaps between frames.
        let filled = CompoundConfig {
            hole_filling: vec![HoleFillingElement::Stick {
                length_limit: 5,
                sticks_to_use: 1,
            }],
            ..CompoundConfig::default()
        };
        let (v, _, _) = run(&frames, &g, &filled, backend, None);
        let remaining = inside.iter().filter(|&&i| v.voxels[i] == 0).count();
        println!(
            "  STICK(5) fills {} of {pnn_holes} holes ({remaining} left)",
            pnn_holes - remaining
        );
        assert!(
            remaining * 20 < pnn_holes,
            "STICK must fill at least 95% of the holes"
        );
    }
}

#[test]
fn segment_correction_restores_the_true_sweep_without_reuploading_frames() {
    let g = geometry(0.5);
    let frames = sweep(0.4, 30, 0.1);
    // The object moved by a known rigid motion after frame 15; the tracker saw the frames in the
    // moved object's space, so segment 1's recorded poses are off by `segment_from_reference`.
    let reference_from_segment = Isometry3::from_parts(
        Translation3::new(1.5, -0.8, 0.6),
        UnitQuaternion::from_euler_angles(0.05, -0.03, 0.08),
    );
    let recorded: Vec<TrackedFrame> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut f = f.clone();
            if i >= 15 {
                f.segment = 1;
                f.reference_from_image =
                    reference_from_segment.inverse().to_homogeneous() * f.reference_from_image;
            }
            f
        })
        .collect();
    for method in [Method::Nearest, Method::Linear, Method::VoxelNearest] {
        let config = CompoundConfig {
            method,
            vnn_max_distance_mm: 0.5,
            ..CompoundConfig::default()
        };
        for backend in backends("segment_correction") {
            let (truth, _, _) = run(&frames, &g, &config, backend, None);
            let (corrupted, _, mut c) = run(&recorded, &g, &config, backend, None);
            let wrong = truth
                .voxels
                .iter()
                .zip(&corrupted.voxels)
                .filter(|(a, b)| a != b)
                .count();
            let uploaded_before = c.stats().frame_bytes_uploaded;
            let uploads_before = c.stats().frame_uploads;
            c.set_segment_correction(1, reference_from_segment);
            let corrected = c.snapshot().unwrap();
            let differing = truth
                .voxels
                .iter()
                .zip(&corrected.voxels)
                .filter(|(a, b)| a != b)
                .count();
            let max_diff = max_grey_difference(&truth, &corrected);
            println!(
                "{method:?} on {}: {wrong} voxels wrong before the correction, {differing} after (max {max_diff} grey); frame bytes uploaded {} -> {}",
                c.backend_info(),
                uploaded_before,
                c.stats().frame_bytes_uploaded
            );
            assert!(wrong > 1000, "the corruption must be visible");
            // The correction is applied in f64 to the recorded pose: the fixed-point matrix can differ
            // in its last bit from the true pose's, moving a few pixels across a voxel boundary.
            assert!(
                differing * 1000 < truth.voxels.len(),
                "{differing} voxels differ after correction"
            );
            assert_eq!(
                c.stats().frame_bytes_uploaded,
                uploaded_before,
                "re-compounding must not upload frames"
            );
            assert_eq!(c.stats().frame_uploads, uploads_before);
            if config.uses_sums() {
                // Order-free: only segment 1's 15 frames leave the sums and come back, and the result is
                // exactly what compounding them with the correction from the start gives.
                assert_eq!((c.stats().replays, c.stats().frames_resummed), (0, 15));
                let options = CompounderOptions {
                    backend,
                    ..CompounderOptions::default()
                };
                let mut fresh = Compounder::new(g.clone(), config.clone(), options).unwrap();
                fresh.set_segment_correction(1, reference_from_segment);
                for f in &recorded {
                    fresh.add_frame(f).unwrap();
                }
                let fresh = fresh.snapshot().unwrap();
                let residue = fresh
                    .voxels
                    .iter()
                    .zip(&corrected.voxels)
                    .filter(|(a, b)| a != b)
                    .count();
                assert_eq!(
                    residue, 0,
                    "{method:?}: subtract + add left {residue} voxels different"
                );
            } else {
                assert_eq!(c.stats().replays, 1);
            }
        }
    }
}

#[test]
fn slabs_give_the_same_bytes_as_one_binding() {
    let g = geometry(0.5);
    let frames = sweep(0.7, 14, 0.2);
    let plane_bytes = u64::from(g.dims[0] * g.dims[1]) * 4;
    for method in [Method::Nearest, Method::Linear, Method::VoxelNearest] {
        let config = CompoundConfig {
            method,
            hole_filling: vec![HoleFillingElement::Stick {
                length_limit: 4,
                sticks_to_use: 1,
            }],
            vnn_max_distance_mm: 0.5,
            ..CompoundConfig::default()
        };
        for backend in backends("slabs") {
            let (one, one_states, c1) = run(&frames, &g, &config, backend, None);
            let (many, many_states, c) = run(&frames, &g, &config, backend, Some(plane_bytes * 5));
            assert_eq!(c1.slabs().len(), 1);
            assert!(c.slabs().len() >= 7, "{} slabs", c.slabs().len());
            let differing = one
                .voxels
                .iter()
                .zip(&many.voxels)
                .filter(|(a, b)| a != b)
                .count();
            println!(
                "{method:?} on {}: {} slabs, {differing} voxels differ",
                c.backend_info(),
                c.slabs().len()
            );
            assert_eq!(differing, 0);
            assert_eq!(one_states, many_states);
        }
    }
}

#[test]
fn two_runs_and_streaming_give_identical_bytes() {
    let g = geometry(0.5);
    let frames = sweep(0.5, 20, 0.15);
    let config = CompoundConfig {
        method: Method::Linear,
        ..CompoundConfig::default()
    };
    for backend in backends("determinism") {
        let (a, _, _) = run(&frames, &g, &config, backend, None);
        let (b, _, _) = run(&frames, &g, &config, backend, None);
        assert_eq!(a.voxels, b.voxels, "{backend:?}: two runs differ");
        // Streaming: one frame at a time with live snapshots in between gives the batch result.
        let options = CompounderOptions {
            backend,
            batch_frames: 1,
            ..CompounderOptions::default()
        };
        let mut c = Compounder::new(g.clone(), config.clone(), options).unwrap();
        let mut grew = 0;
        let mut last = 0;
        for (i, f) in frames.iter().enumerate() {
            c.add_frame(f).unwrap();
            if i % 5 == 4 {
                let snapshot = c.snapshot().unwrap();
                let nonzero = snapshot.voxels.iter().filter(|v| **v != 0).count();
                grew += usize::from(nonzero > last);
                last = nonzero;
            }
        }
        assert_eq!(grew, 4, "every live snapshot shows more of the sweep");
        assert_eq!(
            c.snapshot().unwrap().voxels,
            a.voxels,
            "{backend:?}: streaming differs from batch"
        );
        println!(
            "{backend:?}: two runs identical ({} voxels), streaming == batch",
            a.voxels.len()
        );
    }
}

#[test]
fn struct_layouts_match_wgsl_reflection() {
    fn members(source: &str, name: &str) -> (u32, Vec<(String, u32)>) {
        let module = naga::front::wgsl::parse_str(source).unwrap();
        let (_, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(name))
            .unwrap();
        match &ty.inner {
            naga::TypeInner::Struct { members, span } => (
                *span,
                members
                    .iter()
                    .map(|m| (m.name.clone().unwrap_or_default(), m.offset))
                    .collect(),
            ),
            _ => panic!("{name} is not a struct"),
        }
    }
    macro_rules! check {
        ($kernel:expr, $ty:ty, $name:literal, [$($field:ident),*]) => {{
            let (span, wgsl) = members(&$kernel.source(), $name);
            assert_eq!(span as usize, std::mem::size_of::<$ty>(), "{} size", $name);
            let rust: Vec<(String, u32)> = vec![$((stringify!($field).to_string(), std::mem::offset_of!($ty, $field) as u32)),*];
            assert_eq!(wgsl, rust, "{} members and offsets", $name);
        }};
    }
    check!(
        marus_shaders::COMPOUND_SPLAT,
        SplatParams,
        "SplatParams",
        [
            volume_from_image_x,
            volume_from_image_y,
            volume_from_image_t,
            dims,
            slab,
            image,
            window,
            mode
        ]
    );
    check!(
        marus_shaders::COMPOUND_VNN,
        VnnParams,
        "VnnParams",
        [
            image_from_volume_u,
            image_from_volume_v,
            image_from_volume_w,
            dims,
            slab,
            box_min,
            box_size,
            image,
            mode
        ]
    );
    // Every kernel over a slab's states takes FillParams from fill_common.wgsl.
    for kernel in [
        marus_shaders::FILL_HOLES,
        marus_shaders::MARK_BRICKS,
        marus_shaders::RESOLVE_SUMS,
        marus_shaders::RESOLVE_STATES,
    ] {
        assert_eq!(
            kernel.preamble,
            Some(marus_shaders::FILL_COMMON),
            "{}",
            kernel.name
        );
        check!(kernel, FillParams, "FillParams", [dims, slab, counts]);
    }
}

/// The constants the kernels and their CPU mirrors (and the host's dispatch sizes) share hold the same
/// values in both languages.
#[test]
fn shared_constants_match_wgsl() {
    use marus_engine::cpu::splat_common::{HEADER_TOUCHED, NO_VOXEL, RUN_PIXELS};
    fn constant(source: &str, name: &str) -> i64 {
        let module = naga::front::wgsl::parse_str(source).unwrap();
        let (_, c) = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("no constant {name}"));
        match module.global_expressions[c.init] {
            naga::Expression::Literal(naga::Literal::I32(v)) => i64::from(v),
            naga::Expression::Literal(naga::Literal::U32(v)) => i64::from(v),
            ref e => panic!("{name} is not an integer literal: {e:?}"),
        }
    }
    for kernel in [marus_shaders::SORT_COUNT, marus_shaders::SORT_SCATTER] {
        let source = kernel.source();
        assert_eq!(
            constant(&source, "RUN_PIXELS"),
            i64::from(RUN_PIXELS),
            "{}",
            kernel.name
        );
        assert_eq!(
            constant(&source, "HEADER_TOUCHED"),
            HEADER_TOUCHED as i64,
            "{}",
            kernel.name
        );
        assert_eq!(
            constant(&source, "NO_VOXEL"),
            i64::from(NO_VOXEL),
            "{}",
            kernel.name
        );
    }
}

/// `auto` never takes a software rasteriser (lavapipe, llvmpipe, SwiftShader): on this machine and in CI
/// the only adapter is lavapipe, so `auto` must be the CPU backend while `gpu` still opens lavapipe; on a
/// machine with a hardware GPU, `auto` takes it.
#[test]
fn auto_never_picks_a_software_adapter() {
    let gpu = marus_engine::gpu::GpuKernels::new();
    let geometry = geometry(1.0);
    let auto = Compounder::new(
        geometry.clone(),
        CompoundConfig::default(),
        CompounderOptions::default(),
    )
    .unwrap();
    let info = auto.backend_info().clone();
    let software = |adapter: &str, device_type: &str| {
        device_type == "Cpu"
            || ["llvmpipe", "lavapipe", "swiftshader"]
                .iter()
                .any(|s| adapter.to_ascii_lowercase().contains(s))
    };
    match gpu {
        Ok(g) => {
            use marus_engine::backend::Kernels;
            let gpu_info = g.info().clone();
            println!("gpu adapter: {gpu_info}; auto: {info}");
            if software(&gpu_info.adapter, &gpu_info.device_type) {
                assert_eq!(
                    info.kind,
                    marus_engine::BackendKind::Cpu,
                    "auto took the software adapter {gpu_info}"
                );
            } else {
                assert_eq!(
                    info.kind,
                    marus_engine::BackendKind::Gpu,
                    "auto ignored {gpu_info}"
                );
            }
        }
        Err(e) => {
            assert!(
                std::env::var_os("MARUS_REQUIRE_GPU").is_none(),
                "MARUS_REQUIRE_GPU is set but no wgpu adapter exists: {e}"
            );
            assert_eq!(info.kind, marus_engine::BackendKind::Cpu);
        }
    }
    assert!(
        info.kind == marus_engine::BackendKind::Cpu || !software(&info.adapter, &info.device_type),
        "auto runs on {info}"
    );
}

/// The two MEAN accumulations against the analytic phantom's truth at the voxel centres, on a dense
/// tilted sweep (0.2 mm apart, 0.5 mm voxels): mean absolute error and bias over the voxels a frame
/// reached, and coverage. PLUS's running mean truncates at every step, which biases it low; the
/// order-free mean is divided once. Both backends give the same bytes for each mode.
#[test]
fn order_free_and_plus_means_against_the_analytic_phantom() {
    let g = geometry(0.5);
    let frames = sweep(0.2, 75, 0.15);
    let truth: Vec<f64> = (0..g.voxel_count() as usize)
        .map(|i| {
            let [nx, ny, _] = g.dims;
            let (ii, jj, kk) = (
                i % nx as usize,
                (i / nx as usize) % ny as usize,
                i / (nx * ny) as usize,
            );
            f64::from(phantom(g.voxel_centre_mm(ii as f64, jj as f64, kk as f64)))
        })
        .collect();
    for method in [Method::Nearest, Method::Linear] {
        let mut errors = Vec::new();
        for accumulation in [Accumulation::Plus, Accumulation::OrderFree] {
            let config = CompoundConfig {
                method,
                accumulation,
                ..CompoundConfig::default()
            };
            let mut volumes = Vec::new();
            for backend in backends("order_free_and_plus_means_against_the_analytic_phantom") {
                let (v, states, _) = run(&frames, &g, &config, backend, None);
                volumes.push((v, states));
            }
            let (v, states) = &volumes[0];
            for (other, _) in &volumes[1..] {
                let differing = v.voxels.iter().zip(&other.voxels).filter(|(a, b)| a != b).count();
                assert_eq!(differing, 0, "{method:?}/{accumulation:?}: CPU and GPU differ");
            }
            let covered: Vec<usize> = (0..states.len())
                .filter(|&i| marus_engine::layout::state_acc(states[i]) > 0)
                .collect();
            let n = covered.len() as f64;
            let mae = covered
                .iter()
                .map(|&i| (f64::from(v.voxels[i]) - truth[i]).abs())
                .sum::<f64>()
                / n;
            let bias = covered
                .iter()
                .map(|&i| f64::from(v.voxels[i]) - truth[i])
                .sum::<f64>()
                / n;
            let coverage = n / states.len() as f64;
            println!(
                "{method:?} {}: MAE {mae:.3} grey levels, bias {bias:+.3}, coverage {coverage:.4} \
                 ({} voxels)",
                accumulation.name(),
                covered.len()
            );
            errors.push((mae, bias, coverage));
        }
        let ((plus_mae, plus_bias, plus_cov), (free_mae, free_bias, free_cov)) = (errors[0], errors[1]);
        assert!(
            plus_cov > 0.5,
            "{method:?}: the sweep covers the box ({plus_cov:.3})"
        );
        // The same voxels are reached (order-free drops only trilinear corners whose weight rounds to
        // 0 in 1/256 units).
        assert!(
            (plus_cov - free_cov).abs() < 0.01,
            "{method:?}: coverage {plus_cov} vs {free_cov}"
        );
        // Measured: nearest, PLUS 2.79 grey levels MAE with a -1.99 bias (its integer division
        // truncates at every step), order-free 1.10 with +0.09; linear (PLUS rounds there), 2.01 and
        // 1.53, both biases under 0.1.
        if method == Method::Nearest {
            assert!(plus_bias < -1.0, "{method:?}: PLUS's truncation bias {plus_bias}");
        }
        assert!(free_bias.abs() < 0.5, "{method:?}: order-free bias {free_bias}");
        assert!(
            free_mae < 0.8 * plus_mae,
            "{method:?}: MAE {free_mae} (order-free) vs {plus_mae} (PLUS)"
        );
    }
}
