//! Digital-twin costs: one B-mode frame, one camera render, one second of world time (stepping alone,
//! and with the 50 B-mode frames of a probe in contact).
#![allow(missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Translation3};

use marus_drivers::sim::robot::probe_pointing_down;
use marus_drivers::sim::ultrasound::render_bmode;
use marus_drivers::sim::{Scenario, SimDevices, SimOptions, SimPhantom};
use marus_drivers::{RgbdCamera, UltrasoundSource};

fn bmode(c: &mut Criterion) {
    let scenario = Scenario::default();
    let phantom = SimPhantom::from_scenario(&scenario);
    let options = marus_drivers::sim::UltrasoundOptions::default();
    let geometry = marus_drivers::sim::BmodeGeometry::new(&options, scenario.sweep.image_depth_mm);
    // Over the vessel, 3 mm into the gel.
    let object_from_probe = Isometry3::from_parts(Translation3::new(0.0, 5.0, -3.0), probe_pointing_down());
    c.bench_function("sim/bmode_frame_150x200", |b| {
        b.iter(|| render_bmode(&phantom, &object_from_probe, &geometry, &options));
    });
}

fn camera(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim");
    group.sample_size(10);
    let devices =
        SimDevices::new(Scenario::default(), SimOptions::default()).expect("the default scenario is valid");
    let mut camera = devices.camera.clone();
    let clock = devices.clock.clone();
    group.bench_function("camera_render_1280x720", |b| {
        b.iter(|| {
            clock.advance(1.0 / 30.0);
            camera.poll().expect("sim camera polls").expect("a new tick")
        });
    });
    group.finish();
}

fn world(c: &mut Criterion) {
    let mut group = c.benchmark_group("sim");
    group.sample_size(10);
    // The probe 2 mm into the gel over the vessel, held in position control: every frame has signal.
    let scenario = Scenario::default();
    let mut options = SimOptions::default();
    let in_gel = scenario.base_from_object_initial()
        * Isometry3::from_parts(Translation3::new(-40.0, 3.0, -2.0), probe_pointing_down());
    options.robot.home = Some(in_gel);
    let devices = SimDevices::new(scenario, options).expect("the default scenario is valid");
    let mut ultrasound = devices.ultrasound.clone();
    let clock = devices.clock.clone();
    group.bench_function("world_1s_in_contact_50_bmode_frames", |b| {
        b.iter(|| {
            clock.advance(1.0);
            ultrasound.poll().expect("sim ultrasound polls").len()
        });
    });
    let idle =
        SimDevices::new(Scenario::default(), SimOptions::default()).expect("the default scenario is valid");
    group.bench_function("world_1s_stepping_only", |b| {
        b.iter(|| {
            idle.clock.advance(1.0);
            idle.handle.time_s()
        });
    });
    group.finish();
}

criterion_group!(benches, bmode, camera, world);
criterion_main!(benches);
