//! Surface normals along the trajectory (paper Sec. II-D, Eq. 5): a least-squares plane through the
//! depth points around each trajectory point. The probe's axis is the opposite of the outward
//! normal: it points into the surface.
//!
//! ```text
//!   trajectory point p (camera, mm) --project--> pixel, window of radius f r / z
//!   window --deproject--> points --plane fit--> outward normal n (towards the camera); probe Z = -n
//! ```
//!
//! [`NormalMethod::PaperLeastSquares`] is Eq. 5 as written: `z = a x + b y + c` by ordinary least
//! squares over every valid depth in the window. Its model is right (depth noise runs along z, so a
//! least-squares fit in z is unbiased where a total-least-squares one tilts), its weakness is
//! robustness: the window also holds the probe or arm in front, the table behind, flying pixels at
//! edges. [`NormalMethod::Robust`] keeps the model and fixes that: only the window's points within 1.5 `radius_mm`
//! (in 3D) of the trajectory point, a seed plane from those within `radius_mm / 2`, which an occluder
//! or background cannot enter, then the points near that plane ([`crate::depth::fit_surface_plane_near`]).

use nalgebra::{Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::depth::{DepthView, fit_plane_z_of_xy, fit_surface_plane_near};

/// The robust neighbourhood reaches the window's corners (√2 r, and a margin for the surface's tilt),
/// so it holds as many points as the paper's window; the 3D distance only drops other surfaces.
const NEIGHBOURHOOD_REACH: f64 = 1.5;

/// How a normal is fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalMethod {
    /// Eq. 5: `z = f(x, y)` by least squares over the whole window.
    PaperLeastSquares,
    /// Points within the radius, outliers rejected, total least squares.
    #[default]
    Robust,
}

/// Parameters of the normal estimation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NormalParams {
    /// Method.
    pub method: NormalMethod,
    /// Half-size of the square window, mm (converted to pixels at the point's depth).
    pub radius_mm: f64,
    /// Fewest points for a fit.
    pub min_points: usize,
}

impl Default for NormalParams {
    fn default() -> Self {
        Self {
            method: NormalMethod::Robust,
            radius_mm: 10.0,
            min_points: 12,
        }
    }
}

/// The outward normal (towards the camera) of the surface at a trajectory point; `None` where the
/// depth around it is too sparse.
pub fn normal_at(
    view: &DepthView<'_>,
    point_mm: &Point3<f64>,
    params: &NormalParams,
) -> Option<Unit<Vector3<f64>>> {
    let pixel = view.camera.project(point_mm)?;
    let radius_px = (view.camera.mean_focal_px() * params.radius_mm / point_mm.z)
        .ceil()
        .clamp(1.0, 200.0) as u32;
    let window = view.window_points(pixel, radius_px);
    let plane = match params.method {
        NormalMethod::PaperLeastSquares => {
            if window.len() < params.min_points {
                return None;
            }
            fit_plane_z_of_xy(&window)?
        }
        NormalMethod::Robust => {
            let near: Vec<Point3<f64>> = window
                .into_iter()
                .filter(|q| (q - point_mm).norm() <= NEIGHBOURHOOD_REACH * params.radius_mm)
                .collect();
            if near.len() < params.min_points {
                return None;
            }
            let plane = fit_surface_plane_near(&near, point_mm, 0.5 * params.radius_mm, 1.0)?;
            if plane.inliers < params.min_points {
                return None;
            }
            plane
        }
    };
    Some(plane.normal)
}

/// Outward normals at every trajectory point (`None` where no fit was possible).
pub fn estimate_normals(
    view: &DepthView<'_>,
    trajectory_mm: &[Point3<f64>],
    params: &NormalParams,
) -> Vec<Option<Unit<Vector3<f64>>>> {
    trajectory_mm.iter().map(|p| normal_at(view, p, params)).collect()
}

/// Fills the gaps of a normal sequence from the nearest fitted neighbours (by index) so that every
/// trajectory point has one; `None` when no point had a normal.
pub fn fill_normal_gaps(normals: &[Option<Unit<Vector3<f64>>>]) -> Option<Vec<Unit<Vector3<f64>>>> {
    let known: Vec<usize> = (0..normals.len()).filter(|i| normals[*i].is_some()).collect();
    if known.is_empty() {
        return None;
    }
    Some(
        (0..normals.len())
            .map(|i| {
                normals[i].unwrap_or_else(|| {
                    let after = known.partition_point(|k| *k < i);
                    let candidates = [after.checked_sub(1), (after < known.len()).then_some(after)];
                    let nearest = candidates
                        .into_iter()
                        .flatten()
                        .min_by_key(|k| known[*k].abs_diff(i))
                        .expect("at least one known normal");
                    normals[known[nearest]].expect("known indices have normals")
                })
            })
            .collect(),
    )
}

/// Replaces normals that disagree with their neighbours along the path (by more than
/// `max_deviation_deg` from the normalised mean of the `half_window` points either side, themselves
/// within that angle of their median direction) with that mean: the fits next to an occluder's edge
/// rest on few points of one side.
pub fn reject_normal_outliers(
    normals: &[Unit<Vector3<f64>>],
    half_window: usize,
    max_deviation_deg: f64,
) -> (Vec<Unit<Vector3<f64>>>, usize) {
    let limit = max_deviation_deg.to_radians();
    let mut replaced = 0;
    let result = (0..normals.len())
        .map(|i| {
            let from = i.saturating_sub(half_window);
            let to = (i + half_window + 1).min(normals.len());
            let neighbours: Vec<&Unit<Vector3<f64>>> =
                (from..to).filter(|j| *j != i).map(|j| &normals[j]).collect();
            if neighbours.len() < 2 {
                return normals[i];
            }
            // Componentwise median, then the mean of the neighbours near it.
            let median_of = |k: usize| {
                let mut v: Vec<f64> = neighbours.iter().map(|n| n[k]).collect();
                crate::depth::median_in_place(&mut v).unwrap_or(0.0)
            };
            let Some(median) = Unit::try_new(Vector3::new(median_of(0), median_of(1), median_of(2)), 1e-9)
            else {
                return normals[i];
            };
            let agreeing: Vector3<f64> = neighbours
                .iter()
                .filter(|n| n.angle(&median) <= limit)
                .map(|n| n.into_inner())
                .sum();
            let Some(local) = Unit::try_new(agreeing, 1e-9) else {
                return normals[i];
            };
            if normals[i].angle(&local) > limit {
                replaced += 1;
                local
            } else {
                normals[i]
            }
        })
        .collect();
    (result, replaced)
}

/// The probe axis for an outward normal: into the surface.
pub fn probe_axis(outward: &Unit<Vector3<f64>>) -> Unit<Vector3<f64>> {
    -*outward
}
