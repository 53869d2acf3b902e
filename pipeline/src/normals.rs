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

/// The probe axis for an outward normal: into the surface.
pub fn probe_axis(outward: &Unit<Vector3<f64>>) -> Unit<Vector3<f64>> {
    -*outward
}
