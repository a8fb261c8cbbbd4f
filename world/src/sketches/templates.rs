//! The category templates: how people draw each object, in template units.

use super::drawer::Drawer;
use rand::Rng;
use std::f32::consts::{PI, TAU};

/// Points on an ellipse arc (angles in radians, y down: a = 0 points right, π/2 down).
fn arc(cx: f32, cy: f32, rx: f32, ry: f32, a0: f32, a1: f32, n: usize) -> Vec<[f32; 2]> {
    (0..=n)
        .map(|i| {
            let a = a0 + (a1 - a0) * i as f32 / n as f32;
            [cx + rx * a.cos(), cy + ry * a.sin()]
        })
        .collect()
}

fn rounded_rect(x0: f32, y0: f32, x1: f32, y1: f32, r: f32) -> Vec<[f32; 2]> {
    let mut p = Vec::new();
    p.extend(arc(x1 - r, y0 + r, r, r, -PI / 2.0, 0.0, 4));
    p.extend(arc(x1 - r, y1 - r, r, r, 0.0, PI / 2.0, 4));
    p.extend(arc(x0 + r, y1 - r, r, r, PI / 2.0, PI, 4));
    p.extend(arc(x0 + r, y0 + r, r, r, PI, 1.5 * PI, 4));
    p.push(p[0]);
    p
}

fn transform(pts: Vec<[f32; 2]>, angle: f32, flip: bool) -> Vec<[f32; 2]> {
    let (s, c) = angle.sin_cos();
    pts.into_iter()
        .map(|p| {
            let x = if flip { -p[0] } else { p[0] };
            [c * x - s * p[1], s * x + c * p[1]]
        })
        .collect()
}

pub(super) fn apple<R: Rng>(d: &mut Drawer<R>) {
    let (rx, ry) = (d.r(0.42, 0.55), d.r(0.4, 0.52));
    let dip = d.r(0.03, 0.12);
    let start = d.r(-0.4, 0.4);
    let body: Vec<[f32; 2]> = (0..=60)
        .map(|i| {
            let a = start + TAU * i as f32 / 60.0;
            let w = a.rem_euclid(TAU);
            let wrapped = if w > PI { w - TAU } else { w };
            let top = dip * (-(wrapped * wrapped) / 0.12).exp();
            let bottom = 0.4 * dip * (-((wrapped.abs() - PI).powi(2)) / 0.1).exp();
            [
                rx * a.sin() * (1.0 + 0.06 * a.cos()),
                -ry * a.cos() + top - bottom,
            ]
        })
        .collect();
    let stem_first = d.chance(0.25);
    d.stroke(if stem_first { 1 } else { 0 }, body, true);
    let top = -ry + dip;
    if d.chance(0.9) {
        let (len, lean) = (d.r(0.12, 0.25), d.r(-0.08, 0.12));
        d.stroke(
            if stem_first { 0 } else { 1 },
            vec![[0.0, top], [lean * 0.4, top - len * 0.6], [lean, top - len]],
            false,
        );
    }
    if d.chance(0.6) {
        let side = if d.chance(0.5) { 1.0 } else { -1.0 };
        let (lw, lh) = (d.r(0.15, 0.28), d.r(0.05, 0.1));
        let base = [0.02 * side, top - 0.06];
        let tip = [base[0] + side * lw, base[1] - d.r(0.02, 0.12)];
        let mid = [(base[0] + tip[0]) / 2.0, (base[1] + tip[1]) / 2.0];
        let leaf = vec![
            base,
            [mid[0], mid[1] - lh],
            tip,
            [mid[0], mid[1] + lh],
            base,
        ];
        d.stroke(2, leaf, true);
    }
}

pub(super) fn banana<R: Rng>(d: &mut Drawer<R>) {
    let r_out = 1.0;
    let r_in = d.r(0.62, 0.78);
    let span = d.r(0.55, 0.85);
    let shift = d.r(0.05, 0.15);
    let (a0, a1) = (PI / 2.0 - span, PI / 2.0 + span);
    let outer = arc(0.0, 0.0, r_out, r_out * d.r(0.7, 1.0), a0, a1, 30);
    let inner = arc(
        0.0,
        -shift,
        r_in,
        r_in * d.r(0.5, 0.8),
        a1 - 0.08,
        a0 + 0.08,
        30,
    );
    let (angle, flip) = d.pose(0.6);
    if d.chance(0.6) {
        let mut all = outer.clone();
        all.extend(inner.iter().copied());
        all.push(outer[0]);
        d.stroke(0, transform(all, angle, flip), true);
    } else {
        d.stroke(0, transform(outer.clone(), angle, flip), false);
        d.stroke(1, transform(inner.clone(), angle, flip), false);
    }
    // Stalk at one end.
    let e = outer[0];
    let i = inner[inner.len() - 1];
    let m = [(e[0] + i[0]) / 2.0, (e[1] + i[1]) / 2.0];
    let dir = [m[0] - 0.0, m[1] + shift / 2.0];
    let len = (dir[0] * dir[0] + dir[1] * dir[1]).sqrt().max(1e-3);
    let (ux, uy) = (dir[1] / len, -dir[0] / len);
    let sl = d.r(0.08, 0.18);
    let stalk = vec![
        [m[0] - 0.03 * ux, m[1] - 0.03 * uy],
        [
            m[0] - 0.03 * ux - sl * dir[0] / len * 0.2 + sl * ux,
            m[1] + sl * uy,
        ],
        [m[0] + sl * ux + 0.04, m[1] + sl * uy + 0.04],
    ];
    if d.chance(0.8) {
        d.stroke(2, transform(stalk, angle, flip), false);
    }
    if d.chance(0.35) {
        let ridge = arc(
            0.0,
            -shift / 2.0,
            (1.0 + r_in) / 2.0,
            0.8,
            a0 + 0.2,
            a1 - 0.2,
            20,
        );
        d.stroke(3, transform(ridge, angle, flip), false);
    }
}

pub(super) fn cup<R: Rng>(d: &mut Drawer<R>) {
    let (tw, bw, h) = (d.r(0.45, 0.6), d.r(0.3, 0.48), d.r(0.7, 1.2));
    let body = vec![[-tw, 0.0], [-bw, h], [bw, h], [tw, 0.0]];
    d.stroke(0, body, false);
    if d.chance(0.5) {
        let ry = d.r(0.05, 0.14);
        d.stroke(1, arc(0.0, 0.0, tw, ry, PI, TAU + PI, 24), true);
    } else {
        d.stroke(1, vec![[-tw, 0.0], [tw, 0.0]], false);
    }
    let left = d.chance(0.2);
    let s = if left { -1.0 } else { 1.0 };
    let (hy, hh, hw) = (h * d.r(0.15, 0.3), h * d.r(0.35, 0.55), d.r(0.18, 0.32));
    let xa = s * (tw - (tw - bw) * (hy / h));
    let handle: Vec<[f32; 2]> = arc(0.0, hy + hh / 2.0, hw, hh / 2.0, -PI / 2.0, PI / 2.0, 16)
        .into_iter()
        .map(|p| [xa + s * p[0], p[1]])
        .collect();
    d.stroke(2, handle.clone(), false);
    if d.chance(0.3) {
        let inner: Vec<[f32; 2]> = handle
            .iter()
            .map(|p| {
                [
                    xa + (p[0] - xa) * 0.6,
                    hy + hh / 2.0 + (p[1] - hy - hh / 2.0) * 0.6,
                ]
            })
            .collect();
        d.stroke(3, inner, false);
    }
    if d.chance(0.25) {
        for k in 0..d.rng.random_range(1..4) {
            let x = -tw / 2.0 + k as f32 * tw / 2.0;
            let steam: Vec<[f32; 2]> = (0..=8)
                .map(|i| [x + 0.05 * (i as f32 * 1.4).sin(), -0.1 - 0.05 * i as f32])
                .collect();
            d.stroke(4, steam, false);
        }
    }
    if d.chance(0.2) {
        d.stroke(4, vec![[-tw * 1.3, h + 0.05], [tw * 1.3, h + 0.05]], false);
    }
}

pub(super) fn knife<R: Rng>(d: &mut Drawer<R>) {
    let [hl, hw, bl, bw] = d.rs([[0.3, 0.45], [0.07, 0.12], [0.55, 0.8], [0.1, 0.16]]);
    let (angle, flip) = d.pose(0.8);
    let handle = rounded_rect(-hl, -hw / 2.0, 0.0, hw / 2.0, hw * 0.4);
    let blade = vec![
        [0.0, -bw / 2.0],
        [bl * 0.7, -bw / 2.0],
        [bl, -bw / 2.0 + bw * 0.15],
        [bl * 0.8, bw * 0.1],
        [bl * 0.4, bw / 2.0],
        [0.0, bw / 2.0],
        [0.0, -bw / 2.0],
    ];
    let blade_first = d.chance(0.4);
    d.stroke(
        if blade_first { 1 } else { 0 },
        transform(handle, angle, flip),
        true,
    );
    d.stroke(
        if blade_first { 0 } else { 1 },
        transform(blade, angle, flip),
        true,
    );
    if d.chance(0.4) {
        for k in 1..=d.rng.random_range(2..4) {
            let x = -hl * k as f32 / 4.0;
            d.stroke(
                2,
                transform(arc(x, 0.0, 0.012, 0.012, 0.0, TAU, 6), angle, flip),
                false,
            );
        }
    }
    if d.chance(0.3) {
        d.stroke(
            3,
            transform(vec![[0.05, bw * 0.2], [bl * 0.6, 0.0]], angle, flip),
            false,
        );
    }
}

pub(super) fn mouse<R: Rng>(d: &mut Drawer<R>) {
    let (rx, ry) = (d.r(0.28, 0.4), d.r(0.45, 0.55));
    let start = d.r(0.0, TAU);
    let body: Vec<[f32; 2]> = (0..=40)
        .map(|i| {
            let a = start + TAU * i as f32 / 40.0;
            let y = ry * a.sin();
            // Egg shape: narrower at the front (top).
            let taper = 1.0 - 0.12 * (-(a.sin()));
            [rx * a.cos() * taper, y]
        })
        .collect();
    d.stroke(0, body, true);
    let by = -ry + ry * d.r(0.5, 0.8);
    d.stroke(1, vec![[-rx * 0.95, by], [rx * 0.95, by]], false);
    d.stroke(2, vec![[0.0, -ry], [0.0, by]], false);
    if d.chance(0.5) {
        let w = rx * 0.12;
        d.stroke(
            3,
            rounded_rect(-w, -ry * 0.75, w, -ry * 0.75 + ry * 0.25, w * 0.8),
            true,
        );
    }
    if d.chance(0.6) {
        let cable: Vec<[f32; 2]> = (0..=12)
            .map(|i| [0.08 * (i as f32 * 0.9).sin(), -ry - 0.04 * i as f32])
            .collect();
        d.stroke(4, cable, false);
    }
}

pub(super) fn screwdriver<R: Rng>(d: &mut Drawer<R>) {
    let [hl, hw, sl, sw] = d.rs([[0.3, 0.45], [0.12, 0.2], [0.4, 0.7], [0.02, 0.05]]);
    let (angle, flip) = d.pose(0.9);
    d.stroke(
        0,
        transform(
            rounded_rect(-hl, -hw / 2.0, 0.0, hw / 2.0, hw * 0.35),
            angle,
            flip,
        ),
        true,
    );
    if d.chance(0.6) {
        for k in 0..d.rng.random_range(2..4) {
            let y = -hw / 4.0 + k as f32 * hw / 4.0;
            d.stroke(
                1,
                transform(vec![[-hl * 0.85, y], [-hl * 0.15, y]], angle, flip),
                false,
            );
        }
    }
    if d.chance(0.3) {
        d.stroke(
            2,
            transform(vec![[0.0, 0.0], [sl, 0.0]], angle, flip),
            false,
        );
    } else {
        d.stroke(
            2,
            transform(
                vec![
                    [0.0, -sw / 2.0],
                    [sl, -sw / 2.0],
                    [sl + 0.04, 0.0],
                    [sl, sw / 2.0],
                    [0.0, sw / 2.0],
                ],
                angle,
                flip,
            ),
            false,
        );
    }
}

pub(super) fn toothbrush<R: Rng>(d: &mut Drawer<R>) {
    let (len, w) = (1.0, d.r(0.05, 0.09));
    let (angle, flip) = d.pose(0.35);
    d.stroke(
        0,
        transform(rounded_rect(0.0, 0.0, len, w, w * 0.45), angle, flip),
        true,
    );
    let (bx0, bx1) = (len * d.r(0.72, 0.8), len * 0.97);
    let bh = d.r(0.08, 0.16);
    if d.chance(0.5) {
        d.stroke(
            1,
            transform(
                vec![[bx0, 0.0], [bx0, -bh], [bx1, -bh], [bx1, 0.0]],
                angle,
                flip,
            ),
            false,
        );
        for k in 1..d.rng.random_range(4..8) {
            let x = bx0 + (bx1 - bx0) * k as f32 / 8.0;
            d.stroke(2, transform(vec![[x, 0.0], [x, -bh]], angle, flip), false);
        }
    } else {
        let n = d.rng.random_range(5..10);
        let zig: Vec<[f32; 2]> = (0..=2 * n)
            .map(|i| {
                [
                    bx0 + (bx1 - bx0) * i as f32 / (2 * n) as f32,
                    if i % 2 == 0 { 0.0 } else { -bh },
                ]
            })
            .collect();
        d.stroke(1, transform(zig, angle, flip), false);
    }
    if d.chance(0.2) {
        let paste: Vec<[f32; 2]> = (0..=10)
            .map(|i| {
                [
                    bx0 + (bx1 - bx0) * i as f32 / 10.0,
                    -bh - 0.03 - 0.03 * (i as f32 * 1.3).sin().abs(),
                ]
            })
            .collect();
        d.stroke(3, transform(paste, angle, flip), false);
    }
}

pub(super) fn toothpaste<R: Rng>(d: &mut Drawer<R>) {
    let (len, wide, narrow) = (d.r(0.7, 0.9), d.r(0.24, 0.34), d.r(0.14, 0.22));
    let (angle, flip) = d.pose(0.7);
    let body = vec![
        [0.0, -wide / 2.0],
        [len, -narrow / 2.0],
        [len, narrow / 2.0],
        [0.0, wide / 2.0],
        [0.0, -wide / 2.0],
    ];
    d.stroke(0, transform(body, angle, flip), true);
    let (cl, cw) = (d.r(0.06, 0.12), narrow * d.r(0.5, 0.8));
    d.stroke(
        1,
        transform(
            rounded_rect(len, -cw / 2.0, len + cl, cw / 2.0, cw * 0.2),
            angle,
            flip,
        ),
        true,
    );
    if d.chance(0.6) {
        let n = d.rng.random_range(4..8);
        let zig: Vec<[f32; 2]> = (0..=n)
            .map(|i| {
                [
                    0.03 + 0.025 * (i % 2) as f32,
                    -wide / 2.0 + wide * i as f32 / n as f32,
                ]
            })
            .collect();
        d.stroke(2, transform(zig, angle, flip), false);
    } else {
        d.stroke(
            2,
            transform(vec![[0.05, -wide / 2.0], [0.05, wide / 2.0]], angle, flip),
            false,
        );
    }
    if d.chance(0.5) {
        for k in 0..d.rng.random_range(1..3) {
            let y = -0.03 + k as f32 * 0.05;
            d.stroke(
                3,
                transform(vec![[len * 0.3, y], [len * 0.7, y]], angle, flip),
                false,
            );
        }
    }
}
