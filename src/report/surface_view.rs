//! Headless pictures of surface meshes for `report.html`: a small software rasteriser (orthographic
//! camera, depth buffer, Lambert shading with the light at the viewer) that needs no GPU and no window,
//! so a report written on a headless machine shows the vessel surfaces as a GPU viewer would.
//!
//! The cameras are set on the vessel's own principal axes, shared by every mesh drawn with them, so the
//! compensated and uncompensated surfaces appear at the same place and scale:
//! ```text
//!   vertices --covariance--> long, middle and short axes
//!   "across":  looking along the short axis, the long axis to the right (the vessel laid out flat)
//!   "oblique": that camera tilted 30 degrees along the vessel (about the middle axis), then turned
//!              60 degrees about the long axis: the vessel level in the picture, seen from above a side
//! ```
//! A 10 mm scale bar is drawn in the bottom left corner of every picture.

use image::{Rgb, RgbImage};
use marus_engine::surface::Mesh;
use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};

/// An orthographic camera: the picture's right and up directions, the direction it looks along, the
/// point at the picture's centre, and the scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    /// What the view shows, for the caption.
    pub name: &'static str,
    right: Vector3<f64>,
    up: Vector3<f64>,
    forward: Vector3<f64>,
    centre: Point3<f64>,
    px_per_mm: f64,
    width: u32,
    height: u32,
}

/// Length of the scale bar, mm.
pub const SCALE_BAR_MM: f64 = 10.0;
/// Margin left around the framed meshes, as a fraction of the picture.
const MARGIN: f64 = 0.08;
const BACKGROUND: Rgb<u8> = Rgb([255, 255, 255]);
const SCALE_BAR: Rgb<u8> = Rgb([0, 0, 0]);
/// Shading: a face turned away from the light keeps this much of its colour.
const AMBIENT: f64 = 0.25;

impl Camera {
    /// A camera looking along `forward` with `up` up (both reference frame; `up` is made perpendicular
    /// to `forward`), framing every vertex of `meshes` in a `width` x `height` picture.
    /// `None` when the meshes have no vertex or the directions are degenerate.
    pub fn framing(
        name: &'static str,
        forward: Vector3<f64>,
        up: Vector3<f64>,
        meshes: &[&Mesh],
        width: u32,
        height: u32,
    ) -> Option<Self> {
        let forward = forward.try_normalize(1e-12)?;
        let up = (up - forward * up.dot(&forward)).try_normalize(1e-12)?;
        let right = up.cross(&forward);
        let vertices = || {
            meshes
                .iter()
                .flat_map(|m| m.vertices_mm.iter())
                .map(|&v| Point3::from(v))
        };
        let (mut low, mut high) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        let mut any = false;
        for p in vertices() {
            any = true;
            let (u, v) = (p.coords.dot(&right), p.coords.dot(&up));
            low = [low[0].min(u), low[1].min(v)];
            high = [high[0].max(u), high[1].max(v)];
        }
        if !any || width == 0 || height == 0 {
            return None;
        }
        let extent = [(high[0] - low[0]).max(1e-6), (high[1] - low[1]).max(1e-6)];
        let usable = 1.0 - 2.0 * MARGIN;
        let px_per_mm = (f64::from(width) * usable / extent[0]).min(f64::from(height) * usable / extent[1]);
        let mid = [f64::midpoint(low[0], high[0]), f64::midpoint(low[1], high[1])];
        // Depth does not matter to an orthographic camera: the centre sits at the origin's depth.
        let centre = Point3::from(right * mid[0] + up * mid[1]);
        Some(Self {
            name,
            right,
            up,
            forward,
            centre,
            px_per_mm,
            width,
            height,
        })
    }

    /// The picture's scale, pixels per mm.
    pub fn px_per_mm(&self) -> f64 {
        self.px_per_mm
    }

    /// Picture column, row (both pixels, row 0 at the top) and depth (mm along the view) of `p`.
    fn project(&self, p: &Point3<f64>) -> [f64; 3] {
        let d = p - self.centre;
        [
            f64::from(self.width) / 2.0 + d.dot(&self.right) * self.px_per_mm,
            f64::from(self.height) / 2.0 - d.dot(&self.up) * self.px_per_mm,
            d.dot(&self.forward),
        ]
    }
}

/// The two cameras of the vessel pictures ("across" and "oblique", see the module doc), on the
/// principal axes of the vertices of `axes_of`, framing every vertex of `meshes`. `None` when `axes_of`
/// has fewer than three vertices.
pub fn vessel_cameras(axes_of: &[&Mesh], meshes: &[&Mesh], width: u32, height: u32) -> Option<[Camera; 2]> {
    let points: Vec<Vector3<f64>> = axes_of
        .iter()
        .flat_map(|m| m.vertices_mm.iter())
        .map(|&v| Vector3::from(v))
        .collect();
    if points.len() < 3 {
        return None;
    }
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let covariance = points
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<Matrix3<f64>>();
    let eigen = covariance.symmetric_eigen();
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let axis = |k: usize| eigen.eigenvectors.column(order[k]).into_owned();
    let (long, middle, short) = (axis(0), axis(1), axis(2));
    let across = Camera::framing("across", short, middle, meshes, width, height)?;
    // Tilted along the vessel first, then turned about it: the long axis stays level in the picture.
    let turn = Rotation3::from_axis_angle(&Unit::new_normalize(long), 60f64.to_radians())
        * Rotation3::from_axis_angle(&Unit::new_normalize(middle), 30f64.to_radians());
    let oblique = Camera::framing("oblique", turn * short, turn * middle, meshes, width, height)?;
    Some([across, oblique])
}

/// `mesh` seen by `camera` in `colour`, shaded, on a white background, with the scale bar.
pub fn render(mesh: &Mesh, camera: &Camera, colour: [u8; 3]) -> RgbImage {
    let (width, height) = (camera.width, camera.height);
    let mut picture = RgbImage::from_pixel(width, height, BACKGROUND);
    let mut depth = vec![f64::INFINITY; width as usize * height as usize];
    let projected: Vec<[f64; 3]> = mesh
        .vertices_mm
        .iter()
        .map(|&v| camera.project(&Point3::from(v)))
        .collect();
    for triangle in &mesh.triangles {
        let Some(corners) = triangle
            .iter()
            .map(|&i| projected.get(i as usize).copied())
            .collect::<Option<Vec<_>>>()
        else {
            continue;
        };
        let world: Vec<Vector3<f64>> = triangle
            .iter()
            .map(|&i| Vector3::from(mesh.vertices_mm[i as usize]))
            .collect();
        let Some(normal) = (world[1] - world[0])
            .cross(&(world[2] - world[0]))
            .try_normalize(1e-15)
        else {
            continue;
        };
        // The light is at the viewer; both sides lit so that a surface cut open by the volume's border
        // still reads as a surface from inside.
        let shade = AMBIENT + (1.0 - AMBIENT) * normal.dot(&camera.forward).abs();
        let pixel = Rgb(colour.map(|c| (f64::from(c) * shade).round() as u8));
        fill_triangle(
            &mut picture,
            &mut depth,
            [corners[0], corners[1], corners[2]],
            pixel,
        );
    }
    draw_scale_bar(&mut picture, camera.px_per_mm);
    picture
}

/// Rasterises one projected triangle with a depth test (pixel centres inside it, either winding).
fn fill_triangle(picture: &mut RgbImage, depth: &mut [f64], [a, b, c]: [[f64; 3]; 3], pixel: Rgb<u8>) {
    let (width, height) = (picture.width(), picture.height());
    let edge =
        |p: &[f64; 3], q: &[f64; 3], x: f64, y: f64| (q[0] - p[0]) * (y - p[1]) - (q[1] - p[1]) * (x - p[0]);
    let area = edge(&a, &b, c[0], c[1]);
    if area.abs() < 1e-12 {
        return;
    }
    let column_range = |lo: f64, hi: f64, n: u32| {
        let first = (lo - 0.5).ceil().max(0.0);
        let last = (hi - 0.5).floor().min(f64::from(n) - 1.0);
        (first as i64, last as i64)
    };
    let (x0, x1) = column_range(a[0].min(b[0]).min(c[0]), a[0].max(b[0]).max(c[0]), width);
    let (y0, y1) = column_range(a[1].min(b[1]).min(c[1]), a[1].max(b[1]).max(c[1]), height);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            let wa = edge(&b, &c, px, py) / area;
            let wb = edge(&c, &a, px, py) / area;
            let wc = 1.0 - wa - wb;
            if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                continue;
            }
            let z = wa * a[2] + wb * b[2] + wc * c[2];
            let index = y as usize * width as usize + x as usize;
            if z < depth[index] {
                depth[index] = z;
                picture.put_pixel(x as u32, y as u32, pixel);
            }
        }
    }
}

/// A bar [`SCALE_BAR_MM`] long, 3 pixels thick, in the bottom left corner.
fn draw_scale_bar(picture: &mut RgbImage, px_per_mm: f64) {
    let (width, height) = (picture.width(), picture.height());
    let length = (SCALE_BAR_MM * px_per_mm).round() as u32;
    let (left, bottom) = (8u32, height.saturating_sub(8));
    for y in bottom.saturating_sub(3)..bottom {
        for x in left..(left + length).min(width) {
            picture.put_pixel(x, y, SCALE_BAR);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use marus_engine::surface::isosurface;
    use marus_engine::{Volume, VolumeGeometry};

    /// The surface of a cylinder of `radius` mm along x, `length` mm long, from a label volume of 0.25 mm
    /// voxels whose labels fall off across one voxel at the wall (as compounded masks do), so the
    /// isosurface lies on the wall and its normals are those of the cylinder, not of a voxel staircase.
    fn cylinder(radius: f64, length: f64) -> Mesh {
        let spacing = 0.25;
        let dims = [
            ((length + 4.0) / spacing) as u32,
            ((2.0 * radius + 4.0) / spacing) as u32,
            ((2.0 * radius + 4.0) / spacing) as u32,
        ];
        let origin = Vector3::new(-(length + 4.0) / 2.0, -radius - 2.0, -radius - 2.0);
        let geometry = VolumeGeometry::new(origin, Vector3::repeat(spacing), dims).expect("geometry");
        let mut volume = Volume::zeros(geometry.clone());
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = origin + Vector3::new(f64::from(i), f64::from(j), f64::from(k)) * spacing;
                    let outside_mm = (p.x.abs() - length / 2.0).max(p.y.hypot(p.z) - radius);
                    let label = (0.5 - outside_mm / spacing).clamp(0.0, 1.0);
                    volume.voxels[geometry.index(i, j, k)] = (label * 255.0).round() as u8;
                }
            }
        }
        isosurface(&volume, 127.5)
    }

    fn covered(picture: &RgbImage) -> usize {
        picture
            .pixels()
            .filter(|p| **p != BACKGROUND && **p != SCALE_BAR)
            .count()
    }

    #[test]
    fn a_cylinder_seen_across_covers_its_projected_rectangle_and_end_on_its_disc() {
        let (radius, length) = (3.0, 30.0);
        let mesh = cylinder(radius, length);

        let across = Camera::framing("side", Vector3::z(), Vector3::y(), &[&mesh], 640, 200)
            .expect("the cylinder frames");
        let side = render(&mesh, &across, [40, 90, 200]);
        let area_mm2 = covered(&side) as f64 / across.px_per_mm().powi(2);
        let expected = 2.0 * radius * length;
        assert!(
            (area_mm2 - expected).abs() < 0.03 * expected,
            "side view covers {area_mm2:.1} mm2, the rectangle is {expected:.1} mm2"
        );
        let end_on = Camera::framing("end", Vector3::x(), Vector3::z(), &[&mesh], 300, 300)
            .expect("the cylinder frames");
        let end = render(&mesh, &end_on, [40, 90, 200]);
        let area_mm2 = covered(&end) as f64 / end_on.px_per_mm().powi(2);
        let expected = std::f64::consts::PI * radius * radius;
        assert!(
            (area_mm2 - expected).abs() < 0.03 * expected,
            "end view covers {area_mm2:.1} mm2, the disc is {expected:.1} mm2"
        );
        // The cylinder's axis faces the light, its rim is seen edge on: averaged over the middle third of
        // the picture's columns, rows near the axis are brighter than rows near the silhouette.
        let mean_blue = |rows: &dyn Fn(f64) -> bool| {
            let (mut sum, mut n) = (0.0, 0.0);
            for y in 0..side.height() {
                let from_axis_mm =
                    (f64::from(y) + 0.5 - f64::from(side.height()) / 2.0).abs() / across.px_per_mm();
                if !rows(from_axis_mm / radius) {
                    continue;
                }
                for x in side.width() / 3..2 * side.width() / 3 {
                    sum += f64::from(side.get_pixel(x, y)[2]);
                    n += 1.0;
                }
            }
            sum / n
        };
        let at_axis = mean_blue(&|u| u < 0.3);
        let near_rim = mean_blue(&|u| (0.85..0.97).contains(&u));
        assert!(at_axis > near_rim + 40.0, "axis {at_axis:.0}, rim {near_rim:.0}");
    }

    #[test]
    fn the_vessel_cameras_lay_the_long_axis_to_the_right_and_keep_one_scale_for_every_mesh() {
        let mesh = cylinder(2.0, 40.0);
        let [across, oblique] = vessel_cameras(&[&mesh], &[&mesh], 640, 240).expect("cameras");
        assert!(across.right.x.abs() > 0.999, "right = {:?}", across.right);
        assert!(across.forward.x.abs() < 1e-3, "forward = {:?}", across.forward);
        // Framed by its 40 mm length, not its 4 mm width.
        let expected = 640.0 * (1.0 - 2.0 * MARGIN) / 40.0;
        assert!((across.px_per_mm() - expected).abs() < 0.05 * expected);
        // Tilted 30 degrees along the tube: its long axis level in the picture but foreshortened by cos 30,
        // and one end cap in sight.
        let tilt = 30f64.to_radians();
        assert!(oblique.up.x.abs() < 1e-3, "up = {:?}", oblique.up);
        assert!((oblique.forward.x.abs() - tilt.sin()).abs() < 1e-3);
        let flat = covered(&render(&mesh, &across, [200, 40, 40])) as f64 / across.px_per_mm().powi(2);
        let tilted = covered(&render(&mesh, &oblique, [200, 40, 40])) as f64 / oblique.px_per_mm().powi(2);
        assert!(
            (tilted - (flat * tilt.cos() + std::f64::consts::PI * 4.0 * tilt.sin())).abs() < 0.03 * flat,
            "across {flat:.0} mm2, oblique {tilted:.0} mm2"
        );
        let nothing = Mesh {
            vertices_mm: Vec::new(),
            triangles: Vec::new(),
        };
        assert!(vessel_cameras(&[&nothing], &[&mesh], 640, 240).is_none());
    }
}
