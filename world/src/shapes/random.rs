//! Drawing a random object instance: its size, proportions and colours per category.

use super::albedo::{metal, scale};
use super::{ObjectModel, Shape};
use crate::noise::hsv;
use crate::Category;
use rand::Rng;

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
}
