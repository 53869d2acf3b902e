//! Compounding throughput on the `SpinePhantom` sequence of PLUS (21 frames of 820 x 616 px): frames/s for each
//! method at 0.5 mm and 0.2 mm on the CPU and GPU backends, and the streaming `add_frame` rate.
//!
//! `compound/*`: re-compounding the 21 kept frames (a segment-correction replay: no uploads).
//! `stream/*`: a fresh compounder fed the 21 frames one `add_frame` + flush at a time (uploads included).
//! Run with `cargo bench --bench compound`; figures go in BENCHMARKS.md.

#![allow(missing_docs, clippy::unwrap_used)]

use std::path::Path;
use std::time::Duration;

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use marus_engine::TrackedFrame;
use marus_engine::compound::{
    BackendChoice, CompoundConfig, Compounder, CompounderOptions, Method, plus_auto_geometry,
};
use marus_engine::io::{ReadLimits, frames_from_sequence, read_plus_config, read_sequence};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

fn spine_frames() -> Vec<TrackedFrame> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/plus");
    let plus = read_plus_config(
        &root.join("config/PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"),
    )
    .unwrap();
    let seq = read_sequence(&root.join("SpinePhantomFreehand.igs.mha"), &ReadLimits::default()).unwrap();
    frames_from_sequence(&seq, Some(&plus), "ImageToReference").unwrap()
}

fn backends() -> Vec<(&'static str, BackendChoice)> {
    let mut b = vec![("cpu", BackendChoice::Cpu)];
    match marus_engine::gpu::GpuKernels::new() {
        Ok(g) => {
            use marus_engine::backend::Kernels;
            eprintln!("GPU adapter: {}", g.info());
            b.push(("gpu", BackendChoice::Gpu));
        }
        Err(e) => eprintln!("no GPU adapter, GPU benches skipped: {e}"),
    }
    b
}

fn compounder(
    frames: &[TrackedFrame],
    spacing: f64,
    method: Method,
    backend: BackendChoice,
    batch: usize,
) -> Compounder {
    let config = CompoundConfig {
        method,
        vnn_max_distance_mm: 1.0,
        ..CompoundConfig::default()
    };
    let geometry = plus_auto_geometry(frames, [spacing; 3], None, false).unwrap();
    let options = CompounderOptions {
        backend,
        batch_frames: batch,
        ..CompounderOptions::default()
    };
    Compounder::new(geometry, config, options).unwrap()
}

fn bench(c: &mut Criterion) {
    let frames = spine_frames();
    let n = frames.len() as u64;
    let mut group = c.benchmark_group("compound");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    group.throughput(Throughput::Elements(n));
    for (backend_name, backend) in backends() {
        for spacing in [0.5, 0.2] {
            for method in [Method::Nearest, Method::Linear, Method::VoxelNearest] {
                let mut comp = compounder(&frames, spacing, method, backend, 1024);
                for f in &frames {
                    comp.add_frame(f).unwrap();
                }
                comp.finish().unwrap();
                let mut toggle = false;
                let name = format!("{backend_name}/{}/{spacing}mm", method.name());
                group.bench_function(name, |b| {
                    b.iter(|| {
                        toggle = !toggle;
                        let shift = if toggle { 1e-3 } else { 0.0 };
                        comp.set_segment_correction(
                            0,
                            Isometry3::from_parts(
                                Translation3::new(shift, 0.0, 0.0),
                                UnitQuaternion::identity(),
                            ),
                        );
                        comp.finish().unwrap();
                    });
                });
            }
        }
    }
    group.finish();

    let mut group = c.benchmark_group("stream");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    group.throughput(Throughput::Elements(n));
    for (backend_name, backend) in backends() {
        group.bench_function(format!("{backend_name}/pnn/0.5mm/add_frame"), |b| {
            b.iter_batched_ref(
                || compounder(&frames, 0.5, Method::Nearest, backend, 1),
                |comp| {
                    for f in &frames {
                        comp.add_frame(f).unwrap();
                    }
                    comp.finish().unwrap();
                },
                BatchSize::PerIteration,
            );
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
