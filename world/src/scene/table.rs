//! The table's appearance: wood, laminate or cloth albedo.

use crate::noise::{fbm, hash01, hsv, value_noise};
use rand::Rng;

/// The table's appearance.
pub(super) enum Table {
    Wood {
        dir: [f32; 2],
        base: [f32; 3],
        dark: [f32; 3],
        plank_mm: f32,
    },
    Laminate {
        base: [f32; 3],
    },
    Cloth {
        a: [f32; 3],
        b: [f32; 3],
        period: f32,
    },
}

impl Table {
    pub(super) fn random(rng: &mut impl Rng) -> Self {
        match rng.random_range(0..3) {
            0 => {
                let a = rng.random_range(0.0..std::f32::consts::PI);
                let hue = rng.random_range(20.0..38.0);
                let v = rng.random_range(0.45..0.8);
                Table::Wood {
                    dir: [a.cos(), a.sin()],
                    base: hsv(hue, rng.random_range(0.35..0.6), v),
                    dark: hsv(hue - 5.0, 0.6, v * 0.6),
                    plank_mm: rng.random_range(90.0..160.0),
                }
            }
            1 => Table::Laminate {
                base: hsv(
                    rng.random_range(0.0..360.0),
                    rng.random_range(0.0..0.15),
                    rng.random_range(0.55..0.92),
                ),
            },
            _ => Table::Cloth {
                a: hsv(
                    rng.random_range(0.0..360.0),
                    rng.random_range(0.2..0.5),
                    rng.random_range(0.45..0.75),
                ),
                b: hsv(0.0, 0.0, rng.random_range(0.7..0.9)),
                period: rng.random_range(25.0..45.0),
            },
        }
    }

    pub(super) fn albedo(&self, seed: u64, x: f32, y: f32) -> [f32; 3] {
        let fine = value_noise(seed ^ 77, x / 1.2, y / 1.2);
        match self {
            Table::Wood {
                dir,
                base,
                dark,
                plank_mm,
            } => {
                let along = x * dir[0] + y * dir[1];
                let across = -x * dir[1] + y * dir[0];
                let plank = (across / plank_mm).floor();
                let warp = 6.0 * fbm(seed ^ plank as u64, along / 80.0, across / 10.0);
                let grain = 0.5 + 0.5 * (across * 0.45 + warp).sin();
                let seam = if across.rem_euclid(*plank_mm) < 1.2 {
                    0.6
                } else {
                    1.0
                };
                let tone = 0.9 + 0.2 * hash01(seed, plank as i64, 0);
                let c = mix(*base, *dark, grain * 0.6);
                scale(c, seam * tone * (0.94 + 0.08 * fine))
            }
            Table::Laminate { base } => {
                let mottle = fbm(seed, x / 60.0, y / 60.0);
                scale(*base, 0.92 + 0.12 * mottle + 0.04 * fine)
            }
            Table::Cloth { a, b, period } => {
                let sx = ((x / period).rem_euclid(1.0) < 0.5) as u8 as f32;
                let sy = ((y / period).rem_euclid(1.0) < 0.5) as u8 as f32;
                let weave = 0.9 + 0.1 * ((x * 2.0).sin() * (y * 2.0).sin());
                scale(mix(*b, *a, (sx + sy) / 2.0), weave * (0.95 + 0.05 * fine))
            }
        }
    }
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

pub(super) fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
