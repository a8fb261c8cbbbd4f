//! The objects' colours: per-part albedo with procedural texture.

use super::{ObjectModel, Shape};
use crate::noise::{fbm, hash01, hsv, value_noise};

pub(super) fn metal(v: f32) -> [f32; 3] {
    [v * 0.97, v * 0.98, v]
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0);
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

pub(super) fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

impl ObjectModel {
    /// Colour (linear RGB in [0, 1]) of part `part` at `(u, v)`.
    pub fn albedo(&self, part: u8, u: f32, v: f32) -> [f32; 3] {
        let [c0, c1, c2] = self.colours;
        let n = fbm(self.tex, u / 12.0, v / 12.0);
        let fine = value_noise(self.tex ^ 9, u / 1.5, v / 1.5);
        match &self.shape {
            Shape::Apple { stem, .. } => match part {
                1 => hsv(28.0, 0.6, 0.3),
                2 => scale(c2, 0.85 + 0.3 * fine),
                _ => {
                    let ang = (v - stem[1]).atan2(u - stem[0]);
                    let streak = 0.92 + 0.08 * (ang * 14.0 + 6.0 * n).sin();
                    let speck = if hash01(self.tex, (u * 1.5) as i64, (v * 1.5) as i64) > 0.985 {
                        1.3
                    } else {
                        1.0
                    };
                    scale(mix(c0, c1, (n - 0.45) * 1.6), streak * speck)
                }
            },
            Shape::Banana { .. } => match part {
                1 | 2 => scale(if part == 1 { c1 } else { c2 }, 0.9 + 0.2 * fine),
                _ => {
                    let spots = value_noise(self.tex ^ 3, u / 4.0, v / 4.0);
                    let body = scale(c0, 0.9 + 0.15 * n);
                    mix(body, c1, (spots - 0.78) * 4.0)
                }
            },
            Shape::Cup { striped, .. } => match part {
                1 => scale(c2, 0.75 + 0.1 * n),
                _ => {
                    let ang = v.atan2(u);
                    if *striped && part == 0 && (ang * 6.0).sin() > 0.6 {
                        c1
                    } else {
                        scale(c0, 0.95 + 0.1 * fine)
                    }
                }
            },
            Shape::Knife { wooden, .. } => match part {
                0 if *wooden => {
                    let grain = 0.85 + 0.15 * ((v * 1.7 + 5.0 * n).sin());
                    scale(c0, grain)
                }
                0 => scale(c0, 0.95 + 0.1 * fine),
                1 => {
                    let brushed = value_noise(self.tex ^ 5, u / 30.0, v * 2.0);
                    scale(c1, 0.9 + 0.2 * brushed)
                }
                _ => c2,
            },
            Shape::Mouse { .. } => match part {
                0 => scale(c0, 0.97 + 0.06 * fine),
                1 => c1,
                _ => c2,
            },
            Shape::Screwdriver {
                grip_band,
                len,
                handle_len,
                ..
            } => match part {
                0 => {
                    let s = (u + len / 2.0) / handle_len;
                    let groove = if (v.abs() % 6.0) < 1.2 { 0.7 } else { 1.0 };
                    let base = if *grip_band && (0.3..0.75).contains(&s) {
                        c1
                    } else {
                        c0
                    };
                    scale(base, groove * (0.95 + 0.1 * fine))
                }
                _ => {
                    let shine = if v.abs() < 1.0 { 1.15 } else { 1.0 };
                    scale(c2, shine)
                }
            },
            Shape::Toothbrush { .. } => match part {
                1 => {
                    if (u.rem_euclid(6.0)) < 2.0 {
                        c2
                    } else {
                        scale([0.93, 0.93, 0.95], 0.9 + 0.1 * fine)
                    }
                }
                2 => c1,
                _ => scale(c0, 0.96 + 0.08 * fine),
            },
            Shape::Toothpaste { len, cap_len, .. } => match part {
                3 => scale(c2, 0.95 + 0.1 * fine),
                2 => scale(c0, if u.rem_euclid(2.0) < 1.0 { 0.8 } else { 1.0 }),
                _ => {
                    let s = (len / 2.0 - cap_len - 8.0 - u) / (len - cap_len - 8.0);
                    if (0.2..0.6).contains(&s) {
                        scale(c1, 0.95 + 0.1 * fine)
                    } else if (0.62..0.66).contains(&s) {
                        c2
                    } else {
                        scale(c0, 0.97 + 0.06 * fine)
                    }
                }
            },
        }
    }
}
