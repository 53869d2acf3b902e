//! The per-frame lumen segmenter and its memory of the previous frames' lumen.

use marus_engine::GrayImage;

use super::regions::{self, Shape};
use super::smoothing::{self, SmoothingScratch};
use super::{LumenSegmentation, SegmentError, SegmenterParams};

/// The lumen of the previous frames that the next frame's candidates are compared with.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    /// Centroid (column, row), mm from the image origin.
    centroid_mm: [f64; 2],
    /// Area, mm².
    area_mm2: f64,
}

/// A dark region that passed the lumen tests.
#[derive(Debug, Clone, PartialEq)]
struct Candidate {
    pixels: Vec<usize>,
    shape: Shape,
    /// Contrast x shape, before the comparison with the previous lumen.
    appearance: f64,
}

/// Segments the vessel lumen frame after frame, remembering the previous lumen (see the module
/// documentation of [`super`]).
#[derive(Debug, Clone)]
pub struct LumenSegmenter {
    params: SegmenterParams,
    pixel_mm: [f64; 2],
    /// Box blur half widths (column, row), pixels.
    smoothing_px: [usize; 2],
    track: Option<Track>,
    frames_without_lumen: u32,
    // Scratch buffers, kept so that a frame of the same size costs no allocation for them.
    signal: Vec<bool>,
    smoothed: Vec<f32>,
    dark: Vec<bool>,
    visited: Vec<bool>,
    stack: Vec<usize>,
    smoothing_scratch: SmoothingScratch,
}

impl LumenSegmenter {
    /// A segmenter for frames of `pixel_mm` (column, row) spacing, mm.
    pub fn new(params: SegmenterParams, pixel_mm: [f64; 2]) -> Result<Self, SegmentError> {
        params.validate()?;
        if !pixel_mm.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(SegmentError::InvalidPixelSize(pixel_mm));
        }
        // A blur wider than any frame is clipped to the frame by the filter; the cap only keeps the
        // conversion to usize meaningful for absurdly small pixels.
        let to_px = |s: f64| (params.smoothing_radius_mm / s).round().min(f64::from(u32::MAX)) as usize;
        let smoothing_px = [to_px(pixel_mm[0]), to_px(pixel_mm[1])];
        Ok(Self {
            params,
            pixel_mm,
            smoothing_px,
            track: None,
            frames_without_lumen: 0,
            signal: Vec::new(),
            smoothed: Vec::new(),
            dark: Vec::new(),
            visited: Vec::new(),
            stack: Vec::new(),
            smoothing_scratch: SmoothingScratch::default(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &SegmenterParams {
        &self.params
    }

    /// Forgets the previous frames' lumen (a new segment of the sweep starts).
    pub fn reset(&mut self) {
        self.track = None;
        self.frames_without_lumen = 0;
    }

    /// The lumen in `image`, compared with the previous frames' lumen; updates that memory.
    pub fn segment(&mut self, image: &GrayImage) -> LumenSegmentation {
        let (width, height) = (image.width() as usize, image.height() as usize);
        let candidates = self.candidates(image);
        let best = candidates
            .into_iter()
            .map(|c| {
                let consistency = self.consistency(&c.shape);
                (c.appearance * consistency, c)
            })
            .max_by(|a, b| a.0.total_cmp(&b.0));
        let mut mask = vec![0u8; width * height];
        let Some((confidence, lumen)) = best else {
            self.frames_without_lumen = self.frames_without_lumen.saturating_add(1);
            if self.frames_without_lumen > self.params.forget_after_frames {
                self.track = None;
            }
            return LumenSegmentation {
                mask: mask_image(image, mask),
                confidence: 0.0,
                centroid_px: None,
                area_px: 0,
            };
        };
        for &i in &lumen.pixels {
            mask[i] = 255;
        }
        self.frames_without_lumen = 0;
        self.track = Some(Track {
            centroid_mm: self.to_mm(lumen.shape.centroid_px),
            area_mm2: lumen.shape.area_mm2,
        });
        LumenSegmentation {
            mask: mask_image(image, mask),
            confidence: confidence.clamp(0.0, 1.0),
            centroid_px: Some(lumen.shape.centroid_px),
            area_px: lumen.shape.area_px,
        }
    }

    fn to_mm(&self, px: [f64; 2]) -> [f64; 2] {
        [px[0] * self.pixel_mm[0], px[1] * self.pixel_mm[1]]
    }

    /// 1 without a previous lumen; halves at a jump of `jump_scale_mm` and, independently, at an area
    /// change of `area_change_scale`.
    fn consistency(&self, shape: &Shape) -> f64 {
        let Some(track) = self.track else { return 1.0 };
        let c = self.to_mm(shape.centroid_px);
        let jump_mm = (c[0] - track.centroid_mm[0]).hypot(c[1] - track.centroid_mm[1]);
        let area_change = (shape.area_mm2 / track.area_mm2).ln().abs();
        let jump = jump_mm / self.params.jump_scale_mm;
        let change = area_change / self.params.area_change_scale;
        let score = 1.0 / ((1.0 + jump * jump) * (1.0 + change * change));
        if score.is_finite() { score } else { 0.0 }
    }

    /// The dark regions of `image` that pass the lumen tests, with their appearance scores.
    fn candidates(&mut self, image: &GrayImage) -> Vec<Candidate> {
        let (width, height) = (image.width() as usize, image.height() as usize);
        let pixels = image.pixels();
        let p = &self.params;
        smoothing::signal_mask(pixels, width, height, p.no_signal_level, &mut self.signal);
        smoothing::smooth_over_signal(
            pixels,
            &self.signal,
            width,
            height,
            self.smoothing_px,
            &mut self.smoothing_scratch,
            &mut self.smoothed,
        );
        let Some(tissue_level) = median_level(&self.smoothed, &self.signal) else {
            return Vec::new();
        };
        let threshold = p.dark_fraction * tissue_level;
        if threshold <= 0.0 {
            return Vec::new();
        }
        self.dark.clear();
        self.dark.extend(
            self.smoothed
                .iter()
                .zip(&self.signal)
                .map(|(v, s)| *s && f64::from(*v) < threshold),
        );
        let regions = regions::components(
            &self.dark,
            &self.signal,
            width,
            height,
            &mut self.visited,
            &mut self.stack,
        );
        let pixel_area_mm2 = self.pixel_mm[0] * self.pixel_mm[1];
        let (min_radius, max_radius) = (*p.lumen_radius_mm.start(), *p.lumen_radius_mm.end());
        let area_of = |r: f64| std::f64::consts::PI * r * r;
        // The blur pulls a dark region's edge inwards by up to its radius: a core may be smaller than
        // the lumen, down to half the smallest radius, and the refinement restores the edge.
        let min_core_mm2 = area_of(0.5 * min_radius);
        let max_core_mm2 = area_of(max_radius);
        let reach_px = [self.smoothing_px[0] + 1, self.smoothing_px[1] + 1];
        let mut candidates = Vec::new();
        for region in regions {
            let core_mm2 = region.pixels.len() as f64 * pixel_area_mm2;
            if region.open || core_mm2 < min_core_mm2 || core_mm2 > max_core_mm2 {
                continue;
            }
            let (refined, open) = regions::refine_edge(
                &region.pixels,
                pixels,
                &self.signal,
                width,
                height,
                threshold,
                reach_px,
            );
            if open {
                continue;
            }
            let shape = regions::shape(&refined, width, self.pixel_mm);
            let radius_mm = (shape.area_mm2 / std::f64::consts::PI).sqrt();
            if radius_mm < min_radius
                || radius_mm > max_radius
                || shape.axis_ratio < p.min_axis_ratio
                || shape.ellipse_fill < p.min_ellipse_fill
            {
                continue;
            }
            let mean_level =
                refined.iter().map(|&i| f64::from(pixels[i])).sum::<f64>() / refined.len().max(1) as f64;
            let contrast = (1.0 - mean_level / threshold).clamp(0.0, 1.0);
            let appearance = contrast * shape.ellipse_fill.clamp(0.0, 1.0);
            candidates.push(Candidate {
                pixels: refined,
                shape,
                appearance,
            });
        }
        candidates
    }
}

/// The median smoothed grey level of the pixels with signal, `None` without any.
fn median_level(smoothed: &[f32], signal: &[bool]) -> Option<f64> {
    let mut histogram = [0usize; 256];
    let mut count = 0usize;
    for (v, s) in smoothed.iter().zip(signal) {
        if *s {
            histogram[v.round().clamp(0.0, 255.0) as usize] += 1;
            count += 1;
        }
    }
    if count == 0 {
        return None;
    }
    let half = count.div_ceil(2);
    let mut seen = 0;
    for (level, n) in histogram.iter().enumerate() {
        seen += n;
        if seen >= half {
            return Some(level as f64);
        }
    }
    None
}

/// The mask as an image of the frame's size.
fn mask_image(frame: &GrayImage, mask: Vec<u8>) -> GrayImage {
    GrayImage::new(frame.width(), frame.height(), mask)
        .expect("the mask has width * height pixels of a frame that already has that non-empty size")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::bmode::{BmodeScene, LumenDisc};

    const PIXEL_MM: [f64; 2] = [0.25, 0.25];

    fn segmenter() -> LumenSegmenter {
        LumenSegmenter::new(SegmenterParams::default(), PIXEL_MM).unwrap()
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

    fn disc(centre_px: [f64; 2], radius_px: f64) -> LumenDisc {
        LumenDisc {
            centre_px,
            radius_px,
            wall_px: 2.4,
        }
    }

    fn lumen_pixels_in(mask: &GrayImage, inside: impl Fn(u32, u32) -> bool) -> usize {
        let w = mask.width();
        mask.pixels()
            .iter()
            .enumerate()
            .filter(|(i, v)| **v == 255 && inside(*i as u32 % w, *i as u32 / w))
            .count()
    }

    #[test]
    fn a_dark_disc_in_speckle_is_found_with_its_edge_and_centre() {
        // With and without the bright wall, small to large radii, several speckle draws.
        let mut worst_dice = f64::INFINITY;
        let mut worst_centre_px = 0.0f64;
        for (seed, radius_px, wall_px) in [
            (1, 12.0, 2.4),
            (2, 12.0, 0.0),
            (3, 6.0, 2.4),
            (4, 20.0, 2.4),
            (5, 8.5, 0.0),
        ] {
            let mut scene = BmodeScene::twin_like();
            scene.discs = vec![LumenDisc {
                centre_px: [71.3, 96.6],
                radius_px,
                wall_px,
            }];
            let (frame, truth) = scene.render(seed);
            let found = segmenter().segment(&frame);
            let d = dice(&found.mask, &truth);
            let centroid = found.centroid_px.unwrap();
            let centre_error = (centroid[0] - 71.3).hypot(centroid[1] - 96.6);
            eprintln!(
                "r = {radius_px} px, wall {wall_px} px: Dice {d:.4}, centre error {centre_error:.3} px, confidence {:.3}",
                found.confidence
            );
            worst_dice = worst_dice.min(d);
            worst_centre_px = worst_centre_px.max(centre_error);
            assert!(found.confidence > 0.5, "confidence {}", found.confidence);
            assert_eq!(
                found.area_px,
                found
                    .mask
                    .pixels()
                    .iter()
                    .map(|p| usize::from(*p == 255))
                    .sum::<usize>()
            );
        }
        assert!(worst_dice >= 0.95, "worst Dice {worst_dice:.4}");
        assert!(
            worst_centre_px <= 1.0,
            "worst centre error {worst_centre_px:.3} px"
        );
    }

    #[test]
    fn the_black_of_uncoupled_columns_and_below_the_block_is_not_lumen() {
        let mut scene = BmodeScene::twin_like();
        scene.uncoupled_columns = vec![0..30, 140..150];
        scene.block_bottom_row = Some(160);
        scene.discs = vec![disc([80.0, 110.0], 12.0)];
        let (frame, truth) = scene.render(11);
        let found = segmenter().segment(&frame);
        let black = |c: u32, r: u32| !(30..140).contains(&c) || r >= 160;
        assert_eq!(lumen_pixels_in(&found.mask, black), 0);
        let d = dice(&found.mask, &truth);
        assert!(d >= 0.95, "Dice {d:.4} with the black areas in the frame");

        // Without a vessel the black areas alone give nothing.
        scene.discs.clear();
        let (frame, _) = scene.render(12);
        let found = segmenter().segment(&frame);
        assert_eq!(found.area_px, 0);
        assert!(found.confidence == 0.0 && found.centroid_px.is_none());

        // A vessel cut by the uncoupled band is not a whole lumen: rejected, not merged with the black.
        scene.discs = vec![disc([35.0, 90.0], 12.0)];
        let (frame, _) = scene.render(13);
        let found = segmenter().segment(&frame);
        assert_eq!(lumen_pixels_in(&found.mask, black), 0);
        assert_eq!(found.area_px, 0, "a lumen cut by the uncoupled band was accepted");
    }

    #[test]
    fn a_frame_without_a_lumen_gives_an_empty_mask_and_zero_confidence() {
        let mut scene = BmodeScene::twin_like();
        scene.discs.clear();
        let mut segmenter = segmenter();
        for seed in 20..30 {
            let (frame, _) = scene.render(seed);
            let found = segmenter.segment(&frame);
            assert_eq!(
                found.mask.pixels().iter().filter(|p| **p != 0).count(),
                0,
                "seed {seed}"
            );
            assert_eq!((found.area_px, found.centroid_px), (0, None), "seed {seed}");
            assert!(
                found.confidence == 0.0,
                "seed {seed}: confidence {}",
                found.confidence
            );
        }
        // Too small (0.5 mm radius) and elongated (a 2 x 20 mm slab, a shadow-like band) dark regions
        // are not lumens either.
        scene.discs = vec![disc([40.0, 60.0], 2.0)];
        let (frame, _) = scene.render(31);
        assert_eq!(segmenter.segment(&frame).area_px, 0, "a 0.5 mm disc was taken");
        let (frame, _) = scene.render(32);
        let mut pixels = frame.pixels().to_vec();
        for row in 80..88 {
            for column in 35..115 {
                pixels[row * 150 + column] = 0;
            }
        }
        let slab = GrayImage::new(150, 200, pixels).unwrap();
        assert_eq!(
            segmenter.segment(&slab).area_px,
            0,
            "an elongated dark slab was taken"
        );
    }

    #[test]
    fn with_two_discs_the_one_near_the_previous_lumen_wins() {
        let centres = [[45.0, 100.0], [105.0, 100.0]];
        for tracked in 0..2 {
            let mut segmenter = segmenter();
            let mut scene = BmodeScene::twin_like();
            scene.discs = vec![disc(centres[tracked], 12.0)];
            let (frame, _) = scene.render(40);
            let seen = segmenter.segment(&frame);
            assert!(seen.confidence > 0.5);
            // Both discs, the tracked one moved by about 1 px as between two frames of a sweep.
            let mut now = centres;
            now[tracked] = [now[tracked][0] + 1.0, now[tracked][1] + 0.5];
            scene.discs = now.iter().map(|c| disc(*c, 12.0)).collect();
            let (frame, _) = scene.render(41);
            let found = segmenter.segment(&frame);
            let centroid = found.centroid_px.unwrap();
            let target = now[tracked];
            let error = (centroid[0] - target[0]).hypot(centroid[1] - target[1]);
            assert!(
                error < 1.0,
                "tracked disc {tracked}: centroid {centroid:?}, expected {target:?}"
            );
            assert!(
                found.confidence > 0.8,
                "a steady lumen's confidence {}",
                found.confidence
            );
        }
    }

    #[test]
    fn a_jump_or_an_abrupt_area_change_lowers_the_confidence_and_reset_forgets() {
        let mut segmenter = segmenter();
        let mut scene = BmodeScene::twin_like();
        let mut confidence_at = |segmenter: &mut LumenSegmenter, centre: [f64; 2], radius: f64, seed: u64| {
            scene.discs = vec![disc(centre, radius)];
            let (frame, _) = scene.render(seed);
            segmenter.segment(&frame).confidence
        };
        let steady = confidence_at(&mut segmenter, [60.0, 90.0], 12.0, 50);
        let steady_again = confidence_at(&mut segmenter, [60.5, 90.0], 12.0, 51);
        // 40 px = 10 mm away: consistency 1 / (1 + 5²).
        let jumped = confidence_at(&mut segmenter, [100.5, 90.0], 12.0, 52);
        // Area doubled (radius x 1.41): |ln 2| / 0.3 = 2.3, consistency about 0.16.
        let grown = confidence_at(&mut segmenter, [100.5, 90.0], 17.0, 53);
        eprintln!("confidence: steady {steady:.3}, {steady_again:.3}; jumped {jumped:.3}; grown {grown:.3}");
        assert!(steady_again > 0.8 * steady, "{steady_again} after {steady}");
        assert!(
            jumped < 0.1 * steady_again,
            "a 10 mm jump kept confidence {jumped}"
        );
        assert!(
            grown < 0.25 * steady_again,
            "a doubled area kept confidence {grown}"
        );
        segmenter.reset();
        let after_reset = confidence_at(&mut segmenter, [40.0, 140.0], 12.0, 54);
        assert!(after_reset > 0.8 * steady, "after reset: {after_reset}");
    }

    #[test]
    fn invalid_parameters_name_their_field() {
        type Spoil = fn(&mut SegmenterParams);
        let cases: [(&str, Spoil); 7] = [
            ("lumen_radius_mm", |p| p.lumen_radius_mm = 4.0..=2.0),
            ("smoothing_radius_mm", |p| p.smoothing_radius_mm = f64::NAN),
            ("dark_fraction", |p| p.dark_fraction = 1.0),
            ("min_axis_ratio", |p| p.min_axis_ratio = -0.1),
            ("min_ellipse_fill", |p| p.min_ellipse_fill = 1.5),
            ("jump_scale_mm", |p| p.jump_scale_mm = 0.0),
            ("area_change_scale", |p| p.area_change_scale = f64::INFINITY),
        ];
        for (name, spoil) in cases {
            let mut params = SegmenterParams::default();
            spoil(&mut params);
            match LumenSegmenter::new(params, PIXEL_MM) {
                Err(SegmentError::InvalidParameter { field, .. }) => assert_eq!(field, name),
                other => panic!("{name}: {other:?}"),
            }
        }
        assert_eq!(
            LumenSegmenter::new(SegmenterParams::default(), [0.25, 0.0]).err(),
            Some(SegmentError::InvalidPixelSize([0.25, 0.0]))
        );
    }

    #[test]
    fn odd_frames_and_pixel_sizes_give_a_mask_of_the_frame_size_and_no_lumen_or_panic() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(60);
        for pixel_mm in [[0.25, 0.25], [1e-9, 1e-9], [1e9, 1e9], [0.1, 0.4]] {
            let mut segmenter = LumenSegmenter::new(SegmenterParams::default(), pixel_mm).unwrap();
            for (w, h) in [(1, 1), (1, 300), (300, 1), (2, 2), (3, 7), (150, 200)] {
                let noise: Vec<u8> = (0..w * h).map(|_| rng.random()).collect();
                let frames = [
                    GrayImage::filled(w, h, 0).unwrap(),
                    GrayImage::filled(w, h, 255).unwrap(),
                    GrayImage::new(w, h, noise).unwrap(),
                ];
                for frame in &frames {
                    let found = segmenter.segment(frame);
                    assert_eq!((found.mask.width(), found.mask.height()), (w, h));
                    assert!((0.0..=1.0).contains(&found.confidence));
                    if w < 3 || h < 3 {
                        // Every pixel is on the border: nothing can be enclosed.
                        assert_eq!(found.area_px, 0, "{w}x{h} at {pixel_mm:?}");
                    }
                }
            }
        }
    }
}
