//! The footprint: top-surface height and part label at a point of the object frame.

use super::{ObjectModel, Shape};

impl ObjectModel {
    /// Top-surface height and part label at `(u, v)`, or `None` off the object.
    pub fn sample(&self, u: f32, v: f32) -> Option<(f32, u8)> {
        match self.shape {
            Shape::Apple {
                r,
                squash,
                stem,
                leaf,
            } => {
                let rho2 = u * u + v * v;
                if rho2 > r * r {
                    return None;
                }
                let top = squash * lying_cylinder(r, rho2.sqrt());
                let ds = ((u - stem[0]).powi(2) + (v - stem[1]).powi(2)).sqrt();
                if ds < 2.2 {
                    return Some((top + 6.0, 1));
                }
                if let Some(a) = leaf {
                    let (c, s) = (a.cos(), a.sin());
                    let (lu, lv) = (u - stem[0] - 10.0 * c, v - stem[1] - 10.0 * s);
                    let (a1, a2) = (lu * c + lv * s, -lu * s + lv * c);
                    if (a1 / 9.0).powi(2) + (a2 / 3.5).powi(2) <= 1.0 {
                        return Some((top + 3.0, 2));
                    }
                }
                // The dimple around the stem.
                let dip = if ds < 9.0 {
                    4.0 * (1.0 - ds / 9.0)
                } else {
                    0.0
                };
                Some((top - dip, 0))
            }
            Shape::Banana {
                phi,
                radius,
                r0,
                cy,
            } => {
                let (qx, qy) = (u, v - cy);
                let rho = (qx * qx + qy * qy).sqrt();
                let t = qx.atan2(-qy) / phi;
                if t.abs() > 1.0 {
                    return None;
                }
                let (r, part) = banana_radius(r0, t);
                let d = rho - radius;
                if d.abs() > r {
                    return None;
                }
                Some((0.85 * lying_cylinder(r, d), part))
            }
            Shape::Cup {
                r,
                wall,
                h,
                handle_len,
                handle_w,
                ..
            } => {
                let rho = (u * u + v * v).sqrt();
                if rho <= r {
                    if rho >= r - wall {
                        Some((h, 0))
                    } else {
                        Some((6.0, 1))
                    }
                } else if u > 0.0 && u <= r + handle_len && v.abs() <= handle_w / 2.0 {
                    Some((0.8 * h, 2))
                } else {
                    None
                }
            }
            Shape::Knife {
                len,
                handle_len,
                handle_w,
                handle_h,
                blade_w,
                wooden,
            } => {
                let u0 = -len / 2.0;
                let hw = handle_w / 2.0;
                if u < u0 {
                    return None;
                }
                if u < u0 + handle_len {
                    // Rounded butt.
                    let du = (u0 + hw - u).max(0.0);
                    if du * du + v * v > hw * hw {
                        return None;
                    }
                    let rivet = wooden
                        && v.abs() < 2.0
                        && [0.3, 0.7]
                            .iter()
                            .any(|f| (u - (u0 + f * handle_len)).abs() < 2.0);
                    let hgt = handle_h * (0.55 + 0.45 * (1.0 - (v / hw).powi(2)).max(0.0).sqrt());
                    return Some((hgt, if rivet { 3 } else { 0 }));
                }
                let ub = u0 + handle_len;
                if u < ub + 6.0 {
                    return (v.abs() <= blade_w / 2.0 + 1.0).then_some((handle_h * 0.6, 2));
                }
                let s = (u - ub - 6.0) / (len / 2.0 - ub - 6.0);
                if s > 1.0 {
                    return None;
                }
                let top = blade_w / 2.0
                    * if s < 0.8 {
                        1.0
                    } else {
                        ((1.0 - s) / 0.2).sqrt()
                    };
                let bot = -blade_w / 2.0 * (1.0 - s.powf(2.5));
                (v <= top && v >= bot).then_some((2.5, 1))
            }
            Shape::Mouse { len, w, h } => {
                let a = len / 2.0;
                let hw = mouse_half_width(len, w, u);
                if u.abs() > a || v.abs() > hw {
                    return None;
                }
                let along = (1.0 - ((u + 0.1 * len) / (0.6 * len)).powi(2))
                    .max(0.15)
                    .sqrt();
                let across = 0.15 + 0.85 * (1.0 - (v / hw).powi(2)).max(0.0).powf(0.25);
                let top = h * along * across;
                let front = u > 0.1 * len;
                if front && u > 0.22 * len && u < 0.32 * len && v.abs() < 3.0 {
                    return Some((top + 1.0, 2));
                }
                if (front && v.abs() < 0.8) || (u - 0.1 * len).abs() < 0.7 {
                    return Some((top - 0.5, 1));
                }
                Some((top, 0))
            }
            Shape::Screwdriver {
                len,
                handle_len,
                handle_r,
                shaft_r,
                flat_tip,
                ..
            } => {
                let (u0, _) = along(len, u)?;
                if u < u0 + handle_len {
                    let back = ((u - u0) / 8.0).min(1.0);
                    let front = ((u0 + handle_len - u) / 15.0).min(1.0);
                    let rh = handle_r * (0.75 + 0.25 * back.sqrt()) * (0.7 + 0.3 * front);
                    if v.abs() > rh {
                        return None;
                    }
                    return Some((handle_r + (rh * rh - v * v).max(0.0).sqrt(), 0));
                }
                let to_tip = len / 2.0 - u;
                let rs = if to_tip < 8.0 {
                    if flat_tip {
                        shaft_r * 1.3
                    } else {
                        shaft_r * (0.4 + 0.6 * to_tip / 8.0)
                    }
                } else {
                    shaft_r
                };
                (v.abs() <= rs)
                    .then(|| (handle_r + (rs * rs - v * v).max(0.0).sqrt().min(shaft_r), 2))
            }
            Shape::Toothbrush {
                len,
                handle_w,
                neck_w,
                head_w,
                head_len,
            } => {
                let (u0, u1) = along(len, u)?;
                let head0 = u1 - head_len;
                if u >= head0 {
                    let hw = head_w / 2.0;
                    let du = (u - (u1 - hw)).max(0.0);
                    if du * du + v * v > hw * hw {
                        return None;
                    }
                    let bristles = v.abs() < hw - 1.5 && u > head0 + 2.0 && u < u1 - 2.0;
                    return Some(if bristles { (24.0, 1) } else { (8.0, 0) });
                }
                if u >= head0 - 30.0 {
                    return (v.abs() <= neck_w / 2.0).then_some((7.0, 0));
                }
                let hw = toothbrush_half_width(len, handle_w, head_len, u);
                let du = (u0 + hw - u).max(0.0);
                if v.abs() > hw || du * du + v * v > hw * hw {
                    return None;
                }
                let hgt = 4.0 + 7.0 * (1.0 - (v / hw).powi(2)).max(0.0).sqrt();
                let s = (u - u0) / (head0 - 30.0 - u0);
                let grip = (0.25..0.55).contains(&s) && v.abs() < 0.6 * hw;
                Some((hgt, if grip { 2 } else { 0 }))
            }
            Shape::Toothpaste {
                len,
                cap_len,
                cap_r,
                w0,
                w1,
                h0,
            } => {
                let (u0, u1) = along(len, u)?;
                if u > u1 - cap_len {
                    return (v.abs() <= cap_r).then(|| (lying_cylinder(cap_r, v).min(h0), 3));
                }
                let shoulder = u1 - cap_len - 8.0;
                if u > shoulder {
                    let t = (u - shoulder) / 8.0;
                    let hw = w0 / 2.0 + (cap_r + 2.0 - w0 / 2.0) * t;
                    return (v.abs() <= hw).then_some((h0 * (1.0 - 0.3 * t), 0));
                }
                let s = (shoulder - u) / (shoulder - u0);
                let hw = toothpaste_half_width(w0, w1, s);
                if v.abs() > hw {
                    return None;
                }
                if s > 0.93 {
                    return Some((2.0, 2));
                }
                let hgt = 2.0 + (h0 - 2.0) * (1.0 - s).powf(0.6);
                Some((1.0 + hgt * (1.0 - (v / hw).powi(2)).max(0.0).powf(0.5), 0))
            }
        }
    }
}

/// Height of a cylinder of radius `r` lying on the table, at lateral offset `d` from its axis.
fn lying_cylinder(r: f32, d: f32) -> f32 {
    r + (r * r - d * d).max(0.0).sqrt()
}

/// Banana tube radius and part at arc parameter `t ∈ [-1, 1]` (+1: the stalk end).
pub(super) fn banana_radius(r0: f32, t: f32) -> (f32, u8) {
    if t > 0.88 {
        (5.0, 1)
    } else if t < -0.96 {
        (r0 * 0.3, 2)
    } else {
        (r0 * (1.0 - t.abs().powi(3)).max(0.0).sqrt(), 0)
    }
}

/// The ends `(−len/2, len/2)` of an object lying along `u`, or `None` when `u` is beyond them.
fn along(len: f32, u: f32) -> Option<(f32, f32)> {
    let (u0, u1) = (-len / 2.0, len / 2.0);
    if u < u0 || u > u1 {
        return None;
    }
    Some((u0, u1))
}

pub(super) fn mouse_half_width(len: f32, w: f32, u: f32) -> f32 {
    let a = len / 2.0;
    let x = (u / a).clamp(-1.0, 1.0);
    w / 2.0 * (1.0 - x * x).max(0.0).powf(0.3) * (1.0 - 0.12 * x)
}

pub(super) fn toothbrush_half_width(len: f32, handle_w: f32, head_len: f32, u: f32) -> f32 {
    let (u0, u1) = (-len / 2.0, len / 2.0 - head_len - 30.0);
    let s = ((u - u0) / (u1 - u0)).clamp(0.0, 1.0);
    handle_w / 2.0 * (0.8 + 0.2 * (std::f32::consts::PI * s).sin())
}

pub(super) fn toothpaste_half_width(w0: f32, w1: f32, s: f32) -> f32 {
    (w0 + (w1 - w0) * s) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Category;
    use rand::SeedableRng;

    #[test]
    fn footprints_stay_inside_their_extents_and_heights() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for c in Category::ALL {
            let m = ObjectModel::random(c, &mut rng);
            let [eu, ev] = m.half_extents();
            let mut inside = 0;
            for i in -60..=60 {
                for j in -60..=60 {
                    let (u, v) = (i as f32 * 2.5 * eu / 60.0, j as f32 * 2.5 * ev / 60.0);
                    if let Some((h, _)) = m.sample(u, v) {
                        inside += 1;
                        assert!(
                            u.abs() <= eu + 1e-3 && v.abs() <= ev + 1e-3,
                            "{c} at {u},{v}"
                        );
                        assert!(h > 0.0 && h <= m.max_height() + 1e-3, "{c} height {h}");
                    }
                }
            }
            assert!(inside > 100, "{c}: footprint too small");
        }
    }
}
