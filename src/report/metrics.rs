//! Measurements for the sweep report: trajectory errors (the paper's Fig. 5) and the vessel centre-line
//! error of a compounded volume (how well the stitched parts line up, the paper's Fig. 7).

use marus_engine::Volume;
use nalgebra::{Point3, Vector3};
use serde::Serialize;

/// Mean and standard deviation of a set of errors, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct ErrorSummary {
    /// Mean, mm.
    pub mean: f64,
    /// Standard deviation, mm.
    pub sd: f64,
    /// Largest value, mm.
    pub max: f64,
    /// Number of samples.
    pub n: usize,
}

impl ErrorSummary {
    /// Statistics of `values` (zeros when empty).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            sd: var.sqrt(),
            max: values.iter().copied().fold(0.0, f64::max),
            n: values.len(),
        }
    }
}

/// Distance from `p` to the polyline `line`, measured in the plane perpendicular to `normal` (the surface
/// normal): the error in the probe's X-Y plane, as the paper reports it (depth is held by force control).
pub fn tangential_distance_to_polyline(p: &Point3<f64>, line: &[Point3<f64>], normal: &Vector3<f64>) -> f64 {
    let n = normal.try_normalize(1e-12).unwrap_or_else(Vector3::z);
    let flatten = |v: Vector3<f64>| v - n * n.dot(&v);
    let mut best = f64::INFINITY;
    for w in line.windows(2) {
        let (a, b) = (flatten(w[0].coords), flatten(w[1].coords));
        let q = flatten(p.coords);
        let ab = b - a;
        let t = if ab.norm_squared() > 0.0 {
            ((q - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
        } else {
            0.0
        };
        best = best.min((a + ab * t - q).norm());
    }
    best
}

/// Trilinear sample of a u8 volume at a reference-space point; `None` outside the volume.
pub fn sample(volume: &Volume, p: &Point3<f64>) -> Option<f64> {
    let idx = volume.geometry.volume_from_reference() * p.to_homogeneous();
    let [nx, ny, nz] = volume.geometry.dims;
    let (x, y, z) = (idx.x, idx.y, idx.z);
    if x < 0.0
        || y < 0.0
        || z < 0.0
        || x > f64::from(nx - 1)
        || y > f64::from(ny - 1)
        || z > f64::from(nz - 1)
    {
        return None;
    }
    let (x0, y0, z0) = (x.floor() as u32, y.floor() as u32, z.floor() as u32);
    let (fx, fy, fz) = (x - f64::from(x0), y - f64::from(y0), z - f64::from(z0));
    let mut acc = 0.0;
    for (dz, wz) in [(0, 1.0 - fz), (1, fz)] {
        for (dy, wy) in [(0, 1.0 - fy), (1, fy)] {
            for (dx, wx) in [(0, 1.0 - fx), (1, fx)] {
                let w = wx * wy * wz;
                if w > 0.0 {
                    let v = volume.get(
                        (x0 + dx).min(nx - 1),
                        (y0 + dy).min(ny - 1),
                        (z0 + dz).min(nz - 1),
                    )?;
                    acc += w * f64::from(v);
                }
            }
        }
    }
    Some(acc)
}

/// The vessel found in one cross-section of the volume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VesselSection {
    /// Arc length along the true centre line, mm.
    pub s_mm: f64,
    /// Distance of the lumen centroid from the true centre, mm (`None`: no lumen found).
    pub error_mm: Option<f64>,
}

/// How well a volume shows a vessel along its true centre line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VesselMeasurement {
    /// Sections with imaged tissue around the centre line.
    pub sections: Vec<VesselSection>,
    /// Mean error over the sections, a missing lumen counting as the search radius, mm.
    pub mean_error_mm: f64,
    /// Largest error (missing counts as the search radius), mm.
    pub max_error_mm: f64,
    /// Fraction of the sections where the lumen was found within `tolerance_mm` of the truth.
    pub fraction_within_tolerance: f64,
    /// Largest jump of the lumen centroid between consecutive sections, mm (a break in the vessel).
    pub max_jump_mm: f64,
}

/// Settings of [`measure_vessel`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VesselSearch {
    /// Spacing of the cross-sections along the centre line, mm.
    pub step_mm: f64,
    /// Radius of the disc searched around the true centre, mm.
    pub search_radius_mm: f64,
    /// Sampling step inside a section, mm.
    pub pixel_mm: f64,
    /// A voxel is lumen when darker than this fraction of the section's median tissue value.
    pub dark_fraction: f64,
    /// Fewest covered samples (value > 0) in a section for it to count, as a fraction of the disc.
    pub min_coverage: f64,
    /// "Within" for [`VesselMeasurement::fraction_within_tolerance`], mm.
    pub tolerance_mm: f64,
}

impl Default for VesselSearch {
    fn default() -> Self {
        Self {
            step_mm: 1.0,
            search_radius_mm: 12.0,
            pixel_mm: 0.25,
            dark_fraction: 0.35,
            min_coverage: 0.6,
            tolerance_mm: 1.5,
        }
    }
}

/// A compounded volume with what was imaged: `coverage[i] > 0` where at least one frame reached voxel `i`
/// (the compounder's accumulation buffer). Without it, non-zero voxels count as imaged (an anechoic
/// lumen can be exactly zero, so pass the coverage when there is one).
#[derive(Debug, Clone, Copy)]
pub struct Imaged<'a> {
    /// The voxels.
    pub volume: &'a Volume,
    /// Per voxel, non-zero where imaged.
    pub coverage: Option<&'a [u16]>,
}

impl Imaged<'_> {
    /// Trilinear sample at `p`, `None` outside the volume or where the nearest voxel was not imaged.
    fn sample(&self, p: &Point3<f64>) -> Option<f64> {
        let value = sample(self.volume, p)?;
        match self.coverage {
            Some(coverage) => {
                let idx = self.volume.geometry.volume_from_reference() * p.to_homogeneous();
                let [nx, ny, nz] = self.volume.geometry.dims;
                let (i, j, k) = (idx.x.round() as u32, idx.y.round() as u32, idx.z.round() as u32);
                let imaged = i < nx
                    && j < ny
                    && k < nz
                    && coverage
                        .get(self.volume.geometry.index(i, j, k))
                        .is_some_and(|c| *c > 0);
                imaged.then_some(value)
            }
            None => (value > 0.0).then_some(value),
        }
    }
}

/// Finds the dark lumen in cross-sections perpendicular to the true centre line (reference frame of the
/// volume) and measures its centroid's distance from the truth. Without `evaluate_at`, sections the
/// volume did not image are skipped; with it (arc lengths along the centre line, e.g. the sections a
/// compensated volume imaged), exactly those sections are measured and an unimaged one counts as a
/// missing lumen — so a volume whose parts landed elsewhere is not excused for it.
pub fn measure_vessel(
    imaged: &Imaged<'_>,
    centerline: &[Point3<f64>],
    vessel_radius_mm: f64,
    search: &VesselSearch,
    evaluate_at: Option<&[f64]>,
) -> VesselMeasurement {
    let mut sections = Vec::new();
    let mut centroids: Vec<Option<Point3<f64>>> = Vec::new();
    let mut s_base = 0.0;
    for w in centerline.windows(2) {
        let (a, b) = (w[0], w[1]);
        let length = (b - a).norm();
        if length <= 0.0 {
            continue;
        }
        let tangent = (b - a) / length;
        let u = tangent
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or_else(|| tangent.cross(&Vector3::y()).normalize());
        let v = tangent.cross(&u);
        let local: Vec<f64> = if let Some(arcs) = evaluate_at {
            arcs.iter()
                .map(|s| s - s_base)
                .filter(|s| (0.0..length).contains(s))
                .collect()
        } else {
            // Sections every step_mm of the whole centre line, wherever this piece starts.
            let first = (s_base / search.step_mm).ceil() * search.step_mm - s_base;
            let count = if first <= length {
                ((length - first) / search.step_mm).floor() as usize + 1
            } else {
                0
            };
            (0..count).map(|i| first + i as f64 * search.step_mm).collect()
        };
        for s in local {
            let centre = a + tangent * s;
            match measure_section(imaged, &centre, &u, &v, vessel_radius_mm, search) {
                Some((section, centroid)) => {
                    sections.push(VesselSection {
                        s_mm: s_base + s,
                        error_mm: section,
                    });
                    centroids.push(centroid);
                }
                None if evaluate_at.is_some() => {
                    sections.push(VesselSection {
                        s_mm: s_base + s,
                        error_mm: None,
                    });
                    centroids.push(None);
                }
                None => {}
            }
        }
        s_base += length;
    }
    let errors: Vec<f64> = sections
        .iter()
        .map(|s| s.error_mm.unwrap_or(search.search_radius_mm))
        .collect();
    let n = errors.len().max(1) as f64;
    let within = sections
        .iter()
        .filter(|s| s.error_mm.is_some_and(|e| e <= search.tolerance_mm))
        .count();
    let max_jump_mm = centroids
        .windows(2)
        .map(|w| match (w[0], w[1]) {
            (Some(a), Some(b)) => (b - a).norm(),
            _ => search.search_radius_mm,
        })
        .fold(0.0, f64::max);
    VesselMeasurement {
        mean_error_mm: errors.iter().sum::<f64>() / n,
        max_error_mm: errors.iter().copied().fold(0.0, f64::max),
        fraction_within_tolerance: within as f64 / n,
        max_jump_mm,
        sections,
    }
}

/// One section: `(error, centroid)`, or `None` when the section is not imaged.
fn measure_section(
    imaged: &Imaged<'_>,
    centre: &Point3<f64>,
    u: &Vector3<f64>,
    v: &Vector3<f64>,
    vessel_radius_mm: f64,
    search: &VesselSearch,
) -> Option<(Option<f64>, Option<Point3<f64>>)> {
    let r = search.search_radius_mm;
    let steps = (r / search.pixel_mm).ceil() as i32;
    let mut samples = Vec::new();
    let mut disc = 0usize;
    for i in -steps..=steps {
        for j in -steps..=steps {
            let (a, b) = (f64::from(i) * search.pixel_mm, f64::from(j) * search.pixel_mm);
            if a * a + b * b > r * r {
                continue;
            }
            disc += 1;
            let p = centre + u * a + v * b;
            if let Some(value) = imaged.sample(&p) {
                samples.push((p, value));
            }
        }
    }
    if (samples.len() as f64) < search.min_coverage * disc as f64 {
        return None;
    }
    let mut values: Vec<f64> = samples.iter().map(|s| s.1).collect();
    values.sort_by(f64::total_cmp);
    let median = values[values.len() / 2];
    let threshold = median * search.dark_fraction;
    let dark: Vec<Point3<f64>> = samples.iter().filter(|s| s.1 < threshold).map(|s| s.0).collect();
    // A lumen is a dark area of at least a quarter of the vessel's cross-section.
    let min_area = 0.25 * std::f64::consts::PI * vessel_radius_mm * vessel_radius_mm;
    if (dark.len() as f64) * search.pixel_mm * search.pixel_mm < min_area {
        return Some((None, None));
    }
    // The dark cluster nearest the truth: grow from the dark sample nearest the centre.
    let seed = dark
        .iter()
        .min_by(|a, b| (*a - centre).norm().total_cmp(&(*b - centre).norm()))?;
    let link = 2.5 * search.pixel_mm;
    let mut cluster = vec![*seed];
    let mut remaining: Vec<Point3<f64>> = dark.iter().copied().filter(|p| p != seed).collect();
    let mut frontier = vec![*seed];
    while let Some(p) = frontier.pop() {
        let (near, far): (Vec<_>, Vec<_>) = remaining.into_iter().partition(|q| (q - p).norm() <= link);
        remaining = far;
        cluster.extend(&near);
        frontier.extend(near);
    }
    if (cluster.len() as f64) * search.pixel_mm * search.pixel_mm < min_area {
        return Some((None, None));
    }
    let centroid =
        Point3::from(cluster.iter().map(|p| p.coords).sum::<Vector3<f64>>() / cluster.len() as f64);
    Some((Some((centroid - centre).norm()), Some(centroid)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use marus_engine::VolumeGeometry;

    /// A bright block with a dark tube of radius 3 mm along x at (y, z) = (dy, -20).
    fn tube_volume(dy: f64) -> Volume {
        let geometry = VolumeGeometry::new(
            Point3::new(-30.0, -20.0, -40.0).coords,
            Vector3::repeat(0.5),
            [121, 81, 81],
        )
        .unwrap();
        let mut volume = Volume::zeros(geometry);
        for k in 0..81u32 {
            for j in 0..81u32 {
                for i in 0..121u32 {
                    let p = volume
                        .geometry
                        .voxel_centre_mm(f64::from(i), f64::from(j), f64::from(k));
                    let r = ((p.y - dy).powi(2) + (p.z + 20.0).powi(2)).sqrt();
                    let idx = volume.geometry.index(i, j, k);
                    volume.voxels[idx] = if r < 3.0 {
                        8
                    } else {
                        120 + ((i * 7 + j * 13 + k * 5) % 40) as u8
                    };
                }
            }
        }
        volume
    }

    #[test]
    fn finds_a_tube_where_it_is_and_reports_the_offset_when_moved() {
        let line = [Point3::new(-20.0, 0.0, -20.0), Point3::new(20.0, 0.0, -20.0)];
        let volume = tube_volume(0.0);
        let on = measure_vessel(
            &Imaged {
                volume: &volume,
                coverage: None,
            },
            &line,
            3.0,
            &VesselSearch::default(),
            None,
        );
        assert!(on.sections.len() >= 38, "{} sections", on.sections.len());
        assert!(on.mean_error_mm < 0.2, "mean {}", on.mean_error_mm);
        assert!((on.fraction_within_tolerance - 1.0).abs() < 1e-12);
        let volume = tube_volume(4.0);
        let moved = measure_vessel(
            &Imaged {
                volume: &volume,
                coverage: None,
            },
            &line,
            3.0,
            &VesselSearch::default(),
            None,
        );
        // A lumen of exact zeros is found when the coverage says it was imaged.
        let mut black = tube_volume(0.0);
        for v in &mut black.voxels {
            if *v == 8 {
                *v = 0;
            }
        }
        let coverage = vec![1u16; black.voxels.len()];
        let without = measure_vessel(
            &Imaged {
                volume: &black,
                coverage: None,
            },
            &line,
            3.0,
            &VesselSearch::default(),
            None,
        );
        let with = measure_vessel(
            &Imaged {
                volume: &black,
                coverage: Some(&coverage),
            },
            &line,
            3.0,
            &VesselSearch::default(),
            None,
        );
        // Sections asked for beyond the volume count as missing.
        let arcs: Vec<f64> = (0..60).map(f64::from).collect();
        let forced = measure_vessel(
            &Imaged {
                volume: &volume,
                coverage: None,
            },
            &line,
            3.0,
            &VesselSearch::default(),
            Some(&arcs),
        );
        assert_eq!(
            forced.sections.len(),
            40,
            "the 40 mm line has sections at 0..39 mm"
        );
        assert!(
            without.fraction_within_tolerance < 0.01,
            "zeros alone look unimaged"
        );
        assert!(with.mean_error_mm < 0.2 && (with.fraction_within_tolerance - 1.0).abs() < 1e-12);
        assert!(
            (moved.mean_error_mm - 4.0).abs() < 0.3,
            "mean {}",
            moved.mean_error_mm
        );
        assert!(moved.fraction_within_tolerance < 0.01);
    }

    #[test]
    fn tangential_distance_ignores_the_normal_component() {
        let line = [Point3::new(0.0, 0.0, 0.0), Point3::new(10.0, 0.0, 0.0)];
        let d = tangential_distance_to_polyline(&Point3::new(5.0, 2.0, 7.0), &line, &Vector3::z());
        assert!((d - 2.0).abs() < 1e-12);
        let stats = ErrorSummary::of(&[1.0, 3.0]);
        assert!(
            (stats.mean - 2.0).abs() < 1e-12
                && (stats.sd - 1.0).abs() < 1e-12
                && (stats.max - 3.0).abs() < 1e-12
        );
    }
}
