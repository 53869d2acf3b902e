//! Benchmarks of the vision stages on a synthetic 1280x720 Azure Kinect frame: marker detection per IR
//! frame (target < 5 ms, so the motion monitor keeps up with 30 Hz), the vision stages of `marus plan`
//! (markers, end markers, line, 3D lift, normals) and the whole plan including the sweep planning
//! (target well under 100 ms), and the renderer itself. Also the vessel lumen segmentation of one
//! twin-like 150x200 B-mode frame (target well under 20 ms, the frame period at 50 fps; aim < 2 ms),
//! and with the feature `onnx` the same frame through the learned segmenter running the tests' small
//! U-Net (`tests/onnx/make_unet.py`, run with python3 into a temporary directory): the cost of tract
//! and the resizing around a model, not of a trained U-Net, which has far more channels.

use criterion::{Criterion, criterion_group, criterion_main};
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::markers::{MarkerParams, detect_markers};
use marus_pipeline::planning::{PlanningParams, plan_sweep};
use marus_pipeline::synthetic::bmode::BmodeScene;
use marus_pipeline::synthetic::random::{SceneRanges, random_sweep_scene};
use marus_pipeline::synthetic::{Rendered, Renderer, SensorModel};
use marus_pipeline::vessel::{LumenSegmenter, SegmenterParams};
use marus_pipeline::vision::{VisionParams, extract_sweep_path};
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn frame(occluded: bool) -> (CameraIntrinsics, Renderer, Rendered) {
    let camera = CameraIntrinsics::azure_kinect_720p();
    let renderer = Renderer::new(camera.clone());
    let ranges = SceneRanges {
        occluder_probability: if occluded { 1.0 } else { 0.0 },
        ..SceneRanges::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let sweep = random_sweep_scene(&mut rng, &ranges, &camera);
    let rendered = renderer.render(&sweep.scene, &SensorModel::azure_kinect(), 7);
    (camera, renderer, rendered)
}

fn benches(c: &mut Criterion) {
    let (camera, renderer, rendered) = frame(false);
    let frame = &rendered.frame;
    let markers = MarkerParams::default();
    c.bench_function("detect_markers 1280x720", |b| {
        b.iter(|| detect_markers(&frame.ir, &frame.depth, &camera, &markers));
    });
    let params = VisionParams::default();
    c.bench_function("vision stages 1280x720", |b| {
        b.iter(|| extract_sweep_path(frame, &camera, &params).expect("the scene has a line"));
    });
    let planning = PlanningParams::default();
    c.bench_function("plan 1280x720 (vision + planning)", |b| {
        b.iter(|| {
            let path = extract_sweep_path(frame, &camera, &params).expect("the scene has a line");
            let normals: Vec<Vector3<f64>> = path.normals_camera.iter().map(|n| n.into_inner()).collect();
            plan_sweep(&path.trajectory_camera_mm, &normals, &planning).expect("plannable")
        });
    });
    let (_, _, occluded) = self::frame(true);
    c.bench_function("vision stages 1280x720, probe occluding", |b| {
        b.iter(|| extract_sweep_path(&occluded.frame, &camera, &params).expect("the scene has a line"));
    });
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let sweep = random_sweep_scene(&mut rng, &SceneRanges::default(), &camera);
    let sensor = SensorModel::azure_kinect();
    let mut group = c.benchmark_group("synthetic");
    group.sample_size(10);
    group.bench_function("render 1280x720", |b| {
        b.iter(|| renderer.render(&sweep.scene, &sensor, 1));
    });
    group.finish();
}

fn lumen(c: &mut Criterion) {
    // The twin's frame: a 3 mm vessel with its wall in speckle, the outer 20 columns uncoupled.
    let mut scene = BmodeScene::twin_like();
    scene.uncoupled_columns = vec![0..10, 140..150];
    let frames: Vec<_> = (0..8).map(|seed| scene.render(seed).0).collect();
    let mut segmenter =
        LumenSegmenter::new(SegmenterParams::default(), [0.25, 0.25]).expect("the defaults are valid");
    let mut next = frames.iter().cycle();
    c.bench_function("lumen segment 150x200 B-mode", |b| {
        b.iter(|| {
            let frame = next.next().expect("a cycle never ends");
            let found = segmenter.segment(frame);
            assert!(found.area_px > 0, "the frame has a lumen");
            found
        });
    });
}

#[cfg(feature = "onnx")]
fn lumen_onnx(c: &mut Criterion) {
    use marus_pipeline::vessel::{OnnxSegmenter, OnnxSpec};
    let dir = tempfile::tempdir().expect("a temporary directory");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/onnx/make_unet.py");
    let made = std::process::Command::new("python3")
        .arg(script)
        .arg(dir.path())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        made,
        "{script} failed: run scripts/setup.sh for python3, numpy and onnx"
    );
    let frames: Vec<_> = (0..8)
        .map(|seed| BmodeScene::twin_like().render(seed).0)
        .collect();
    let mut next = frames.iter().cycle();
    for (name, label) in [
        (
            "unet_dynamic.onnx",
            "lumen segment 150x200 B-mode, ONNX U-Net at the frame's size",
        ),
        (
            "unet.onnx",
            "lumen segment 150x200 B-mode, ONNX U-Net resized to 56x40",
        ),
    ] {
        let mut segmenter = OnnxSegmenter::load(&dir.path().join(name), &OnnxSpec::default())
            .expect("the script's model loads");
        c.bench_function(label, |b| {
            b.iter(|| {
                segmenter
                    .segment(next.next().expect("a cycle never ends"))
                    .expect("the model runs")
            });
        });
    }
}

#[cfg(not(feature = "onnx"))]
fn lumen_onnx(_: &mut Criterion) {}

criterion_group!(vision, benches, lumen, lumen_onnx);
criterion_main!(vision);
