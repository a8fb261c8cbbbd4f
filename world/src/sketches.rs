//! Freehand-style sketches of each category, as people draw them (side views, mostly outlines),
//! on QuickDraw's simplified scale, plus a QuickDraw ndjson writer and reader.
//!
//! A sketch is built from a category template with random proportions and optional details
//! (stem, leaf, handle, rivets, ...), in random stroke order. Each stroke is a polyline resampled
//! densely, wobbled (low-frequency drift plus hand tremor), with overshoot at closures and ends,
//! rotated a little, then normalised the way QuickDraw's simplified set is: aligned to the top-left
//! (minimum 0), uniformly scaled to a maximum of 255, Ramer-Douglas-Peucker with ε = 2, rounded.
//!
//! The three sets draw from disjoint seed domains: `(split, category, index)` maps one-to-one onto
//! a seed, so no sketch is shared between train, testA and testB.

use crate::noise::mix64;
use crate::Category;
use rand::Rng;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};
use std::io::{BufRead, Write};

/// A sketch: strokes of `[x, y]` points on the 0-255 scale (y down).
pub type Strokes = Vec<Vec<[f32; 2]>>;

/// Which sketch set a sketch belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SketchSplit {
    #[serde(rename = "train")]
    Train,
    #[serde(rename = "testA")]
    TestA,
    #[serde(rename = "testB")]
    TestB,
}

impl SketchSplit {
    pub const ALL: [SketchSplit; 3] = [SketchSplit::Train, SketchSplit::TestA, SketchSplit::TestB];

    pub fn name(self) -> &'static str {
        match self {
            SketchSplit::Train => "train",
            SketchSplit::TestA => "testA",
            SketchSplit::TestB => "testB",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|x| x.name().eq_ignore_ascii_case(s))
    }

    fn tag(self) -> u64 {
        match self {
            SketchSplit::Train => 1,
            SketchSplit::TestA => 2,
            SketchSplit::TestB => 3,
        }
    }
}

/// The seed of sketch `index` of `category` in `split`; distinct for distinct triples
/// (`index < 2⁵²`).
pub fn sketch_seed(category: Category, split: SketchSplit, index: u64) -> u64 {
    (split.tag() << 60) | ((category.index() as u64) << 52) | (index & ((1 << 52) - 1))
}

/// A stable QuickDraw-style `key_id` (16 decimal digits) for a sketch.
pub fn sketch_key_id(category: Category, split: SketchSplit, index: u64) -> String {
    format!(
        "{:016}",
        mix64(sketch_seed(category, split, index)) % 10_000_000_000_000_000
    )
}

/// Generates sketch `index` of `category` in `split`.
pub fn generate_sketch(category: Category, split: SketchSplit, index: u64) -> Strokes {
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(mix64(sketch_seed(category, split, index)));
    let mut d = Drawer::new(&mut rng);
    match category {
        Category::Apple => apple(&mut d),
        Category::Banana => banana(&mut d),
        Category::Cup => cup(&mut d),
        Category::Knife => knife(&mut d),
        Category::Mouse => mouse(&mut d),
        Category::Screwdriver => screwdriver(&mut d),
        Category::Toothbrush => toothbrush(&mut d),
        Category::Toothpaste => toothpaste(&mut d),
    }
    d.finish()
}

/// Collects strokes in template units (about 0..1, y down) and turns them into hand-drawn ones.
struct Drawer<'a, R: Rng> {
    rng: &'a mut R,
    strokes: Vec<(u32, Vec<[f32; 2]>)>,
    wobble: f32,
}

impl<'a, R: Rng> Drawer<'a, R> {
    fn new(rng: &'a mut R) -> Self {
        let wobble = rng.random_range(0.004..0.014);
        Self {
            rng,
            strokes: Vec::new(),
            wobble,
        }
    }

    fn r(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.random_range(lo..hi)
    }

    fn chance(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }

    /// Adds a stroke with a drawing-order priority (lower first; ties shuffled).
    fn stroke(&mut self, order: u32, pts: Vec<[f32; 2]>, closed: bool) {
        let mut pts = densify(&pts, 0.01);
        if pts.len() < 2 {
            return;
        }
        // Overshoot: closed shapes run past their start, open ones past their ends.
        if closed {
            let extra = (pts.len() as f32 * self.r(0.02, 0.1)) as usize;
            let head: Vec<[f32; 2]> = pts.iter().skip(1).take(extra).copied().collect();
            pts.extend(head);
        } else if self.chance(0.5) {
            let n = pts.len();
            let (a, b) = (pts[n - 2], pts[n - 1]);
            let k = self.r(1.0, 4.0);
            pts.push([b[0] + (b[0] - a[0]) * k, b[1] + (b[1] - a[1]) * k]);
        }
        if self.chance(0.15) {
            pts.reverse();
        }
        // Low-frequency drift perpendicular to the stroke, then tremor.
        let (f, ph) = (self.r(0.5, 2.5), self.r(0.0, TAU));
        let amp = self.wobble * self.r(0.5, 1.5);
        let n = pts.len();
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let (a, b) = (pts[i.saturating_sub(1)], pts[(i + 1).min(n - 1)]);
            let (tx, ty) = (b[0] - a[0], b[1] - a[1]);
            let len = (tx * tx + ty * ty).sqrt().max(1e-6);
            let s = i as f32 / n as f32;
            let off = amp * (TAU * f * s + ph).sin();
            let jx = self.r(-0.3, 0.3) * self.wobble;
            let jy = self.r(-0.3, 0.3) * self.wobble;
            out.push([
                pts[i][0] - ty / len * off + jx,
                pts[i][1] + tx / len * off + jy,
            ]);
        }
        let key = order * 16 + self.rng.random_range(0..16);
        self.strokes.push((key, out));
    }

    fn finish(mut self) -> Strokes {
        self.strokes.sort_by_key(|s| s.0);
        let rot = self.r(-0.2, 0.2);
        let (s, c) = rot.sin_cos();
        let mut strokes: Vec<Vec<[f32; 2]>> = self
            .strokes
            .into_iter()
            .map(|(_, st)| {
                st.iter()
                    .map(|p| [c * p[0] - s * p[1], s * p[0] + c * p[1]])
                    .collect()
            })
            .collect();
        normalise_to_quickdraw(&mut strokes);
        strokes
            .into_iter()
            .map(|st| {
                rdp(&st, 2.0)
                    .into_iter()
                    .map(|p| [p[0].round(), p[1].round()])
                    .collect()
            })
            .collect()
    }
}

fn densify(pts: &[[f32; 2]], step: f32) -> Vec<[f32; 2]> {
    let mut out = Vec::new();
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        let n = ((len / step).ceil() as usize).max(1);
        for k in 0..n {
            let t = k as f32 / n as f32;
            out.push([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t]);
        }
    }
    if let Some(&last) = pts.last() {
        out.push(last);
    }
    out
}

/// QuickDraw's simplified normalisation: minimum 0, uniformly scaled to a maximum of 255.
pub fn normalise_to_quickdraw(strokes: &mut [Vec<[f32; 2]>]) {
    let all = strokes.iter().flatten();
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for p in all {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let span = (x1 - x0).max(y1 - y0);
    if span.is_nan() || span <= 0.0 {
        return;
    }
    let k = 255.0 / span;
    for p in strokes.iter_mut().flatten() {
        *p = [(p[0] - x0) * k, (p[1] - y0) * k];
    }
}

/// Ramer-Douglas-Peucker simplification of one stroke.
pub fn rdp(pts: &[[f32; 2]], eps: f32) -> Vec<[f32; 2]> {
    if pts.len() < 3 {
        return pts.to_vec();
    }
    let mut keep = vec![false; pts.len()];
    keep[0] = true;
    keep[pts.len() - 1] = true;
    let mut stack = vec![(0, pts.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        let (pa, pb) = (pts[a], pts[b]);
        let (dx, dy) = (pb[0] - pa[0], pb[1] - pa[1]);
        let len = (dx * dx + dy * dy).sqrt();
        let (mut best, mut at) = (0.0, a);
        for (i, p) in pts.iter().enumerate().take(b).skip(a + 1) {
            let d = if len > 0.0 {
                ((p[0] - pa[0]) * dy - (p[1] - pa[1]) * dx).abs() / len
            } else {
                ((p[0] - pa[0]).powi(2) + (p[1] - pa[1]).powi(2)).sqrt()
            };
            if d > best {
                best = d;
                at = i;
            }
        }
        if best > eps {
            keep[at] = true;
            stack.push((a, at));
            stack.push((at, b));
        }
    }
    pts.iter()
        .zip(keep)
        .filter(|(_, k)| *k)
        .map(|(p, _)| *p)
        .collect()
}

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

fn apple<R: Rng>(d: &mut Drawer<R>) {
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

fn banana<R: Rng>(d: &mut Drawer<R>) {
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
    let angle = d.r(-0.6, 0.6);
    let flip = d.chance(0.5);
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

fn cup<R: Rng>(d: &mut Drawer<R>) {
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

fn knife<R: Rng>(d: &mut Drawer<R>) {
    let (hl, hw, bl, bw) = (
        d.r(0.3, 0.45),
        d.r(0.07, 0.12),
        d.r(0.55, 0.8),
        d.r(0.1, 0.16),
    );
    let angle = d.r(-0.8, 0.8);
    let flip = d.chance(0.5);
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

fn mouse<R: Rng>(d: &mut Drawer<R>) {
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

fn screwdriver<R: Rng>(d: &mut Drawer<R>) {
    let (hl, hw, sl, sw) = (
        d.r(0.3, 0.45),
        d.r(0.12, 0.2),
        d.r(0.4, 0.7),
        d.r(0.02, 0.05),
    );
    let angle = d.r(-0.9, 0.9);
    let flip = d.chance(0.5);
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

fn toothbrush<R: Rng>(d: &mut Drawer<R>) {
    let (len, w) = (1.0, d.r(0.05, 0.09));
    let angle = d.r(-0.35, 0.35);
    let flip = d.chance(0.5);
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

fn toothpaste<R: Rng>(d: &mut Drawer<R>) {
    let (len, wide, narrow) = (d.r(0.7, 0.9), d.r(0.24, 0.34), d.r(0.14, 0.22));
    let angle = d.r(-0.7, 0.7);
    let flip = d.chance(0.5);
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

/// One line of a QuickDraw simplified ndjson file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuickDrawRecord {
    pub word: String,
    #[serde(default)]
    pub countrycode: String,
    #[serde(default)]
    pub timestamp: String,
    #[serde(default = "yes")]
    pub recognized: bool,
    pub key_id: String,
    /// Strokes as `[[x...], [y...]]`.
    pub drawing: Vec<Vec<Vec<f32>>>,
}

fn yes() -> bool {
    true
}

impl QuickDrawRecord {
    /// A record for our strokes (coordinates rounded to QuickDraw's integers).
    pub fn new(word: &str, key_id: String, strokes: &Strokes) -> Self {
        Self {
            word: word.to_string(),
            countrycode: "ZZ".to_string(),
            timestamp: "2026-01-01 00:00:00.00000 UTC".to_string(),
            recognized: true,
            key_id,
            drawing: strokes
                .iter()
                .map(|s| {
                    vec![
                        s.iter().map(|p| p[0].round()).collect(),
                        s.iter().map(|p| p[1].round()).collect(),
                    ]
                })
                .collect(),
        }
    }

    /// The strokes as points.
    pub fn strokes(&self) -> Strokes {
        self.drawing
            .iter()
            .map(|s| s[0].iter().zip(&s[1]).map(|(&x, &y)| [x, y]).collect())
            .collect()
    }
}

/// Writes records as QuickDraw simplified ndjson, integers for coordinates.
pub fn write_quickdraw_ndjson(
    mut out: impl Write,
    records: &[QuickDrawRecord],
) -> std::io::Result<()> {
    for r in records {
        let drawing: Vec<Vec<Vec<i64>>> = r
            .drawing
            .iter()
            .map(|s| {
                s.iter()
                    .map(|c| c.iter().map(|v| *v as i64).collect())
                    .collect()
            })
            .collect();
        let line = serde_json::json!({
            "word": r.word,
            "countrycode": r.countrycode,
            "timestamp": r.timestamp,
            "recognized": r.recognized,
            "key_id": r.key_id,
            "drawing": drawing,
        });
        writeln!(out, "{line}")?;
    }
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum SketchFileError {
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
    #[error("{file}:{line}: {message}")]
    Line {
        file: String,
        line: usize,
        message: String,
    },
}

/// Reads QuickDraw simplified ndjson; blank lines are skipped, anything else malformed is an error
/// naming the file and line.
pub fn read_quickdraw_ndjson(
    input: impl BufRead,
    file: &str,
) -> Result<Vec<QuickDrawRecord>, SketchFileError> {
    let mut out = Vec::new();
    for (i, line) in input.lines().enumerate() {
        let line = line.map_err(|source| SketchFileError::Io {
            file: file.to_string(),
            source,
        })?;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |message: String| SketchFileError::Line {
            file: file.to_string(),
            line: i + 1,
            message,
        };
        let rec: QuickDrawRecord =
            serde_json::from_str(&line).map_err(|e| bad(format!("not a QuickDraw record: {e}")))?;
        for (k, s) in rec.drawing.iter().enumerate() {
            if s.len() < 2 || s[0].len() != s[1].len() || s[0].is_empty() {
                return Err(bad(format!(
                    "stroke {k} must be [[x...], [y...]] with equally many, at least one, points"
                )));
            }
        }
        out.push(rec);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sketches_are_deterministic_on_the_quickdraw_scale() {
        for c in Category::ALL {
            for i in 0..20 {
                let s = generate_sketch(c, SketchSplit::Train, i);
                assert_eq!(s, generate_sketch(c, SketchSplit::Train, i));
                assert!(!s.is_empty(), "{c} #{i}: no strokes");
                let pts: Vec<&[f32; 2]> = s.iter().flatten().collect();
                assert!(pts
                    .iter()
                    .all(|p| (0.0..=255.0).contains(&p[0]) && (0.0..=255.0).contains(&p[1])));
                assert!(pts
                    .iter()
                    .all(|p| p[0].fract() == 0.0 && p[1].fract() == 0.0));
                let max = pts.iter().map(|p| p[0].max(p[1])).fold(0.0, f32::max);
                // Scaled to 255 before RDP, which may drop the extreme point by up to ε.
                assert!((252.0..=255.0).contains(&max), "{c}: maximum {max}");
                assert!(s.iter().all(|st| !st.is_empty()));
            }
        }
    }

    #[test]
    fn splits_use_disjoint_seeds_and_differ() {
        let mut seeds = std::collections::HashSet::new();
        for split in SketchSplit::ALL {
            for c in Category::ALL {
                for i in 0..200 {
                    assert!(seeds.insert(sketch_seed(c, split, i)));
                }
            }
        }
        let a = generate_sketch(Category::Cup, SketchSplit::TestA, 0);
        let b = generate_sketch(Category::Cup, SketchSplit::TestB, 0);
        assert_ne!(a, b);
    }

    #[test]
    fn rdp_reference_cases() {
        let line: Vec<[f32; 2]> = (0..10).map(|i| [i as f32, 0.0]).collect();
        assert_eq!(rdp(&line, 2.0), vec![[0.0, 0.0], [9.0, 0.0]]);
        let corner = vec![[0.0, 0.0], [5.0, 0.1], [10.0, 0.0], [10.0, 10.0]];
        assert_eq!(
            rdp(&corner, 2.0),
            vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]
        );
    }

    #[test]
    fn ndjson_round_trip_and_bad_lines() {
        let s = generate_sketch(Category::Apple, SketchSplit::TestA, 3);
        let rec = QuickDrawRecord::new(
            "apple",
            sketch_key_id(Category::Apple, SketchSplit::TestA, 3),
            &s,
        );
        let mut buf = Vec::new();
        write_quickdraw_ndjson(&mut buf, std::slice::from_ref(&rec)).unwrap();
        let text = String::from_utf8(buf).unwrap();
        assert!(text.starts_with("{\"countrycode\"") || text.contains("\"word\":\"apple\""));
        let back = read_quickdraw_ndjson(text.as_bytes(), "a.ndjson").unwrap();
        assert_eq!(back[0].strokes(), s);
        let bad = format!(
            "{text}\n{{\"word\": \"apple\", \"key_id\": \"1\", \"drawing\": [[[1,2],[3]]]}}\n"
        );
        let err = read_quickdraw_ndjson(bad.as_bytes(), "a.ndjson")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("a.ndjson:3:"), "{err}");
        let err = read_quickdraw_ndjson("not json\n".as_bytes(), "b.ndjson")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("b.ndjson:1:"), "{err}");
    }
}
