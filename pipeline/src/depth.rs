//! Reading 3D points out of a depth image registered to colour: neighbourhood deprojection, robust
//! local plane fits, and the lift of a 2D image point to the 3D surface point under it.
//!
//! ```text
//!   pixel (u, v) + depth(u, v) mm --camera.deproject--> p_in_camera_mm
//! ```
//!
//! Kinect depth has holes (0 = no reading: retro-reflective markers, grazing angles, edges) and noise of
//! 1-2 mm per pixel, plus "flying pixels" where the line passes an occluder. [`LiftMethod::RawPixel`]
//! reads the one pixel under the point (what the paper does); [`LiftMethod::WindowMedian`] takes the
//! median of the valid depths around it; [`LiftMethod::LocalPlane`] fits `depth = c + a du + b dv` to
//! the window with outlier rejection and reads it at the point, which averages the noise of dozens of
//! pixels, ignores holes, and is unbiased on a slope (a median of a tilted patch is not, where holes
//! make the patch one-sided).

use nalgebra::{Matrix3, Point2, Point3, SymmetricEigen, Unit, Vector3};

use crate::camera::{CameraIntrinsics, RayPatch};
use crate::images::DepthImage;

/// How a 2D image point becomes a 3D point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LiftMethod {
    /// The depth of the nearest pixel (paper); no point where it has no reading.
    RawPixel,
    /// The median of the valid depths in the window.
    WindowMedian,
    /// A robust plane fit to the window's points, intersected with the pixel's ray.
    #[default]
    LocalPlane,
}

/// Parameters of the 3D lift.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LiftParams {
    /// Method.
    pub method: LiftMethod,
    /// Half-size of the square window, pixels.
    pub window_radius_px: u32,
    /// Fewest valid readings for a fit; below this the window is doubled once, then the point is dropped.
    pub min_points: usize,
}

impl Default for LiftParams {
    fn default() -> Self {
        Self {
            method: LiftMethod::LocalPlane,
            window_radius_px: 4,
            min_points: 8,
        }
    }
}

/// A plane `normal · p = offset` (normal of unit length, pointing towards the camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal, oriented so that it points towards the camera (`normal · centroid < 0`).
    pub normal: Unit<Vector3<f64>>,
    /// A point on the plane (the centroid of the inliers).
    pub centroid: Point3<f64>,
    /// Root-mean-square distance of the inliers to the plane, mm.
    pub rms_mm: f64,
    /// Inliers used in the final fit.
    pub inliers: usize,
}

impl Plane {
    /// Signed distance of `p` from the plane (positive on the camera side).
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&(p - self.centroid))
    }

    /// Where the ray `t * ray` (from the camera centre) meets the plane; `None` when nearly parallel or behind.
    pub fn intersect_ray(&self, ray: &Vector3<f64>) -> Option<Point3<f64>> {
        let denominator = self.normal.dot(ray);
        if denominator.abs() < 1e-6 * ray.norm() {
            return None;
        }
        let t = self.normal.dot(&self.centroid.coords) / denominator;
        (t > 0.0).then(|| Point3::from(ray * t))
    }
}

/// Total-least-squares plane through points (smallest principal axis); `None` for fewer than three
/// points or a degenerate (collinear) set.
pub fn fit_plane_tls(points: &[Point3<f64>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let centroid = Point3::from(points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
    let mut scatter = Matrix3::zeros();
    for p in points {
        let d = p - centroid;
        scatter += d * d.transpose();
    }
    let eigen = SymmetricEigen::new(scatter);
    let mut order = [0usize, 1, 2];
    order.sort_by(|a, b| eigen.eigenvalues[*a].total_cmp(&eigen.eigenvalues[*b]));
    let (smallest, middle) = (eigen.eigenvalues[order[0]], eigen.eigenvalues[order[1]]);
    // Collinear points: the two smallest spreads are both ~0 and the normal is undetermined.
    if middle <= 1e-9 * eigen.eigenvalues[order[2]].max(1e-12) {
        return None;
    }
    let mut normal = eigen.eigenvectors.column(order[0]).into_owned();
    if normal.dot(&centroid.coords) > 0.0 {
        normal = -normal;
    }
    Some(Plane {
        normal: Unit::new_normalize(normal),
        centroid,
        rms_mm: (smallest.max(0.0) / n).sqrt(),
        inliers: points.len(),
    })
}

/// Ordinary least squares `z = a x + b y + c` (the paper's Eq. 5); `None` for a degenerate set.
pub fn fit_plane_z_of_xy(points: &[Point3<f64>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let d = p.coords - mean;
        sxx += d.x * d.x;
        sxy += d.x * d.y;
        syy += d.y * d.y;
        sxz += d.x * d.z;
        syz += d.y * d.z;
    }
    let determinant = sxx * syy - sxy * sxy;
    if determinant.abs() <= 1e-12 * (sxx * syy).max(1e-12) {
        return None;
    }
    let a = (sxz * syy - syz * sxy) / determinant;
    let b = (syz * sxx - sxz * sxy) / determinant;
    // z = a x + b y + c  <=>  (a, b, -1) · p = const; orient towards the camera (negative z).
    let normal = Unit::new_normalize(Vector3::new(a, b, -1.0));
    let centroid = Point3::from(mean);
    let rms = (points
        .iter()
        .map(|p| normal.dot(&(p - centroid)).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some(Plane {
        normal,
        centroid,
        rms_mm: rms,
        inliers: points.len(),
    })
}

/// Median of a slice (sorted in place); `None` when empty.
pub fn median_in_place(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m)
}

/// Robust plane: drop points far from a reference depth (the flying pixels at an occluder's edge, a
/// second surface behind), fit `z = a x + b y + c` by least squares (the paper's Eq. 5 model, the right
/// one for depth noise, which runs along z: a total-least-squares fit of the same points tilts by
/// `~ sigma² sin 2θ / r²`, 1-2° on a surface seen 30° obliquely), then reject residuals beyond
/// `max(3 * 1.4826 * MAD, floor_mm)` twice. `floor_mm` keeps honest sensor noise in. The reference
/// depth is the one of the surface wanted (the readings nearest the query point); `None` takes the
/// median of all points. Falls back to total least squares where `z = f(x, y)` is ill-posed.
pub fn fit_plane_robust(points: &[Point3<f64>], reference_z: Option<f64>, floor_mm: f64) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let median_z = if let Some(z) = reference_z {
        z
    } else {
        let mut depths: Vec<f64> = points.iter().map(|p| p.z).collect();
        median_in_place(&mut depths)?
    };
    let mut deviations: Vec<f64> = points.iter().map(|p| (p.z - median_z).abs()).collect();
    let mad = median_in_place(&mut deviations)?;
    // The first cut is in depth only (a tilted patch spreads in z), so it is generous.
    let depth_gate = (6.0 * 1.4826 * mad).max(4.0 * floor_mm);
    let mut kept: Vec<Point3<f64>> = points
        .iter()
        .copied()
        .filter(|p| (p.z - median_z).abs() <= depth_gate)
        .collect();
    let fit = |points: &[Point3<f64>]| fit_plane_z_of_xy(points).or_else(|| fit_plane_tls(points));
    let mut plane = fit(&kept)?;
    for _ in 0..2 {
        let mut residuals: Vec<f64> = kept.iter().map(|p| plane.signed_distance(p).abs()).collect();
        let mad = median_in_place(&mut residuals)?;
        let gate = (3.0 * 1.4826 * mad).max(floor_mm);
        let inliers: Vec<Point3<f64>> = kept
            .iter()
            .copied()
            .filter(|p| plane.signed_distance(p).abs() <= gate)
            .collect();
        if inliers.len() < 3 || inliers.len() == kept.len() {
            break;
        }
        kept = inliers;
        plane = fit(&kept)?;
    }
    Some(plane)
}

/// A local fit `depth(u, v) = depth_mm + a du + b dv` around a pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthPlaneFit {
    /// Depth at the query pixel, mm.
    pub depth_mm: f64,
    /// Slope along u, mm per pixel.
    pub slope_u: f64,
    /// Slope along v, mm per pixel.
    pub slope_v: f64,
    /// Inliers of the final fit.
    pub inliers: usize,
}

fn solve_depth_plane(samples: &[[f64; 3]]) -> Option<DepthPlaneFit> {
    // Normal equations of z = c + a du + b dv.
    let mut m = Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for [du, dv, z] in samples {
        let x = Vector3::new(1.0, *du, *dv);
        m += x * x.transpose();
        rhs += x * *z;
    }
    let solution = m.try_inverse()? * rhs;
    Some(DepthPlaneFit {
        depth_mm: solution.x,
        slope_u: solution.y,
        slope_v: solution.z,
        inliers: samples.len(),
    })
}

/// Robust least-squares plane of depth over pixel offsets (`[du, dv, depth_mm]`, offsets from the query
/// pixel), evaluated at the query. Well conditioned whatever the noise, because the design is the pixel
/// grid (a total-least-squares plane through a thin strip of noisy points can turn about the strip and
/// extrapolate wildly).
///
/// Outliers (an occluder filling half the window, flying pixels at its edge, a background) go in
/// three steps that never let them set their own gate: a seed fit on the inner half of the window,
/// within `max(4 floor, 2.75 r_inner)` mm of `reference_z` (a surface tilted up to 70°; `r_inner` in
/// mm at that depth, from `mm_per_px`); then every sample within `max(2 floor, 3.5 σ_seed)` of the seed
/// plane; then a last cut at `max(3 σ, floor)`.
pub fn fit_depth_plane_px(
    samples: &[[f64; 3]],
    reference_z: Option<f64>,
    inner_radius_px: f64,
    mm_per_px: f64,
    floor_mm: f64,
) -> Option<DepthPlaneFit> {
    if samples.len() < 3 {
        return None;
    }
    let reference = match reference_z {
        Some(z) => z,
        None => median_in_place(&mut samples.iter().map(|s| s[2]).collect::<Vec<_>>())?,
    };
    let seed_gate = (4.0 * floor_mm).max(2.75 * inner_radius_px * mm_per_px);
    let near_reference = |s: &&[f64; 3]| (s[2] - reference).abs() <= seed_gate;
    let inner: Vec<[f64; 3]> = samples
        .iter()
        .filter(|s| s[0] * s[0] + s[1] * s[1] <= inner_radius_px * inner_radius_px)
        .filter(near_reference)
        .copied()
        .collect();
    let seed_samples: Vec<[f64; 3]> = if inner.len() >= 6 {
        inner
    } else {
        samples.iter().filter(near_reference).copied().collect()
    };
    let seed = solve_depth_plane(&seed_samples)?;
    let residual = |fit: &DepthPlaneFit, s: &[f64; 3]| {
        (s[2] - (fit.depth_mm + fit.slope_u * s[0] + fit.slope_v * s[1])).abs()
    };
    let sigma = |fit: &DepthPlaneFit, set: &[[f64; 3]]| {
        let mut r: Vec<f64> = set.iter().map(|s| residual(fit, s)).collect();
        median_in_place(&mut r).map_or(floor_mm, |mad| 1.4826 * mad)
    };
    let gate = (2.0 * floor_mm).max(3.5 * sigma(&seed, &seed_samples));
    let kept: Vec<[f64; 3]> = samples
        .iter()
        .copied()
        .filter(|s| residual(&seed, s) <= gate)
        .collect();
    let fit = solve_depth_plane(&kept)?;
    let gate = floor_mm.max(3.0 * sigma(&fit, &kept));
    let last: Vec<[f64; 3]> = kept
        .iter()
        .copied()
        .filter(|s| residual(&fit, s) <= gate)
        .collect();
    if last.len() >= 3 && last.len() < kept.len() {
        return solve_depth_plane(&last);
    }
    Some(fit)
}

/// Robust plane of the surface around a point `centre` on it (the normal fits): a seed plane
/// (`z = a x + b y + c`) through the points within `inner_radius_mm` of the centre, every point within
/// `max(2 floor, 3.5 σ_seed)` of it, a last cut at `max(3 σ, floor)`. Points of an occluder or a
/// background never enter the seed, so they cannot set their own gate, however many they are.
pub fn fit_surface_plane_near(
    points: &[Point3<f64>],
    centre: &Point3<f64>,
    inner_radius_mm: f64,
    floor_mm: f64,
) -> Option<Plane> {
    let fit = |points: &[Point3<f64>]| fit_plane_z_of_xy(points).or_else(|| fit_plane_tls(points));
    let inner: Vec<Point3<f64>> = points
        .iter()
        .copied()
        .filter(|p| (p - centre).norm() <= inner_radius_mm)
        .collect();
    if inner.len() < 6 {
        return None;
    }
    let seed = fit(&inner)?;
    let sigma = |plane: &Plane, set: &[Point3<f64>]| {
        let mut r: Vec<f64> = set.iter().map(|p| plane.signed_distance(p).abs()).collect();
        median_in_place(&mut r).map_or(floor_mm, |mad| 1.4826 * mad)
    };
    let gate = (2.0 * floor_mm).max(3.5 * sigma(&seed, &inner));
    let kept: Vec<Point3<f64>> = points
        .iter()
        .copied()
        .filter(|p| seed.signed_distance(p).abs() <= gate)
        .collect();
    let plane = fit(&kept)?;
    let gate = floor_mm.max(3.0 * sigma(&plane, &kept));
    let last: Vec<Point3<f64>> = kept
        .iter()
        .copied()
        .filter(|p| plane.signed_distance(p).abs() <= gate)
        .collect();
    if last.len() >= 3 && last.len() < kept.len() {
        return fit(&last);
    }
    Some(plane)
}

/// A depth image with its camera: deprojects pixels and neighbourhoods.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// Depth, mm.
    pub depth: &'a DepthImage,
    /// The camera it is registered to.
    pub camera: &'a CameraIntrinsics,
    /// Precomputed rays of the region the caller works in (else each pixel is undistorted anew).
    pub rays: Option<&'a RayPatch>,
}

impl<'a> DepthView<'a> {
    /// A view; the depth image must have the camera's size (checked by the loaders).
    pub fn new(depth: &'a DepthImage, camera: &'a CameraIntrinsics) -> Self {
        Self {
            depth,
            camera,
            rays: None,
        }
    }

    /// The same view reading pixel rays from `rays` where it covers them.
    #[must_use]
    pub fn with_rays(self, rays: &'a RayPatch) -> Self {
        Self {
            rays: Some(rays),
            ..self
        }
    }

    /// Depth at pixel `(col, row)` in mm; `None` outside the image or without a reading.
    pub fn depth_mm(&self, col: i64, row: i64) -> Option<f64> {
        if col < 0 || row < 0 || col >= i64::from(self.depth.width()) || row >= i64::from(self.depth.height())
        {
            return None;
        }
        let value = self.depth.get_pixel(col as u32, row as u32).0[0];
        (value > 0).then_some(f64::from(value))
    }

    /// The 3D point of pixel `(col, row)` from its own depth reading.
    pub fn point(&self, col: i64, row: i64) -> Option<Point3<f64>> {
        let depth = self.depth_mm(col, row)?;
        match self.rays.and_then(|patch| patch.ray(col, row)) {
            Some(ray) => ray.map(|r| Point3::from(r * depth)),
            None => self.camera.deproject(Point2::new(col as f64, row as f64), depth),
        }
    }

    /// The valid 3D points in the square window of half-size `radius_px` around `centre`.
    pub fn window_points(&self, centre: Point2<f64>, radius_px: u32) -> Vec<Point3<f64>> {
        let (c, r) = (centre.x.round() as i64, centre.y.round() as i64);
        let radius = i64::from(radius_px);
        let mut points = Vec::with_capacity(((2 * radius + 1) * (2 * radius + 1)) as usize);
        for row in r - radius..=r + radius {
            for col in c - radius..=c + radius {
                if let Some(p) = self.point(col, row) {
                    points.push(p);
                }
            }
        }
        points
    }

    /// The valid readings of the square window around `centre` as `(du, dv, depth_mm)`, offsets in
    /// pixels from `centre` (sub-pixel).
    pub fn window_samples(&self, centre: Point2<f64>, radius_px: u32) -> Vec<[f64; 3]> {
        let (c, r) = (centre.x.round() as i64, centre.y.round() as i64);
        let radius = i64::from(radius_px);
        let mut samples = Vec::with_capacity(((2 * radius + 1) * (2 * radius + 1)) as usize);
        for row in r - radius..=r + radius {
            for col in c - radius..=c + radius {
                if let Some(z) = self.depth_mm(col, row) {
                    samples.push([col as f64 - centre.x, row as f64 - centre.y, z]);
                }
            }
        }
        samples
    }

    /// The 3D surface point seen at a sub-pixel image position.
    pub fn lift(&self, pixel: Point2<f64>, params: &LiftParams) -> Option<Point3<f64>> {
        let ray = self.camera.ray(pixel)?;
        match params.method {
            LiftMethod::RawPixel => {
                let depth = self.depth_mm(pixel.x.round() as i64, pixel.y.round() as i64)?;
                Some(Point3::from(ray * depth))
            }
            LiftMethod::WindowMedian | LiftMethod::LocalPlane => {
                let mut radius = params.window_radius_px.max(1);
                let mut points = self.window_points(pixel, radius);
                if points.len() < params.min_points {
                    radius *= 2;
                    points = self.window_points(pixel, radius);
                }
                if points.len() < params.min_points.max(3) {
                    return None;
                }
                if params.method == LiftMethod::LocalPlane {
                    let samples = self.window_samples(pixel, radius);
                    let reference_z = self.centre_depth_mm(pixel);
                    let depth_guess = reference_z
                        .unwrap_or_else(|| points.iter().map(|p| p.z).sum::<f64>() / points.len() as f64);
                    let mm_per_px = depth_guess / self.camera.mean_focal_px();
                    let inner = (0.5 * f64::from(radius)).max(2.0);
                    if let Some(fit) = fit_depth_plane_px(&samples, reference_z, inner, mm_per_px, 1.0)
                        && fit.inliers >= params.min_points.max(3)
                    {
                        return Some(Point3::from(ray * fit.depth_mm));
                    }
                }
                let mut depths: Vec<f64> = points.iter().map(|p| p.z).collect();
                median_in_place(&mut depths).map(|z| Point3::from(ray * z))
            }
        }
    }

    /// Median of the valid readings in the 3x3 pixels around `pixel` (at least three), the depth of the
    /// surface actually under the point when a window also holds an occluder or a background.
    pub fn centre_depth_mm(&self, pixel: Point2<f64>) -> Option<f64> {
        let (c, r) = (pixel.x.round() as i64, pixel.y.round() as i64);
        let mut depths: Vec<f64> = (-1..=1)
            .flat_map(|dr| (-1..=1).map(move |dc| (c + dc, r + dr)))
            .filter_map(|(col, row)| self.depth_mm(col, row))
            .collect();
        if depths.len() < 3 {
            return None;
        }
        median_in_place(&mut depths)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn tilted_plane_depth(camera: &CameraIntrinsics, noise_sd: f64, seed: u64) -> (DepthImage, Plane) {
        // Plane through (0, 0, 700) with normal towards the camera, tilted 30° about x.
        let normal = Unit::new_normalize(Vector3::new(0.0, 0.5, -(0.75f64).sqrt()));
        let plane = Plane {
            normal,
            centroid: Point3::new(0.0, 0.0, 700.0),
            rms_mm: 0.0,
            inliers: 0,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let depth = DepthImage::from_fn(camera.width, camera.height, |col, row| {
            let ray = camera
                .ray(Point2::new(f64::from(col), f64::from(row)))
                .expect("valid");
            let hit = plane.intersect_ray(&ray).expect("plane faces the camera");
            let noise: f64 = (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0;
            // A hole pattern: every 7th pixel has no reading.
            if (col * 3 + row * 5) % 7 == 0 {
                image::Luma([0])
            } else {
                image::Luma([(hit.z + noise * noise_sd).round() as u16])
            }
        });
        (depth, plane)
    }

    #[test]
    fn local_plane_lift_beats_raw_pixel_on_a_noisy_tilted_plane() {
        let camera = CameraIntrinsics {
            width: 160,
            height: 120,
            cx: 80.0,
            cy: 60.0,
            ..CameraIntrinsics::azure_kinect_720p()
        };
        let (depth, plane) = tilted_plane_depth(&camera, 1.5, 7);
        let view = DepthView::new(&depth, &camera);
        let mut errors = [Vec::new(), Vec::new(), Vec::new()];
        for (k, method) in [
            LiftMethod::RawPixel,
            LiftMethod::WindowMedian,
            LiftMethod::LocalPlane,
        ]
        .into_iter()
        .enumerate()
        {
            let params = LiftParams {
                method,
                ..LiftParams::default()
            };
            for i in 0..200 {
                let pixel = Point2::new(20.0 + (i % 20) as f64 * 6.3, 20.0 + (i / 20) as f64 * 8.1);
                if let Some(p) = view.lift(pixel, &params) {
                    let truth = plane
                        .intersect_ray(&camera.ray(pixel).expect("valid"))
                        .expect("hit");
                    errors[k].push((p - truth).norm());
                }
            }
        }
        let mean = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
        let (raw, median, fitted) = (mean(&errors[0]), mean(&errors[1]), mean(&errors[2]));
        // Raw: 1.5 mm noise plus 1 mm quantisation along the ray; the fit averages ~70 pixels.
        assert!(errors[0].len() < 200, "raw lift loses the hole pixels");
        assert_eq!(errors[2].len(), 200, "the fit covers every point");
        assert!(raw > 1.0, "raw error {raw}");
        assert!(fitted < 0.45, "plane-fit error {fitted} mm");
        assert!(
            fitted < median && fitted < raw / 3.0,
            "raw {raw} median {median} fit {fitted}"
        );
    }

    #[test]
    fn robust_plane_ignores_a_foreground_occluder() {
        let mut points = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                let (x, y) = (f64::from(i), f64::from(j));
                points.push(Point3::new(x, y, 600.0 + 0.2 * x));
            }
        }
        // A third of the window is an occluder 80 mm nearer.
        for i in 0..5 {
            for j in 0..10 {
                points.push(Point3::new(f64::from(i), f64::from(j), 520.0));
            }
        }
        let plane = fit_plane_robust(&points, None, 1.0).expect("fit");
        let expected = Unit::new_normalize(Vector3::new(0.2, 0.0, -1.0));
        assert!(plane.normal.angle(&expected).to_degrees() < 0.5);
        assert_eq!(plane.inliers, 100);
        assert!(
            fit_plane_tls(&[
                Point3::origin(),
                Point3::new(1.0, 1.0, 1.0),
                Point3::new(2.0, 2.0, 2.0)
            ])
            .is_none()
        );
    }
}
