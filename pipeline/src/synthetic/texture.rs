//! Deterministic value noise for the skin's mild texture: smooth, seeded, attached to the object
//! (so the texture moves with the phantom when it moves, like real skin does).

use nalgebra::Point3;

/// Hash of an integer lattice point and a seed to [0, 1).
fn lattice(ix: i64, iy: i64, iz: i64, seed: u64) -> f64 {
    let mut h = seed ^ 0x9E37_79B9_7F4A_7C15;
    for v in [ix, iy, iz] {
        h ^= (v as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 31)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 29;
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Trilinearly interpolated value noise with a smoothstep fade, in [0, 1), period-free; `scale_mm` is
/// the lattice spacing.
pub fn value_noise(p: &Point3<f64>, scale_mm: f64, seed: u64) -> f64 {
    let q = p.coords / scale_mm;
    let (fx, fy, fz) = (q.x.floor(), q.y.floor(), q.z.floor());
    let (ix, iy, iz) = (fx as i64, fy as i64, fz as i64);
    let (tx, ty, tz) = (smooth(q.x - fx), smooth(q.y - fy), smooth(q.z - fz));
    let mut value = 0.0;
    for (dz, wz) in [(0, 1.0 - tz), (1, tz)] {
        for (dy, wy) in [(0, 1.0 - ty), (1, ty)] {
            for (dx, wx) in [(0, 1.0 - tx), (1, tx)] {
                value += wx * wy * wz * lattice(ix + dx, iy + dy, iz + dz, seed);
            }
        }
    }
    value
}

/// Two octaves of value noise centred on zero, roughly in [-0.5, 0.5].
pub fn skin_texture(p: &Point3<f64>, seed: u64) -> f64 {
    0.7 * (value_noise(p, 9.0, seed) - 0.5) + 0.3 * (value_noise(p, 2.5, seed.wrapping_add(17)) - 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_continuous_and_seeded() {
        let p = Point3::new(1.3, -4.2, 0.7);
        let q = Point3::new(1.3001, -4.2, 0.7);
        assert!((value_noise(&p, 2.0, 1) - value_noise(&q, 2.0, 1)).abs() < 1e-3);
        assert!((value_noise(&p, 2.0, 1) - value_noise(&p, 2.0, 2)).abs() > 1e-6);
        let values: Vec<f64> = (0..1000)
            .map(|i| skin_texture(&Point3::new(f64::from(i) * 0.77, 3.0, 0.0), 5))
            .collect();
        assert!(values.iter().all(|v| v.abs() <= 0.5));
    }
}
