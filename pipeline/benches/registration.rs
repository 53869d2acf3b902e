//! Benchmarks of the planning and registration half: re-registration (robust and paper), one monitor
//! observation (tracking, and waiting for stillness, the costlier state), the hand-eye fit, and the
//! sweep planner. Figures in BENCHMARKS.md.
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use marus_pipeline::calibration::{RobustParams, calibrate_hand_eye};
use marus_pipeline::monitor::{MarkerSample, Monitor, MonitorParams, MonitorState};
use marus_pipeline::planning::{PlanningParams, plan_sweep};
use marus_pipeline::registration::{RegistrationParams, register_markers};
use nalgebra::{Isometry3, Point3, Vector3};

fn markers() -> Vec<Point3<f64>> {
    vec![
        Point3::new(-160.0, -4.0, 805.0),
        Point3::new(165.0, 6.0, 798.0),
        Point3::new(-60.0, 45.0, 802.0),
        Point3::new(30.0, -42.0, 799.0),
        Point3::new(100.0, 38.0, 801.0),
    ]
}

/// A fixed pseudo-noise pattern (about 0.5 mm).
fn jitter(i: usize) -> Vector3<f64> {
    let t = i as f64;
    Vector3::new((1.7 * t).sin(), (2.3 * t + 1.0).sin(), (3.1 * t + 2.0).sin()) * 0.5
}

fn registration(c: &mut Criterion) {
    let before = markers();
    let motion = Isometry3::new(Vector3::new(120.0, 30.0, 5.0), Vector3::new(0.0, 0.05, 0.4));
    let mut after: Vec<Point3<f64>> = before
        .iter()
        .enumerate()
        .map(|(i, p)| motion * p + jitter(i))
        .collect();
    let path: Vec<Point3<f64>> = (0..150)
        .map(|k| Point3::new(-150.0 + 2.0 * f64::from(k), 0.0, 800.0))
        .collect();
    let robust = RegistrationParams::default();
    c.bench_function("register_markers robust, 5 markers, 150 path points", |b| {
        b.iter(|| register_markers(black_box(&before), black_box(&after), Some(&path), &robust).unwrap());
    });
    c.bench_function("register_markers paper, 5 markers, 150 path points", |b| {
        b.iter(|| {
            register_markers(
                black_box(&before),
                black_box(&after),
                Some(&path),
                &RegistrationParams::paper(),
            )
            .unwrap()
        });
    });
    after[2] += Vector3::new(10.0, -8.0, 0.0);
    c.bench_function("register_markers robust, 5 markers, one slipped", |b| {
        b.iter(|| register_markers(black_box(&before), black_box(&after), Some(&path), &robust).unwrap());
    });
}

fn frame(t: f64, offset: Vector3<f64>) -> Vec<MarkerSample> {
    markers()
        .iter()
        .enumerate()
        .map(|(k, p)| MarkerSample {
            id: k as u32,
            position_camera_mm: p + offset + jitter(k + (t * 30.0) as usize) * 0.3,
        })
        .collect()
}

fn monitor(c: &mut Criterion) {
    let params = MonitorParams::new(vec![0, 1, 2, 3, 4], vec![0, 1]);
    // Tracking: reference set after 1 s of frames, then one observation per iteration.
    let mut tracking = Monitor::new(params.clone());
    let mut t = 0.0;
    while t < 1.5 {
        tracking.observe(&frame(t, Vector3::zeros()), t);
        t += 1.0 / 30.0;
    }
    c.bench_function("monitor observe, tracking, 5 markers", |b| {
        b.iter(|| {
            t += 1.0 / 30.0;
            black_box(tracking.observe(&frame(t, Vector3::zeros()), t))
        });
    });
    // Waiting for stillness: a motion was detected and the object is still again; with the settle
    // time and timeout made infinite, every observation runs the full window test (30 frames x 5
    // markers: count, span, least-squares velocity, radius) and never re-registers.
    let mut waiting_params = params;
    waiting_params.settle_s = f64::INFINITY;
    waiting_params.settle_timeout_s = f64::INFINITY;
    let mut waiting = Monitor::new(waiting_params);
    let mut t = 0.0;
    let moved = Vector3::new(40.0, 0.0, 0.0);
    while t < 3.0 {
        let offset = if t < 1.5 { Vector3::zeros() } else { moved };
        waiting.observe(&frame(t, offset), t);
        t += 1.0 / 30.0;
    }
    assert!(matches!(
        waiting.state(),
        MonitorState::WaitingForStill {
            still_since_s: Some(_),
            ..
        }
    ));
    c.bench_function(
        "monitor observe, waiting for stillness (full window test), 5 markers",
        |b| {
            b.iter(|| {
                t += 1.0 / 30.0;
                black_box(waiting.observe(&frame(t, moved), t))
            });
        },
    );
}

fn calibration(c: &mut Criterion) {
    let truth = Isometry3::new(Vector3::new(600.0, 20.0, 850.0), Vector3::new(3.0, 0.1, 0.2));
    let base: Vec<Point3<f64>> = (0..16)
        .map(|i| {
            let t = f64::from(i);
            Point3::new(
                480.0 + 20.0 * t,
                -90.0 + 37.0 * (t * 1.3).sin(),
                if i % 2 == 0 { 100.0 } else { 160.0 },
            )
        })
        .collect();
    let camera: Vec<Point3<f64>> = base
        .iter()
        .enumerate()
        .map(|(i, p)| truth.inverse() * p + jitter(i))
        .collect();
    c.bench_function("calibrate_hand_eye, 16 pairs (560 LMedS triples)", |b| {
        b.iter(|| {
            calibrate_hand_eye(black_box(&camera), black_box(&base), &RobustParams::default()).unwrap()
        });
    });
}

fn planning(c: &mut Criterion) {
    // A 300 mm zigzag line sampled every 1 mm on a cylinder of radius 150 mm.
    let radius: f64 = 150.0;
    let points: Vec<Point3<f64>> = (0..=300)
        .map(|i| {
            let x = f64::from(i) - 150.0;
            let y = 20.0 * (x / 50.0).sin();
            Point3::new(x, y, (radius * radius - y * y).sqrt() - radius)
        })
        .collect();
    let normals: Vec<Vector3<f64>> = points
        .iter()
        .map(|p| Vector3::new(0.0, p.y, p.z + radius) / radius)
        .collect();
    c.bench_function("plan_sweep blended, 301 points, 1 mm step", |b| {
        b.iter(|| {
            plan_sweep(
                black_box(&points),
                black_box(&normals),
                &PlanningParams::default(),
            )
            .unwrap()
        });
    });
    c.bench_function("plan_sweep paper, 301 points, 1 mm step", |b| {
        b.iter(|| plan_sweep(black_box(&points), black_box(&normals), &PlanningParams::paper()).unwrap());
    });
}

criterion_group!(benches, registration, monitor, calibration, planning);
criterion_main!(benches);
