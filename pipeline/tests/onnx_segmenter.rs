//! The learned lumen segmenter against models built by `tests/onnx/make_unet.py`: a small U-Net whose
//! probability maps are compared with the script's own numpy implementation of the same network, a
//! hand-designed dark-region detector measured on the synthetic twin-like B-mode frames, and model
//! files that break the contract.
#![cfg(feature = "onnx")]

use std::path::{Path, PathBuf};
use std::process::Command;

use marus_engine::GrayImage;
use marus_pipeline::synthetic::bmode::{BmodeScene, LumenDisc};
use marus_pipeline::vessel::{
    FrameSegmenter, LumenSegmenter, OnnxSegmenter, OnnxSpec, OutputKind, SegmentError, SegmenterParams,
};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/onnx/make_unet.py");
/// The U-Net's fixed input, (columns, rows); the script's `WIDTH`, `HEIGHT`.
const UNET_SIZE: [u32; 2] = [56, 40];
/// tract's f32 kernels (and its rational Sigmoid) against the float64 numpy network: measured
/// 1.2e-7 on the three inputs; the bound is the brief's, loose enough for another tract's kernels.
const PROBABILITY_BOUND: f32 = 1e-4;

/// Runs the script into a fresh directory. Fails, never skips, when python3 or its `onnx` package
/// is missing: CI installs both with `scripts/setup.sh`.
fn models() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let run = Command::new("python3").arg(SCRIPT).arg(dir.path()).output();
    let out = match run {
        Ok(out) => out,
        Err(e) => panic!("cannot run python3 ({e}): run scripts/setup.sh to install python3, numpy and onnx"),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        assert!(
            !stderr.contains("No module named"),
            "{SCRIPT} needs Python's numpy and onnx packages: run scripts/setup.sh\n{stderr}"
        );
        panic!("{SCRIPT} failed ({}):\n{stderr}", out.status);
    }
    eprint!("{}", String::from_utf8_lossy(&out.stdout));
    dir
}

fn path(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}

fn load(dir: &tempfile::TempDir, name: &str) -> OnnxSegmenter {
    OnnxSegmenter::load(&path(dir, name), &OnnxSpec::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn read_f32(file: &Path) -> Vec<f32> {
    let bytes = std::fs::read(file).expect("the script wrote it");
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn unet_case(dir: &tempfile::TempDir, k: usize) -> (GrayImage, Vec<f32>) {
    let grey = std::fs::read(path(dir, &format!("unet_input_{k}.u8"))).expect("the script wrote it");
    let frame = GrayImage::new(UNET_SIZE[0], UNET_SIZE[1], grey).expect("56 x 40 bytes");
    (frame, read_f32(&path(dir, &format!("unet_reference_{k}.f32"))))
}

fn max_abs_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// The 4-connected components of `lit` (row-major, `width` columns), largest first, ties in
/// row-major order of their first pixel.
fn components(lit: &[bool], width: usize) -> Vec<Vec<usize>> {
    let height = lit.len() / width;
    let mut seen = vec![false; lit.len()];
    let mut found = Vec::new();
    for start in 0..lit.len() {
        if !lit[start] || seen[start] {
            continue;
        }
        seen[start] = true;
        let (mut stack, mut pixels) = (vec![start], Vec::new());
        while let Some(i) = stack.pop() {
            pixels.push(i);
            let (c, r) = (i % width, i / width);
            let next = [
                (c > 0).then(|| i - 1),
                (c + 1 < width).then(|| i + 1),
                (r > 0).then(|| i - width),
                (r + 1 < height).then(|| i + width),
            ];
            for j in next.into_iter().flatten() {
                if lit[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        pixels.sort_unstable();
        found.push(pixels);
    }
    // Stable: equal sizes keep their discovery order.
    found.sort_by_key(|p| std::cmp::Reverse(p.len()));
    found
}

/// Area, centroid and mean probability of `pixels`.
fn statistics(pixels: &[usize], probability: &[f32], width: usize) -> (usize, Option<[f64; 2]>, f64) {
    let n = pixels.len() as f64;
    if pixels.is_empty() {
        return (0, None, 0.0);
    }
    let c = pixels.iter().map(|i| (i % width) as f64).sum::<f64>() / n;
    let r = pixels.iter().map(|i| (i / width) as f64).sum::<f64>() / n;
    let p = pixels.iter().map(|i| f64::from(probability[*i])).sum::<f64>() / n;
    (pixels.len(), Some([c, r]), p)
}

fn mask_pixels(mask: &GrayImage) -> Vec<usize> {
    let values = mask.pixels();
    assert!(
        values.iter().all(|v| *v == 0 || *v == 255),
        "a mask holds 0 and 255 only"
    );
    (0..values.len()).filter(|i| values[*i] == 255).collect()
}

fn dice(mask: &GrayImage, truth: &GrayImage) -> f64 {
    let (mut both, mut total) = (0usize, 0usize);
    for (m, t) in mask.pixels().iter().zip(truth.pixels()) {
        both += usize::from(*m == 255 && *t == 255);
        total += usize::from(*m == 255) + usize::from(*t == 255);
    }
    if total == 0 {
        1.0
    } else {
        2.0 * both as f64 / total as f64
    }
}

#[test]
fn the_unet_gives_the_probability_map_of_the_numpy_network_and_the_mask_follows_from_it() {
    let dir = models();
    let mut fixed = load(&dir, "unet.onnx");
    assert_eq!(fixed.model_size(), [Some(56), Some(40)]);
    assert_eq!(fixed.output_kind(), OutputKind::Probability);
    assert_eq!(fixed.input_scaling(), (1.0 / 255.0, 0.0));
    let mut dynamic = load(&dir, "unet_dynamic.onnx");
    assert_eq!(dynamic.model_size(), [None, None]);
    let all_pixels = OnnxSpec {
        keep_largest_component: false,
        ..OnnxSpec::default()
    };
    let mut unfiltered = OnnxSegmenter::load(&path(&dir, "unet.onnx"), &all_pixels).expect("it loaded above");
    let width = UNET_SIZE[0] as usize;
    let mut worst = 0.0f32;
    for k in 0..3 {
        let (frame, reference) = unet_case(&dir, k);
        let probability = fixed.probability(&frame).expect("the U-Net runs");
        let difference = max_abs_difference(&probability, &reference);
        let dynamic_difference =
            max_abs_difference(&dynamic.probability(&frame).expect("it runs"), &reference);
        eprintln!(
            "input {k}: max |tract - numpy| {difference:.2e} (fixed), {dynamic_difference:.2e} (dynamic)"
        );
        worst = worst.max(difference).max(dynamic_difference);

        // Every lit pixel, with its statistics.
        let lit: Vec<bool> = probability.iter().map(|p| *p >= 0.5).collect();
        let all: Vec<usize> = (0..lit.len()).filter(|i| lit[*i]).collect();
        let found = unfiltered.segment(&frame).expect("it runs");
        assert_eq!(mask_pixels(&found.mask), all, "input {k}: the mask is p >= 0.5");
        let (area, centroid, confidence) = statistics(&all, &probability, width);
        assert_eq!(found.area_px, area);
        assert!(area > 0, "input {k}: the reference has lit pixels");
        let (got, want) = (found.centroid_px.expect("lit"), centroid.expect("lit"));
        assert!((got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9);
        assert!((found.confidence - confidence).abs() < 1e-6);
        // The numpy map thresholded: pixels may flip only where the maps straddle the threshold.
        let flips = reference
            .iter()
            .zip(&lit)
            .filter(|(r, l)| (**r >= 0.5) != **l)
            .inspect(|(r, _)| assert!((**r - 0.5).abs() <= PROBABILITY_BOUND))
            .count();
        assert!(flips <= 2, "input {k}: {flips} pixels flipped");

        // The default keeps the largest component only.
        let parts = components(&lit, width);
        let found = fixed.segment(&frame).expect("it runs");
        assert_eq!(
            mask_pixels(&found.mask),
            parts[0],
            "input {k}: the largest component"
        );
        let (area, centroid, confidence) = statistics(&parts[0], &probability, width);
        assert_eq!((found.area_px, found.centroid_px), (area, centroid));
        assert!((found.confidence - confidence).abs() < 1e-6);
        eprintln!(
            "input {k}: {} lit pixels in {} components, largest {area}",
            all.len(),
            parts.len()
        );
    }
    assert!(
        worst <= PROBABILITY_BOUND,
        "tract and the numpy U-Net differ by {worst:.2e} > {PROBABILITY_BOUND:.0e}"
    );
}

#[test]
fn a_fixed_size_model_sees_a_frame_of_another_size_resized_both_ways() {
    let dir = models();
    let mut unet = load(&dir, "unet.onnx");
    let (small, reference) = unet_case(&dir, 1);
    let [w, h] = [UNET_SIZE[0] as usize, UNET_SIZE[1] as usize];
    // Each pixel doubled both ways: the half-pixel bilinear halving gives the 56 x 40 frame back
    // exactly (each output centre falls midway between two equal pixels).
    let mut doubled = vec![0u8; 4 * w * h];
    for r in 0..2 * h {
        for c in 0..2 * w {
            doubled[r * 2 * w + c] = small.pixels()[(r / 2) * w + c / 2];
        }
    }
    let frame = GrayImage::new(2 * w as u32, 2 * h as u32, doubled).expect("112 x 80");
    let probability = unet.probability(&frame).expect("it runs");
    // The reference map doubled by bilinear interpolation at pixel centres, edges clamped.
    let sample = |x: f64, y: f64| {
        let (x, y) = (x.clamp(0.0, (w - 1) as f64), y.clamp(0.0, (h - 1) as f64));
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |c: usize, r: usize| f64::from(reference[r * w + c]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        top * (1.0 - fy) + bottom * fy
    };
    let expected: Vec<f32> = (0..4 * w * h)
        .map(|i| {
            let (c, r) = ((i % (2 * w)) as f64, (i / (2 * w)) as f64);
            // Output centre c + 0.5 at half the scale, back to a source index: c / 2 - 0.25.
            sample(c / 2.0 - 0.25, r / 2.0 - 0.25) as f32
        })
        .collect();
    let difference = max_abs_difference(&probability, &expected);
    eprintln!("112 x 80 frame through the 56 x 40 U-Net: max difference {difference:.2e}");
    assert!(difference <= PROBABILITY_BOUND, "{difference:.2e}");
    let found = unet.segment(&frame).expect("it runs");
    assert_eq!((found.mask.width(), found.mask.height()), (112, 80));
}

/// Twin-like frames: the default vessel and others moved, larger and smaller, with and without the
/// bright wall.
fn twin_frames() -> Vec<(GrayImage, GrayImage, [f64; 2])> {
    let cases = [
        ([74.5, 100.0], 12.0, 2.4, 1),
        ([50.0, 70.0], 12.0, 2.4, 2),
        ([100.0, 150.0], 16.0, 2.4, 3),
        ([80.0, 60.0], 8.0, 2.4, 4),
        ([70.0, 120.0], 12.0, 0.0, 5),
        ([60.0, 90.0], 20.0, 2.4, 6),
    ];
    cases
        .iter()
        .map(|&(centre_px, radius_px, wall_px, seed)| {
            let mut scene = BmodeScene::twin_like();
            scene.discs = vec![LumenDisc {
                centre_px,
                radius_px,
                wall_px,
            }];
            let (frame, truth) = scene.render(seed);
            (frame, truth, centre_px)
        })
        .collect()
}

/// Measured on `twin_frames`: worst Dice 0.9065 (the 2 mm lumen, whose edge the 7 x 7 blur rounds
/// off; 0.935 to 0.978 for the others), worst centre error 0.216 px. The frames are fixed draws; the
/// margin is for a different tract or a retuned detector, not for chance.
const DARK_DETECTOR_MIN_DICE: f64 = 0.88;
const DARK_DETECTOR_MAX_CENTRE_PX: f64 = 0.5;

#[test]
fn the_dark_region_detector_finds_the_lumen_of_twin_like_frames() {
    let dir = models();
    let mut detector = load(&dir, "dark_probability.onnx");
    let mut logit = load(&dir, "dark_logit.onnx");
    assert_eq!(logit.output_kind(), OutputKind::Logit);
    let (mut worst_dice, mut worst_centre, mut worst_sigmoid) = (f64::INFINITY, 0.0f64, 0.0f32);
    for (k, (frame, truth, centre)) in twin_frames().iter().enumerate() {
        let found = detector.segment(frame).expect("it runs");
        let d = dice(&found.mask, truth);
        let centroid = found.centroid_px.expect("a lumen is found");
        let error = (centroid[0] - centre[0]).hypot(centroid[1] - centre[1]);
        eprintln!(
            "frame {k}: Dice {d:.4}, centre error {error:.3} px, confidence {:.3}",
            found.confidence
        );
        worst_dice = worst_dice.min(d);
        worst_centre = worst_centre.max(error);
        assert!(
            found.confidence > 0.5,
            "frame {k}: confidence {}",
            found.confidence
        );
        // The same network without its Sigmoid, read as logits through the metadata.
        let from_logit = logit.probability(frame).expect("it runs");
        let from_probability = detector.probability(frame).expect("it runs");
        worst_sigmoid = worst_sigmoid.max(max_abs_difference(&from_logit, &from_probability));
    }
    eprintln!(
        "worst Dice {worst_dice:.4}, worst centre error {worst_centre:.3} px, sigmoid difference {worst_sigmoid:.2e}"
    );
    assert!(worst_dice >= DARK_DETECTOR_MIN_DICE, "worst Dice {worst_dice:.4}");
    assert!(
        worst_centre <= DARK_DETECTOR_MAX_CENTRE_PX,
        "worst centre error {worst_centre:.3} px"
    );
    assert!(
        worst_sigmoid <= 1e-5,
        "logit and probability models differ by {worst_sigmoid:.2e}"
    );

    // A frame without a vessel: nothing dark enough anywhere but, perhaps, the zero-padded corners.
    let mut scene = BmodeScene::twin_like();
    scene.discs.clear();
    let (empty, _) = scene.render(9);
    let found = detector.segment(&empty).expect("it runs");
    eprintln!(
        "no vessel: {} px, confidence {:.3}",
        found.area_px, found.confidence
    );
    assert!(found.area_px < 20, "{} px found without a vessel", found.area_px);
}

#[test]
fn either_segmenter_runs_behind_the_common_interface() {
    let dir = models();
    let (frame, truth, _) = twin_frames().swap_remove(0);
    let classical = LumenSegmenter::new(SegmenterParams::default(), [0.25, 0.25]).expect("defaults");
    let mut segmenters = [
        FrameSegmenter::from(classical),
        FrameSegmenter::from(load(&dir, "dark_probability.onnx")),
    ];
    for segmenter in &mut segmenters {
        segmenter.reset();
        let found = segmenter.segment(&frame).expect("both run");
        let d = dice(&found.mask, &truth);
        assert!(d >= DARK_DETECTOR_MIN_DICE, "{segmenter:?}: Dice {d:.4}");
    }
}

#[test]
fn files_that_are_not_fitting_models_are_refused_with_the_problem_named() {
    let dir = models();
    let spec = OnnxSpec::default();
    let refuse = |name: &str| match OnnxSegmenter::load(&path(&dir, name), &spec) {
        Ok(_) => panic!("{name} was accepted"),
        Err(e) => {
            eprintln!("{name}: {e}");
            e
        }
    };

    std::fs::write(path(&dir, "text.onnx"), "this is a text file, not a model\n").expect("writable");
    std::fs::write(path(&dir, "empty.onnx"), b"").expect("writable");
    for name in ["text.onnx", "empty.onnx"] {
        match refuse(name) {
            SegmentError::ModelParse { path, problem } => {
                assert!(path.ends_with(name), "{path}");
                assert!(problem.contains("not an ONNX model"), "{name}: {problem}");
            }
            other => panic!("{name}: {other:?}"),
        }
    }
    match refuse("rgb_input.onnx") {
        SegmentError::ModelContract { problem, .. } => {
            assert!(
                problem.contains("1 channel") && problem.contains("got 3"),
                "{problem}"
            );
        }
        other => panic!("{other:?}"),
    }
    match refuse("two_channel_output.onnx") {
        SegmentError::ModelContract { problem, .. } => {
            assert!(
                problem.contains("output") && problem.contains("[1, 2, 32, 32]"),
                "{problem}"
            );
        }
        other => panic!("{other:?}"),
    }
    match refuse("bad_metadata.onnx") {
        SegmentError::ModelContract { problem, .. } => {
            assert!(
                problem.contains("marus.output") && problem.contains("banana"),
                "{problem}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(refuse("missing.onnx"), SegmentError::ModelRead { .. }));

    // A dynamic U-Net cannot take an odd size (its skip connection no longer fits the
    // up-sampled half): an error naming the size, and the segmenter still works afterwards.
    let mut dynamic = load(&dir, "unet_dynamic.onnx");
    let odd = GrayImage::filled(55, 41, 100).expect("a size");
    match dynamic.segment(&odd) {
        Err(SegmentError::ModelParse { problem, .. }) => {
            eprintln!("55 x 41 through the dynamic U-Net: {problem}");
            assert!(problem.contains("55 x 41"), "{problem}");
        }
        other => panic!("{other:?}"),
    }
    let (frame, reference) = unet_case(&dir, 0);
    let probability = dynamic.probability(&frame).expect("a fitting size runs");
    assert!(max_abs_difference(&probability, &reference) <= PROBABILITY_BOUND);

    // A logit model declared as a probability one is caught at the first frame, not masked.
    let as_probability = OnnxSpec {
        output: Some(OutputKind::Probability),
        ..OnnxSpec::default()
    };
    let mut wrong = OnnxSegmenter::load(&path(&dir, "dark_logit.onnx"), &as_probability).expect("it loads");
    let (frame, _, _) = twin_frames().swap_remove(0);
    match wrong.segment(&frame) {
        Err(SegmentError::ModelOutput(problem)) => assert!(problem.contains("logit"), "{problem}"),
        other => panic!("{other:?}"),
    }
}
