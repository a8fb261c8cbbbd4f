//! The 2.5-D object models: per category a footprint in the object's own frame with a top-surface
//! height, a part label for colouring, and the grasp axes a person would annotate.
//!
//! Object frame: millimetres, `u` along the object's long axis, `v` across it, z up from the table.
//! Sizes follow DESIGN §5 (real-world sizes, so grasp widths in millimetres are meaningful).

use crate::noise::{fbm, hash01, hsv, value_noise};
use crate::Category;
use rand::Rng;

/// A grasp axis in the object frame: the closing axis passes through `(u, v)` at `axis_rad`
/// (from +u towards +v) and the object is `width_mm` wide along it there.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LocalGrasp {
    pub u: f32,
    pub v: f32,
    pub axis_rad: f32,
    pub width_mm: f32,
}

#[derive(Clone, Debug)]
enum Shape {
    Apple {
        r: f32,
        squash: f32,
        stem: [f32; 2],
        leaf: Option<f32>,
    },
    Banana {
        phi: f32,
        radius: f32,
        r0: f32,
        cy: f32,
    },
    Cup {
        r: f32,
        wall: f32,
        h: f32,
        handle_len: f32,
        handle_w: f32,
        striped: bool,
    },
    Knife {
        len: f32,
        handle_len: f32,
        handle_w: f32,
        handle_h: f32,
        blade_w: f32,
        wooden: bool,
    },
    Mouse {
        len: f32,
        w: f32,
        h: f32,
    },
    Screwdriver {
        len: f32,
        handle_len: f32,
        handle_r: f32,
        shaft_r: f32,
        flat_tip: bool,
        grip_band: bool,
    },
    Toothbrush {
        len: f32,
        handle_w: f32,
        neck_w: f32,
        head_w: f32,
        head_len: f32,
    },
    Toothpaste {
        len: f32,
        cap_len: f32,
        cap_r: f32,
        w0: f32,
        w1: f32,
        h0: f32,
    },
}

/// One object instance's model: shape parameters and colours.
#[derive(Clone, Debug)]
pub(crate) struct ObjectModel {
    pub category: Category,
    shape: Shape,
    colours: [[f32; 3]; 3],
    tex: u64,
}

fn metal(v: f32) -> [f32; 3] {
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

fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Height of a cylinder of radius `r` lying on the table, at lateral offset `d` from its axis.
fn lying_cylinder(r: f32, d: f32) -> f32 {
    r + (r * r - d * d).max(0.0).sqrt()
}

impl ObjectModel {
    /// Draws a random instance of `category`.
    pub fn random(category: Category, rng: &mut impl Rng) -> Self {
        let tex = rng.random::<u64>();
        let any_hue = |rng: &mut dyn rand::RngCore| rng.random_range(0.0..360.0f32);
        let (shape, colours) = match category {
            Category::Apple => {
                let r = rng.random_range(35.0..41.0);
                let off = rng.random_range(0.0..0.35 * r);
                let a = rng.random_range(0.0..std::f32::consts::TAU);
                let body = match rng.random_range(0..3) {
                    0 | 1 => hsv(
                        rng.random_range(-8.0..8.0),
                        rng.random_range(0.7..0.9),
                        rng.random_range(0.5..0.8),
                    ),
                    _ => hsv(
                        rng.random_range(70.0..100.0),
                        rng.random_range(0.6..0.85),
                        rng.random_range(0.55..0.8),
                    ),
                };
                let blush = hsv(
                    rng.random_range(30.0..55.0),
                    rng.random_range(0.6..0.9),
                    rng.random_range(0.6..0.9),
                );
                (
                    Shape::Apple {
                        r,
                        squash: rng.random_range(0.85..0.95),
                        stem: [off * a.cos(), off * a.sin()],
                        leaf: rng
                            .random_bool(0.5)
                            .then(|| rng.random_range(0.0..std::f32::consts::TAU)),
                    },
                    [body, blush, hsv(100.0, 0.7, 0.45)],
                )
            }
            Category::Banana => {
                let len: f32 = rng.random_range(180.0..220.0);
                let phi: f32 = rng.random_range(0.35..0.6);
                let radius = len / (2.0 * phi);
                let sag = radius * (1.0 - phi.cos());
                let body = if rng.random_bool(0.8) {
                    hsv(
                        rng.random_range(48.0..56.0),
                        rng.random_range(0.75..0.92),
                        rng.random_range(0.8..0.95),
                    )
                } else {
                    hsv(
                        rng.random_range(60.0..75.0),
                        rng.random_range(0.7..0.85),
                        rng.random_range(0.7..0.85),
                    )
                };
                (
                    Shape::Banana {
                        phi,
                        radius,
                        r0: rng.random_range(16.0..19.0),
                        cy: radius - sag / 2.0,
                    },
                    [body, hsv(30.0, 0.7, 0.3), hsv(70.0, 0.6, 0.35)],
                )
            }
            Category::Cup => {
                let body = if rng.random_bool(0.35) {
                    hsv(0.0, 0.0, rng.random_range(0.85..0.95))
                } else {
                    hsv(
                        any_hue(rng),
                        rng.random_range(0.3..0.8),
                        rng.random_range(0.45..0.9),
                    )
                };
                (
                    Shape::Cup {
                        // At most 80 mm across, so every cup can be grasped across its body
                        // (opening 85 mm with at least 5 mm of margin): wider cups used to lose
                        // their body grasps while look-alikes 1 px narrower kept them.
                        r: rng.random_range(32.5..40.0),
                        wall: rng.random_range(3.0..4.5),
                        h: rng.random_range(90.0..100.0),
                        handle_len: rng.random_range(20.0..28.0),
                        handle_w: rng.random_range(8.0..12.0),
                        striped: rng.random_bool(0.5),
                    },
                    [
                        body,
                        hsv(any_hue(rng), 0.7, rng.random_range(0.4..0.9)),
                        hsv(0.0, 0.0, rng.random_range(0.8..0.95)),
                    ],
                )
            }
            Category::Knife => {
                let wooden = rng.random_bool(0.4);
                let handle = if wooden {
                    hsv(
                        rng.random_range(18.0..32.0),
                        rng.random_range(0.5..0.7),
                        rng.random_range(0.3..0.5),
                    )
                } else if rng.random_bool(0.6) {
                    hsv(0.0, 0.0, rng.random_range(0.06..0.18))
                } else {
                    hsv(any_hue(rng), 0.75, 0.6)
                };
                (
                    Shape::Knife {
                        len: rng.random_range(200.0..250.0),
                        handle_len: rng.random_range(90.0..110.0),
                        handle_w: rng.random_range(16.0..22.0),
                        handle_h: rng.random_range(12.0..18.0),
                        blade_w: rng.random_range(20.0..25.0),
                        wooden,
                    },
                    [handle, metal(rng.random_range(0.62..0.8)), metal(0.85)],
                )
            }
            Category::Mouse => {
                let body = match rng.random_range(0..4) {
                    0 | 1 => hsv(0.0, 0.0, rng.random_range(0.08..0.2)),
                    2 => hsv(0.0, 0.0, rng.random_range(0.75..0.92)),
                    _ => hsv(any_hue(rng), 0.5, 0.5),
                };
                (
                    Shape::Mouse {
                        len: rng.random_range(100.0..120.0),
                        w: rng.random_range(55.0..65.0),
                        h: rng.random_range(32.0..38.0),
                    },
                    [body, scale(body, 0.35), hsv(0.0, 0.0, 0.25)],
                )
            }
            Category::Screwdriver => {
                let hues = [0.0, 50.0, 215.0, 120.0, 25.0];
                let handle = if rng.random_bool(0.15) {
                    hsv(0.0, 0.0, 0.12)
                } else {
                    hsv(
                        hues[rng.random_range(0..hues.len())] + rng.random_range(-6.0..6.0),
                        rng.random_range(0.75..0.95),
                        rng.random_range(0.6..0.9),
                    )
                };
                (
                    Shape::Screwdriver {
                        len: rng.random_range(150.0..250.0),
                        handle_len: rng.random_range(80.0..105.0),
                        handle_r: rng.random_range(14.0..16.0),
                        shaft_r: rng.random_range(2.5..3.5),
                        flat_tip: rng.random_bool(0.5),
                        grip_band: rng.random_bool(0.5),
                    },
                    [
                        handle,
                        hsv(any_hue(rng), 0.3, rng.random_range(0.1..0.3)),
                        metal(rng.random_range(0.65..0.8)),
                    ],
                )
            }
            Category::Toothbrush => (
                Shape::Toothbrush {
                    len: rng.random_range(180.0..200.0),
                    handle_w: rng.random_range(12.0..15.0),
                    neck_w: rng.random_range(6.0..8.0),
                    head_w: rng.random_range(12.0..14.0),
                    head_len: rng.random_range(25.0..30.0),
                },
                [
                    hsv(
                        any_hue(rng),
                        rng.random_range(0.6..0.9),
                        rng.random_range(0.6..0.95),
                    ),
                    hsv(
                        any_hue(rng),
                        rng.random_range(0.5..0.8),
                        rng.random_range(0.5..0.9),
                    ),
                    hsv(any_hue(rng), rng.random_range(0.5..0.8), 0.85),
                ],
            ),
            Category::Toothpaste => {
                let body = if rng.random_bool(0.6) {
                    hsv(0.0, 0.0, rng.random_range(0.88..0.97))
                } else {
                    hsv(any_hue(rng), 0.35, 0.85)
                };
                let bands = [0.0, 215.0, 130.0, 280.0];
                let len = rng.random_range(165.0..175.0);
                (
                    Shape::Toothpaste {
                        len,
                        cap_len: rng.random_range(15.0..20.0),
                        cap_r: rng.random_range(12.0..15.0),
                        w0: rng.random_range(38.0..42.0),
                        w1: rng.random_range(45.0..50.0),
                        h0: rng.random_range(27.0..32.0),
                    },
                    [
                        body,
                        hsv(
                            bands[rng.random_range(0..bands.len())],
                            rng.random_range(0.7..0.9),
                            rng.random_range(0.55..0.85),
                        ),
                        hsv(any_hue(rng), rng.random_range(0.0..0.8), 0.85),
                    ],
                )
            }
        };
        Self {
            category,
            shape,
            colours,
            tex,
        }
    }

    /// Half extents `(along u, along v)` of a box around the footprint, centred on the origin.
    pub fn half_extents(&self) -> [f32; 2] {
        match self.shape {
            Shape::Apple { r, .. } => [r, r],
            Shape::Banana {
                phi, radius, r0, ..
            } => {
                let sag = radius * (1.0 - phi.cos());
                [radius * phi.sin() + r0, sag / 2.0 + r0]
            }
            Shape::Cup { r, handle_len, .. } => [r + handle_len, r],
            Shape::Knife { len, blade_w, .. } => [len / 2.0, blade_w / 2.0 + 1.0],
            Shape::Mouse { len, w, .. } => [len / 2.0, w / 2.0],
            Shape::Screwdriver { len, handle_r, .. } => [len / 2.0, handle_r],
            Shape::Toothbrush { len, handle_w, .. } => [len / 2.0, handle_w / 2.0 + 1.0],
            Shape::Toothpaste { len, w1, .. } => [len / 2.0, w1 / 2.0],
        }
    }

    /// The highest point of the top surface.
    pub fn max_height(&self) -> f32 {
        match self.shape {
            Shape::Apple { r, squash, .. } => 2.0 * r * squash + 9.0,
            Shape::Banana { r0, .. } => 1.7 * r0,
            Shape::Cup { h, .. } => h,
            Shape::Knife { handle_h, .. } => handle_h,
            Shape::Mouse { h, .. } => h + 1.0,
            Shape::Screwdriver { handle_r, .. } => 2.0 * handle_r,
            Shape::Toothbrush { .. } => 24.0,
            Shape::Toothpaste { h0, cap_r, .. } => (h0 + 1.0).max(2.0 * cap_r),
        }
    }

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
                let u0 = -len / 2.0;
                if u < u0 || u > len / 2.0 {
                    return None;
                }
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
                let (u0, u1) = (-len / 2.0, len / 2.0);
                if u < u0 || u > u1 {
                    return None;
                }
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
                let (u0, u1) = (-len / 2.0, len / 2.0);
                if u < u0 || u > u1 {
                    return None;
                }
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

    /// The grasp axes a human annotator would mark: across the narrow axis at several places along
    /// the body, on handles. Widths are the object's; the gripper margin is added by the caller.
    pub fn grasp_axes(&self) -> Vec<LocalGrasp> {
        use std::f32::consts::FRAC_PI_2;
        let across = |u: f32, width: f32| LocalGrasp {
            u,
            v: 0.0,
            axis_rad: FRAC_PI_2,
            width_mm: width,
        };
        match self.shape {
            Shape::Apple { r, .. } => (0..6)
                .map(|k| LocalGrasp {
                    u: 0.0,
                    v: 0.0,
                    axis_rad: k as f32 * std::f32::consts::PI / 6.0,
                    width_mm: 2.0 * r,
                })
                .collect(),
            Shape::Banana {
                phi,
                radius,
                r0,
                cy,
            } => (-3..=3)
                .map(|k| {
                    let t = k as f32 * 0.2;
                    let a = t * phi;
                    let (dir_u, dir_v) = (a.sin(), -a.cos());
                    LocalGrasp {
                        u: radius * dir_u,
                        v: cy + radius * dir_v,
                        axis_rad: dir_v.atan2(dir_u),
                        width_mm: 2.0 * banana_radius(r0, t).0,
                    }
                })
                .collect(),
            Shape::Cup {
                r,
                wall,
                handle_len,
                handle_w,
                ..
            } => {
                let mut g = vec![
                    across(r + 0.4 * handle_len, handle_w),
                    across(r + 0.7 * handle_len, handle_w),
                ];
                for k in 0..6 {
                    let a = (30.0 + 60.0 * k as f32).to_radians();
                    let rr = r - wall / 2.0;
                    g.push(LocalGrasp {
                        u: rr * a.cos(),
                        v: rr * a.sin(),
                        axis_rad: a,
                        width_mm: wall,
                    });
                }
                for a in [60.0f32, 90.0, 120.0] {
                    g.push(LocalGrasp {
                        u: 0.0,
                        v: 0.0,
                        axis_rad: a.to_radians(),
                        width_mm: 2.0 * r,
                    });
                }
                g
            }
            Shape::Knife {
                len,
                handle_len,
                handle_w,
                ..
            } => [0.2, 0.4, 0.6, 0.8]
                .iter()
                .map(|f| across(-len / 2.0 + f * handle_len, handle_w))
                .collect(),
            Shape::Mouse { len, w, .. } => [-0.3, -0.15, 0.0, 0.15, 0.3]
                .iter()
                .map(|f| {
                    let u = f * len;
                    across(u, 2.0 * mouse_half_width(len, w, u))
                })
                .collect(),
            Shape::Screwdriver {
                len,
                handle_len,
                handle_r,
                shaft_r,
                ..
            } => {
                let u0 = -len / 2.0;
                let shaft = len - handle_len;
                let mut g: Vec<LocalGrasp> = [0.3, 0.5, 0.7]
                    .iter()
                    .map(|f| across(u0 + f * handle_len, 2.0 * handle_r))
                    .collect();
                for f in [0.35, 0.65] {
                    g.push(across(u0 + handle_len + f * shaft, 2.0 * shaft_r));
                }
                g
            }
            Shape::Toothbrush {
                len,
                handle_w,
                head_len,
                ..
            } => {
                let (a, b) = (-len / 2.0 + 15.0, len / 2.0 - head_len - 35.0);
                (0..5)
                    .map(|k| {
                        let u = a + (b - a) * k as f32 / 4.0;
                        across(u, 2.0 * toothbrush_half_width(len, handle_w, head_len, u))
                    })
                    .collect()
            }
            Shape::Toothpaste {
                len,
                cap_len,
                cap_r,
                w0,
                w1,
                ..
            } => {
                let shoulder = len / 2.0 - cap_len - 8.0;
                let body = shoulder + len / 2.0;
                let mut g: Vec<LocalGrasp> = [0.15, 0.35, 0.55, 0.75]
                    .iter()
                    .map(|&s| across(shoulder - s * body, 2.0 * toothpaste_half_width(w0, w1, s)))
                    .collect();
                g.push(across(len / 2.0 - cap_len / 2.0, 2.0 * cap_r));
                g
            }
        }
    }
}

/// Banana tube radius and part at arc parameter `t ∈ [-1, 1]` (+1: the stalk end).
fn banana_radius(r0: f32, t: f32) -> (f32, u8) {
    if t > 0.88 {
        (5.0, 1)
    } else if t < -0.96 {
        (r0 * 0.3, 2)
    } else {
        (r0 * (1.0 - t.abs().powi(3)).max(0.0).sqrt(), 0)
    }
}

fn mouse_half_width(len: f32, w: f32, u: f32) -> f32 {
    let a = len / 2.0;
    let x = (u / a).clamp(-1.0, 1.0);
    w / 2.0 * (1.0 - x * x).max(0.0).powf(0.3) * (1.0 - 0.12 * x)
}

fn toothbrush_half_width(len: f32, handle_w: f32, head_len: f32, u: f32) -> f32 {
    let (u0, u1) = (-len / 2.0, len / 2.0 - head_len - 30.0);
    let s = ((u - u0) / (u1 - u0)).clamp(0.0, 1.0);
    handle_w / 2.0 * (0.8 + 0.2 * (std::f32::consts::PI * s).sin())
}

fn toothpaste_half_width(w0: f32, w1: f32, s: f32) -> f32 {
    (w0 + (w1 - w0) * s) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn every_grasp_axis_opens_within_the_gripper_with_its_margin() {
        // An axis too wide for the gripper gets no grasp; then two objects that look alike can
        // differ in their annotation by a pixel (the cup's body did, until its size was bounded).
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for _ in 0..200 {
            for c in Category::ALL {
                for g in ObjectModel::random(c, &mut rng).grasp_axes() {
                    assert!(
                        g.width_mm + crate::scene::MIN_MARGIN_MM
                            <= crate::scene::GRIPPER_MAX_OPENING_MM,
                        "{c}: a {} mm axis",
                        g.width_mm
                    );
                }
            }
        }
    }

    #[test]
    fn every_grasp_axis_centre_lies_on_its_object() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            for c in Category::ALL {
                let m = ObjectModel::random(c, &mut rng);
                let axes = m.grasp_axes();
                assert!(axes.len() >= 4, "{c}: {} axes", axes.len());
                for g in axes {
                    assert!(
                        m.sample(g.u, g.v).is_some(),
                        "{c} axis at ({}, {})",
                        g.u,
                        g.v
                    );
                    assert!(g.width_mm > 2.0 && g.width_mm < 100.0);
                }
            }
        }
    }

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
