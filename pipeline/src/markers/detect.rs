//! Blob detection in the IR image and the 3D centre of each sphere.

use nalgebra::{Point2, Point3, Vector3};

use super::{
    CentreMethod, CentreSource, MarkerDetection, MarkerFrame, MarkerParams, RejectReason, RejectedBlob,
};
use crate::camera::CameraIntrinsics;
use crate::depth::{DepthView, Plane, fit_plane_robust, median_in_place};
use crate::images::{DepthImage, IrImage};

/// Median IR of a frame, from a histogram of every fourth pixel of every fourth row (exact enough for a
/// threshold, and a few microseconds instead of a sort).
pub fn ir_background_level(ir: &IrImage) -> f64 {
    const SHIFT: u32 = 4;
    let mut histogram = vec![0u32; (usize::from(u16::MAX) >> SHIFT) + 1];
    let (width, height) = (ir.width() as usize, ir.height() as usize);
    let raw = ir.as_raw();
    let mut count = 0u32;
    for row in (0..height).step_by(4) {
        for col in (0..width).step_by(4) {
            histogram[usize::from(raw[row * width + col] >> SHIFT)] += 1;
            count += 1;
        }
    }
    let mut seen = 0u32;
    for (bin, n) in histogram.iter().enumerate() {
        seen += n;
        if 2 * seen >= count {
            return ((bin << SHIFT) as f64) + f64::from(1u32 << (SHIFT - 1));
        }
    }
    0.0
}

/// An 8-connected flood fill over pixels at or above `level` inside `bounds`
/// (`[col0, row0, col1, row1]`, inclusive), from `start`. Stops growing past `max_pixels`.
fn flood(
    raw: &[u16],
    width: usize,
    bounds: [usize; 4],
    start: (usize, usize),
    level: f64,
    visited: &mut [bool],
    max_pixels: usize,
) -> Vec<(usize, usize)> {
    let mut pixels = Vec::new();
    let mut stack = vec![start];
    visited[start.1 * width + start.0] = true;
    while let Some((col, row)) = stack.pop() {
        pixels.push((col, row));
        if pixels.len() > max_pixels {
            break;
        }
        for dr in -1i64..=1 {
            for dc in -1i64..=1 {
                let (c, r) = (col as i64 + dc, row as i64 + dr);
                if c < bounds[0] as i64
                    || r < bounds[1] as i64
                    || c > bounds[2] as i64
                    || r > bounds[3] as i64
                {
                    continue;
                }
                let index = r as usize * width + c as usize;
                if !visited[index] && f64::from(raw[index]) >= level {
                    visited[index] = true;
                    stack.push((c as usize, r as usize));
                }
            }
        }
    }
    pixels
}

/// Finds the markers of one frame. `depth` and `ir` must have the camera's size.
pub fn detect_markers(
    ir: &IrImage,
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    params: &MarkerParams,
) -> MarkerFrame {
    let (width, height) = (ir.width() as usize, ir.height() as usize);
    let raw = ir.as_raw();
    let background = ir_background_level(ir);
    let threshold = (background * params.threshold_over_background)
        .max(background + 64.0)
        .max(256.0);
    let mut frame = MarkerFrame {
        background_ir: background,
        threshold_ir: threshold,
        ..MarkerFrame::default()
    };
    let mut visited = vec![false; width * height];
    let whole = [0, 0, width.saturating_sub(1), height.saturating_sub(1)];
    let view = DepthView::new(depth, camera);
    for row in 0..height {
        let line = &raw[row * width..(row + 1) * width];
        for (col, &value) in line.iter().enumerate() {
            if f64::from(value) < threshold || visited[row * width + col] {
                continue;
            }
            let component = flood(
                raw,
                width,
                whole,
                (col, row),
                threshold,
                &mut visited,
                params.max_area_px,
            );
            if component.len() > params.max_area_px {
                let (c, r) = mean_position(&component);
                frame.rejected.push(RejectedBlob {
                    pixel: [c, r],
                    reason: RejectReason::TooManyPixels,
                });
                continue;
            }
            match measure_blob(raw, width, height, &component, params) {
                Err(rejected) => frame.rejected.push(rejected),
                Ok(blob) => match place_in_3d(&blob, &view, camera, params) {
                    Ok(detection) => frame.markers.push(detection),
                    Err(rejected) => frame.rejected.push(rejected),
                },
            }
        }
    }
    frame
}

/// [`flood`] with a visited map of the box only (blobs are small; the frame is not).
fn flood_in_box(
    raw: &[u16],
    width: usize,
    bounds: [usize; 4],
    start: (usize, usize),
    level: f64,
    max_pixels: usize,
) -> Vec<(usize, usize)> {
    let box_width = bounds[2] - bounds[0] + 1;
    let box_height = bounds[3] - bounds[1] + 1;
    let mut visited = vec![false; box_width * box_height];
    let index = |c: usize, r: usize| (r - bounds[1]) * box_width + (c - bounds[0]);
    let mut pixels = Vec::new();
    let mut stack = vec![start];
    visited[index(start.0, start.1)] = true;
    while let Some((col, row)) = stack.pop() {
        pixels.push((col, row));
        if pixels.len() > max_pixels {
            break;
        }
        for (dc, dr) in [
            (-1i64, -1i64),
            (0, -1),
            (1, -1),
            (-1, 0),
            (1, 0),
            (-1, 1),
            (0, 1),
            (1, 1),
        ] {
            let (c, r) = (col as i64 + dc, row as i64 + dr);
            if c < bounds[0] as i64 || r < bounds[1] as i64 || c > bounds[2] as i64 || r > bounds[3] as i64 {
                continue;
            }
            let (c, r) = (c as usize, r as usize);
            if !visited[index(c, r)] && f64::from(raw[r * width + c]) >= level {
                visited[index(c, r)] = true;
                stack.push((c, r));
            }
        }
    }
    pixels
}

fn mean_position(pixels: &[(usize, usize)]) -> (f64, f64) {
    let n = pixels.len().max(1) as f64;
    let (sc, sr) = pixels
        .iter()
        .fold((0.0, 0.0), |(a, b), (c, r)| (a + *c as f64, b + *r as f64));
    (sc / n, sr / n)
}

/// A blob measured at its own half maximum.
struct Blob {
    centroid: Point2<f64>,
    radius_px: f64,
    axis_ratio: f64,
    peak: u16,
}

fn measure_blob(
    raw: &[u16],
    width: usize,
    height: usize,
    component: &[(usize, usize)],
    params: &MarkerParams,
) -> Result<Blob, RejectedBlob> {
    let (mut c0, mut r0, mut c1, mut r1) = (usize::MAX, usize::MAX, 0, 0);
    let mut peak = (0u16, (0usize, 0usize));
    for &(c, r) in component {
        (c0, r0, c1, r1) = (c0.min(c), r0.min(r), c1.max(c), r1.max(r));
        let v = raw[r * width + c];
        if v > peak.0 {
            peak = (v, (c, r));
        }
    }
    // Local background: median of a frame of pixels around the blob's box.
    let margin = 3 + (c1 - c0).max(r1 - r0) / 2;
    let bounds = [
        c0.saturating_sub(margin),
        r0.saturating_sub(margin),
        (c1 + margin).min(width - 1),
        (r1 + margin).min(height - 1),
    ];
    let mut around: Vec<f64> = Vec::new();
    for r in bounds[1]..=bounds[3] {
        for c in bounds[0]..=bounds[2] {
            let inner = c + 1 >= c0 && c <= c1 + 1 && r + 1 >= r0 && r <= r1 + 1;
            if !inner {
                around.push(f64::from(raw[r * width + c]));
            }
        }
    }
    let local_background = median_in_place(&mut around).unwrap_or(0.0);
    let peak_value = f64::from(peak.0);
    let half = local_background + 0.5 * (peak_value - local_background);
    let region = flood_in_box(raw, width, bounds, peak.1, half, params.max_area_px);
    let (mean_c, mean_r) = mean_position(&region);
    let rejected = |reason| RejectedBlob {
        pixel: [mean_c, mean_r],
        reason,
    };
    if region.len() < params.min_area_px {
        return Err(rejected(RejectReason::TooFewPixels {
            area_px: region.len(),
        }));
    }
    // Shape from the half-maximum region's second moments.
    let n = region.len() as f64;
    let (mut scc, mut scr, mut srr) = (0.0, 0.0, 0.0);
    for &(c, r) in &region {
        let (dc, dr) = (c as f64 - mean_c, r as f64 - mean_r);
        scc += dc * dc;
        scr += dc * dr;
        srr += dr * dr;
    }
    // Each pixel is a unit square, not a point: add its own variance (1/12) per axis.
    let (scc, scr, srr) = (scc / n + 1.0 / 12.0, scr / n, srr / n + 1.0 / 12.0);
    let trace = scc + srr;
    let root = ((scc - srr).powi(2) + 4.0 * scr * scr).sqrt();
    let (major, minor) = (0.5 * (trace + root), (0.5 * (trace - root)).max(1e-12));
    let axis_ratio = (minor / major).sqrt();
    let fill = n / (4.0 * std::f64::consts::PI * (major * minor).sqrt());
    if axis_ratio < params.min_axis_ratio || fill < params.fill_range.0 || fill > params.fill_range.1 {
        return Err(rejected(RejectReason::NotRound { axis_ratio, fill }));
    }
    // Intensity-weighted centroid over the region grown by one pixel (the anti-aliased rim carries
    // the sub-pixel information).
    let mut in_region = vec![false; (bounds[2] - bounds[0] + 1) * (bounds[3] - bounds[1] + 1)];
    let box_width = bounds[2] - bounds[0] + 1;
    for &(c, r) in &region {
        in_region[(r - bounds[1]) * box_width + (c - bounds[0])] = true;
    }
    let (mut sw, mut swc, mut swr) = (0.0, 0.0, 0.0);
    for r in bounds[1]..=bounds[3] {
        for c in bounds[0]..=bounds[2] {
            let near_region = (-1i64..=1).any(|dr| {
                (-1i64..=1).any(|dc| {
                    let (cc, rr) = (c as i64 + dc, r as i64 + dr);
                    cc >= bounds[0] as i64
                        && rr >= bounds[1] as i64
                        && cc <= bounds[2] as i64
                        && rr <= bounds[3] as i64
                        && in_region[(rr as usize - bounds[1]) * box_width + (cc as usize - bounds[0])]
                })
            });
            if near_region {
                let w = (f64::from(raw[r * width + c]) - local_background).max(0.0);
                sw += w;
                swc += w * c as f64;
                swr += w * r as f64;
            }
        }
    }
    let centroid = if sw > 0.0 {
        Point2::new(swc / sw, swr / sw)
    } else {
        Point2::new(mean_c, mean_r)
    };
    Ok(Blob {
        centroid,
        radius_px: (n / std::f64::consts::PI).sqrt(),
        axis_ratio,
        peak: peak.0,
    })
}

/// The skin plane around a marker: seeded by the innermost ring (the skin the sphere rests on; an
/// occluder or the table nearby cannot own it), then every ring point near the seed plane.
fn ring_plane(
    ring: &[Point3<f64>],
    inner_ring: &[Point3<f64>],
    median_z: f64,
    ring_radius_mm: f64,
) -> Option<Plane> {
    let mut inner_depths: Vec<f64> = inner_ring.iter().map(|p| p.z).collect();
    let reference = median_in_place(&mut inner_depths).unwrap_or(median_z);
    let gate = 4.0 + 2.75 * ring_radius_mm;
    let seed_points: Vec<Point3<f64>> = if inner_ring.len() >= 8 { inner_ring } else { ring }
        .iter()
        .copied()
        .filter(|p| (p.z - reference).abs() <= gate)
        .collect();
    let seed = fit_plane_robust(&seed_points, Some(reference), 1.0)?;
    let mut residuals: Vec<f64> = seed_points
        .iter()
        .map(|p| seed.signed_distance(p).abs())
        .collect();
    let sigma = 1.4826 * median_in_place(&mut residuals)?;
    let gate = (3.5 * sigma).max(2.0);
    let near: Vec<Point3<f64>> = ring
        .iter()
        .copied()
        .filter(|p| seed.signed_distance(p).abs() <= gate)
        .collect();
    fit_plane_robust(&near, None, 1.0).or(Some(seed))
}

fn place_in_3d(
    blob: &Blob,
    view: &DepthView<'_>,
    camera: &CameraIntrinsics,
    params: &MarkerParams,
) -> Result<MarkerDetection, RejectedBlob> {
    let rejected = |reason| RejectedBlob {
        pixel: [blob.centroid.x, blob.centroid.y],
        reason,
    };
    let ray = camera.ray(blob.centroid).ok_or(rejected(RejectReason::NoDepth))?;
    let unit_ray = ray.normalize();
    let radius_mm = params.sphere_radius_mm;
    let inner = blob.radius_px * params.ring_inner_factor + params.ring_gap_px;
    let outer = (blob.radius_px * params.ring_outer_factor).max(inner + 6.0);
    let mut ring = Vec::new();
    let mut inner_ring = Vec::new();
    let reach = outer.ceil() as i64;
    let (cc, cr) = (blob.centroid.x.round() as i64, blob.centroid.y.round() as i64);
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            let (c, r) = (cc + dc, cr + dr);
            let distance = Point2::new(c as f64 - blob.centroid.x, r as f64 - blob.centroid.y)
                .coords
                .norm();
            if distance >= inner
                && distance <= outer
                && let Some(p) = view.point(c, r)
            {
                ring.push(p);
                if distance <= inner + 3.0 {
                    inner_ring.push(p);
                }
            }
        }
    }
    let centre = if ring.len() >= params.min_ring_points {
        let mut depths: Vec<f64> = ring.iter().map(|p| p.z).collect();
        let median_z = median_in_place(&mut depths).expect("ring is not empty");
        let by_median = || {
            // The skin point on the ray, then one radius back towards the camera.
            let skin = ray * median_z;
            (
                Point3::from(skin - unit_ray * radius_mm),
                CentreSource::RingMedian,
            )
        };
        match params.centre_method {
            CentreMethod::RingMedian => Some(by_median()),
            CentreMethod::RingPlane => {
                let on_plane = ring_plane(
                    &ring,
                    &inner_ring,
                    median_z,
                    outer * median_z / camera.mean_focal_px(),
                )
                .and_then(|plane| {
                    let facing = plane.normal.dot(&ray);
                    (facing < -0.2 * ray.norm()).then(|| {
                        // n · (t ray - c) = R  =>  t = (n · c + R) / (n · ray)
                        let t = (plane.normal.dot(&plane.centroid.coords) + radius_mm) / facing;
                        (Point3::from(ray * t), CentreSource::RingPlane)
                    })
                });
                Some(on_plane.unwrap_or_else(by_median))
            }
        }
    } else {
        None
    }
    .or_else(|| sphere_from_surface(blob, view, camera, radius_mm).map(|c| (c, CentreSource::SphereSurface)));
    let (centre, centre_source) = centre.ok_or(rejected(RejectReason::NoDepth))?;
    let distance = centre.coords.norm();
    let expected_radius_px =
        camera.mean_focal_px() * radius_mm / (distance * distance - radius_mm * radius_mm).max(1.0).sqrt();
    let ratio = blob.radius_px / expected_radius_px;
    if ratio < params.radius_ratio_range.0 || ratio > params.radius_ratio_range.1 {
        return Err(rejected(RejectReason::WrongSize {
            radius_px: blob.radius_px,
            expected_radius_px,
        }));
    }
    Ok(MarkerDetection {
        pixel: [blob.centroid.x, blob.centroid.y],
        radius_px: blob.radius_px,
        expected_radius_px,
        axis_ratio: blob.axis_ratio,
        peak_ir: blob.peak,
        centre_camera_mm: [centre.x, centre.y, centre.z],
        centre_source,
    })
}

/// A sphere of the known radius through the depth readings on the marker itself (cameras that do
/// measure retro-reflectors); Gauss-Newton from one radius behind the median reading.
fn sphere_from_surface(
    blob: &Blob,
    view: &DepthView<'_>,
    camera: &CameraIntrinsics,
    radius_mm: f64,
) -> Option<Point3<f64>> {
    let reach = (0.8 * blob.radius_px).floor() as i64;
    let (cc, cr) = (blob.centroid.x.round() as i64, blob.centroid.y.round() as i64);
    let points: Vec<Point3<f64>> = (-reach..=reach)
        .flat_map(|dr| (-reach..=reach).map(move |dc| (cc + dc, cr + dr)))
        .filter_map(|(c, r)| view.point(c, r))
        .collect();
    if points.len() < 5 {
        return None;
    }
    let mut depths: Vec<f64> = points.iter().map(|p| p.z).collect();
    let median_z = median_in_place(&mut depths)?;
    let ray = camera.ray(blob.centroid)?;
    let mut centre = Point3::from(ray * median_z + ray.normalize() * radius_mm);
    for _ in 0..8 {
        let mut normal_matrix = nalgebra::Matrix3::zeros();
        let mut gradient = Vector3::zeros();
        for p in &points {
            let d = centre - p;
            let length = d.norm().max(1e-9);
            let direction = d / length;
            let residual = length - radius_mm;
            normal_matrix += direction * direction.transpose();
            gradient += direction * residual;
        }
        let step = normal_matrix.try_inverse()? * gradient;
        centre -= step;
        if step.norm() < 1e-4 {
            break;
        }
    }
    Some(centre)
}
