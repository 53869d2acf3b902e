//! Infrared into the colour camera's geometry. The Kinect driver's `ir/image_raw` is an image of the
//! depth camera (640x576 in NFOV), while marus's frames are registered to colour; the driver does
//! register depth (`depth_to_rgb`), which is what carries IR across:
//!
//! ```text
//!   colour pixel (col, row) + depth_to_rgb z (mm) --rgb rays--> p_in_rgb (mm)
//!   p_in_depth = depth_from_rgb * p_in_rgb          (TF: depth_camera_link -> rgb_camera_link)
//!   ir_camera.project(p_in_depth) -> IR pixel -> bilinear IR sample -> registered IR at (col, row)
//! ```
//!
//! Retro-reflective markers (and edges) have no depth reading, yet are exactly what IR is wanted for:
//! a colour pixel without depth borrows the mean depth of valid pixels near it (8 px blocks, grown by up
//! to `hole_fill_radius_px`). The markers sit on the skin, so the borrowed depth is off by at most their
//! radius (~6 mm), a parallax error of `f b dz / z^2` ~ 0.5 px at 0.5 m with the Kinect's 32 mm
//! baseline. Occlusion in the IR camera's view is not modelled (the cameras are 32 mm apart).

use image::ImageBuffer;
use marus_pipeline::CameraIntrinsics;
use marus_pipeline::camera::RayTable;
use nalgebra::{Isometry3, Point2, Quaternion, Translation3, UnitQuaternion};

use super::msgs::tf2_msgs;
use crate::device::{DepthImage, IrImage};

/// Side of the blocks whose mean depth fills holes, px.
const FILL_BLOCK_PX: usize = 8;

/// Re-projects IR images into the colour camera (see the module doc).
#[derive(Debug, Clone)]
pub struct IrRegistrar {
    rgb_rays: RayTable,
    ir_camera: CameraIntrinsics,
    depth_from_rgb: Isometry3<f64>,
    fill_iterations: usize,
}

fn strip_slash(frame: &str) -> &str {
    frame.trim_start_matches('/')
}

/// `depth_from_rgb` (mm) from a TF message holding the `depth_frame -> rgb_frame` link (either way round).
pub fn depth_from_rgb_from_tf(
    message: &tf2_msgs::TFMessage,
    depth_frame: &str,
    rgb_frame: &str,
) -> Option<Isometry3<f64>> {
    message.transforms.iter().find_map(|t| {
        let parent = strip_slash(&t.header.frame_id);
        let child = strip_slash(&t.child_frame_id);
        let tr = &t.transform.translation;
        let r = &t.transform.rotation;
        let q = Quaternion::new(r.w, r.x, r.y, r.z);
        if ![tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w]
            .iter()
            .all(|v| v.is_finite())
            || q.norm() < 0.5
        {
            return None;
        }
        // TF: p_in_parent = transform * p_in_child, so parent=depth, child=rgb is depth_from_rgb.
        let parent_from_child = Isometry3::from_parts(
            Translation3::new(tr.x * 1000.0, tr.y * 1000.0, tr.z * 1000.0),
            UnitQuaternion::from_quaternion(q),
        );
        if parent == strip_slash(depth_frame) && child == strip_slash(rgb_frame) {
            Some(parent_from_child)
        } else if parent == strip_slash(rgb_frame) && child == strip_slash(depth_frame) {
            Some(parent_from_child.inverse())
        } else {
            None
        }
    })
}

impl IrRegistrar {
    /// A registrar for these two cameras and their extrinsics.
    pub fn new(
        rgb_camera: &CameraIntrinsics,
        ir_camera: &CameraIntrinsics,
        depth_from_rgb: Isometry3<f64>,
        hole_fill_radius_px: u32,
    ) -> Self {
        Self {
            rgb_rays: rgb_camera.ray_table(),
            ir_camera: ir_camera.clone(),
            depth_from_rgb,
            fill_iterations: (hole_fill_radius_px as usize).div_ceil(FILL_BLOCK_PX),
        }
    }

    /// Block means of the valid depths, holes grown over by up to `fill_iterations` blocks.
    fn filled_block_depths(&self, depth: &DepthImage) -> (usize, Vec<f32>) {
        let (width, height) = (depth.width() as usize, depth.height() as usize);
        let (bw, bh) = (width.div_ceil(FILL_BLOCK_PX), height.div_ceil(FILL_BLOCK_PX));
        let mut sums = vec![(0u64, 0u32); bw * bh];
        for (row, line) in depth.as_raw().chunks_exact(width).enumerate() {
            for (col, &d) in line.iter().enumerate() {
                if d > 0 {
                    let cell = &mut sums[(row / FILL_BLOCK_PX) * bw + col / FILL_BLOCK_PX];
                    cell.0 += u64::from(d);
                    cell.1 += 1;
                }
            }
        }
        let mut blocks: Vec<f32> = sums
            .iter()
            .map(|&(sum, n)| if n > 0 { sum as f32 / n as f32 } else { 0.0 })
            .collect();
        for _ in 0..self.fill_iterations {
            let previous = blocks.clone();
            let mut changed = false;
            for by in 0..bh {
                for bx in 0..bw {
                    if previous[by * bw + bx] > 0.0 {
                        continue;
                    }
                    let (mut sum, mut n) = (0.0f32, 0u32);
                    for y in by.saturating_sub(1)..(by + 2).min(bh) {
                        for x in bx.saturating_sub(1)..(bx + 2).min(bw) {
                            let v = previous[y * bw + x];
                            if v > 0.0 {
                                sum += v;
                                n += 1;
                            }
                        }
                    }
                    if n > 0 {
                        blocks[by * bw + bx] = sum / n as f32;
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
        (bw, blocks)
    }

    /// Bilinear IR at a (sub)pixel position of the IR image; `None` outside it.
    fn sample(ir: &IrImage, p: Point2<f64>) -> Option<u16> {
        let (width, height) = (ir.width() as usize, ir.height() as usize);
        if !(p.x >= 0.0 && p.y >= 0.0 && p.x <= (width - 1) as f64 && p.y <= (height - 1) as f64) {
            return None;
        }
        let (x0, y0) = (p.x.floor() as usize, p.y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
        let (fx, fy) = (p.x - x0 as f64, p.y - y0 as f64);
        let raw = ir.as_raw();
        let at = |x: usize, y: usize| f64::from(raw[y * width + x]);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        Some((top * (1.0 - fy) + bottom * fy).round() as u16)
    }

    /// The IR image (depth-camera geometry) re-projected into the colour geometry through `depth`
    /// (registered to colour). Pixels that map outside the IR image, or have no depth near them, are 0.
    pub fn register(&self, depth: &DepthImage, ir: &IrImage) -> Result<IrImage, String> {
        let (width, height) = (self.rgb_rays.width(), self.rgb_rays.height());
        if (depth.width() as usize, depth.height() as usize) != (width, height) {
            return Err(format!(
                "depth image is {}x{}, the colour camera {width}x{height}",
                depth.width(),
                depth.height()
            ));
        }
        if (ir.width(), ir.height()) != (self.ir_camera.width, self.ir_camera.height) {
            return Err(format!(
                "IR image is {}x{}, its camera info says {}x{}",
                ir.width(),
                ir.height(),
                self.ir_camera.width,
                self.ir_camera.height
            ));
        }
        let (blocks_wide, blocks) = self.filled_block_depths(depth);
        let raw = depth.as_raw();
        let mut out = vec![0u16; width * height];
        for (row, line) in out.chunks_exact_mut(width).enumerate() {
            for (col, value) in line.iter_mut().enumerate() {
                let measured = raw[row * width + col];
                let depth_mm = if measured > 0 {
                    f64::from(measured)
                } else {
                    f64::from(blocks[(row / FILL_BLOCK_PX) * blocks_wide + col / FILL_BLOCK_PX])
                };
                if depth_mm <= 0.0 {
                    continue;
                }
                let Some(p_in_rgb) = self.rgb_rays.deproject(col, row, depth_mm) else {
                    continue;
                };
                let p_in_depth = self.depth_from_rgb * p_in_rgb;
                if let Some(v) = self
                    .ir_camera
                    .project(&p_in_depth)
                    .and_then(|pixel| Self::sample(ir, pixel))
                {
                    *value = v;
                }
            }
        }
        Ok(ImageBuffer::from_raw(width as u32, height as u32, out).expect("width x height values"))
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // values pass through unchanged: exact equality is the claim
mod tests {
    use super::*;
    use image::Luma;
    use nalgebra::{Point3, Vector3};

    /// A textured plane 600 mm in front of the colour camera, seen by a second camera 32 mm to the side
    /// and tilted 6 degrees (the Kinect's arrangement): the registered IR must match what the IR camera
    /// sees of the same plane point, pixel for pixel, also where depth is missing.
    #[test]
    fn ir_lands_where_the_colour_camera_sees_the_same_point() {
        let rgb = CameraIntrinsics::pinhole(160, 120, 150.0, 150.0, 80.0, 60.0);
        let mut ir_camera = CameraIntrinsics::pinhole(128, 112, 90.0, 90.0, 64.0, 56.0);
        ir_camera.distortion = vec![0.1, -0.05, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0];
        let depth_from_rgb = Isometry3::from_parts(
            Translation3::new(-32.0, -2.0, 4.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 6f64.to_radians()),
        );
        let plane_z = 600.0;
        // IR texture: a function of the plane point, rendered into the IR camera by ray casting.
        let texture = |p: Point3<f64>| (20_000.0 + 20.0 * p.x + 7.0 * p.y).clamp(0.0, 65535.0);
        let rgb_from_depth = depth_from_rgb.inverse();
        let ir = IrImage::from_fn(128, 112, |c, r| {
            let ray = ir_camera
                .ray(Point2::new(f64::from(c), f64::from(r)))
                .expect("inside");
            // Intersect the ray (depth frame) with the plane z = plane_z of the rgb frame.
            let origin = rgb_from_depth * Point3::origin();
            let direction = rgb_from_depth * ray;
            let t = (plane_z - origin.z) / direction.z;
            Luma([texture(origin + direction * t).round() as u16])
        });
        let mut depth = DepthImage::from_pixel(160, 120, Luma([plane_z as u16]));
        // A 12 px hole (a marker) in the middle.
        for r in 54..66 {
            for c in 74..86 {
                depth.put_pixel(c, r, Luma([0]));
            }
        }
        let registrar = IrRegistrar::new(&rgb, &ir_camera, depth_from_rgb, 32);
        let registered = registrar.register(&depth, &ir).expect("sizes match");
        let rays = rgb.ray_table();
        let (mut compared, mut worst) = (0, 0.0f64);
        for r in 0..120 {
            for c in 0..160 {
                let v = f64::from(registered.get_pixel(c, r)[0]);
                if v == 0.0 {
                    continue;
                }
                let p = rays.deproject(c as usize, r as usize, plane_z).expect("inside");
                worst = worst.max((v - texture(p)).abs());
                compared += 1;
            }
        }
        // Bilinear sampling of a linear texture is exact up to rounding; the IR camera sees most of it.
        assert!(compared > 160 * 120 * 7 / 10, "{compared} pixels registered");
        assert!(worst <= 2.0, "worst IR error {worst} grey levels");
        assert!(
            registered.get_pixel(80, 60)[0] > 0,
            "the hole borrowed its neighbours' depth"
        );
    }

    #[test]
    fn the_depth_to_rgb_link_is_read_either_way_round() {
        use super::super::msgs::geometry_msgs;
        let link = geometry_msgs::TransformStamped {
            header: super::super::msgs::std_msgs::Header {
                frame_id: "depth_camera_link".into(),
                ..Default::default()
            },
            child_frame_id: "rgb_camera_link".into(),
            transform: geometry_msgs::Transform {
                translation: geometry_msgs::Vector3 {
                    x: 0.032,
                    y: 0.002,
                    z: -0.004,
                },
                rotation: geometry_msgs::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
        };
        let message = tf2_msgs::TFMessage {
            transforms: vec![link],
        };
        let t = depth_from_rgb_from_tf(&message, "depth_camera_link", "rgb_camera_link").expect("present");
        assert!((t.translation.vector - Vector3::new(32.0, 2.0, -4.0)).norm() < 1e-9);
        let inverse =
            depth_from_rgb_from_tf(&message, "rgb_camera_link", "depth_camera_link").expect("present");
        assert!((inverse.translation.vector + Vector3::new(32.0, 2.0, -4.0)).norm() < 1e-9);
        assert!(depth_from_rgb_from_tf(&message, "imu_link", "rgb_camera_link").is_none());
    }
}
