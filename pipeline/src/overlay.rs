//! A picture of what `marus plan` saw: the detected line, the seeds, the key points and the markers
//! drawn on the colour image (`marus plan --overlay OUT.png`).
//!
//! Colours: line pieces green, accepted seeds yellow crosses, rejected seeds magenta crosses, key
//! points blue rings, markers white rings, the two end markers red rings (start) and orange (end).

use image::{Rgb, RgbImage};
use nalgebra::{Point2, Point3};

use crate::camera::CameraIntrinsics;
use crate::vision::DetectedPath;

const GREEN: Rgb<u8> = Rgb([40, 230, 60]);
const YELLOW: Rgb<u8> = Rgb([255, 230, 0]);
const MAGENTA: Rgb<u8> = Rgb([255, 0, 255]);
const BLUE: Rgb<u8> = Rgb([30, 90, 255]);
const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
const RED: Rgb<u8> = Rgb([255, 20, 20]);
const ORANGE: Rgb<u8> = Rgb([255, 140, 0]);

fn put(image: &mut RgbImage, x: i64, y: i64, colour: Rgb<u8>) {
    if x >= 0 && y >= 0 && x < i64::from(image.width()) && y < i64::from(image.height()) {
        image.put_pixel(x as u32, y as u32, colour);
    }
}

fn segment(image: &mut RgbImage, a: Point2<f64>, b: Point2<f64>, colour: Rgb<u8>) {
    let steps = ((b - a).norm().ceil() as usize).max(1);
    for i in 0..=steps {
        let p = a + (b - a) * (i as f64 / steps as f64);
        put(image, p.x.round() as i64, p.y.round() as i64, colour);
    }
}

fn ring(image: &mut RgbImage, centre: Point2<f64>, radius: f64, colour: Rgb<u8>) {
    let steps = (radius * 8.0).ceil().max(16.0) as usize;
    for i in 0..steps {
        let angle = std::f64::consts::TAU * i as f64 / steps as f64;
        for r in [radius, radius + 1.0] {
            put(
                image,
                (centre.x + r * angle.cos()).round() as i64,
                (centre.y + r * angle.sin()).round() as i64,
                colour,
            );
        }
    }
}

fn cross(image: &mut RgbImage, centre: Point2<f64>, size: f64, colour: Rgb<u8>) {
    segment(
        image,
        centre - nalgebra::Vector2::new(size, size),
        centre + nalgebra::Vector2::new(size, size),
        colour,
    );
    segment(
        image,
        centre - nalgebra::Vector2::new(size, -size),
        centre + nalgebra::Vector2::new(size, -size),
        colour,
    );
}

/// The colour image with the vision result and the planner's key points (camera frame, mm) drawn on it.
pub fn draw_overlay(
    rgb: &RgbImage,
    camera: &CameraIntrinsics,
    path: &DetectedPath,
    key_points_camera_mm: &[Point3<f64>],
) -> RgbImage {
    let mut image = rgb.clone();
    for piece in path.line.piece_points() {
        for w in piece.windows(2) {
            segment(&mut image, w[0], w[1], GREEN);
        }
    }
    for seed in &path.line.seeds {
        cross(
            &mut image,
            seed.point(),
            3.0,
            if seed.accepted() { YELLOW } else { MAGENTA },
        );
    }
    for key in key_points_camera_mm {
        if let Some(pixel) = camera.project(key) {
            ring(&mut image, pixel, 5.0, BLUE);
        }
    }
    for (index, marker) in path.markers.markers.iter().enumerate() {
        let colour = if index == path.end_markers[0] {
            RED
        } else if index == path.end_markers[1] {
            ORANGE
        } else {
            WHITE
        };
        ring(&mut image, marker.pixel_point(), marker.radius_px + 2.0, colour);
    }
    image
}
