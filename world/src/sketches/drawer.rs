//! The hand: strokes collected in template units, then densified, wobbled, overshot and normalised.

use super::simplify::{normalise_to_quickdraw, rdp};
use super::Strokes;
use rand::Rng;
use std::f32::consts::TAU;

/// Collects strokes in template units (about 0..1, y down) and turns them into hand-drawn ones.
pub(super) struct Drawer<'a, R: Rng> {
    pub(super) rng: &'a mut R,
    strokes: Vec<(u32, Vec<[f32; 2]>)>,
    wobble: f32,
}

impl<'a, R: Rng> Drawer<'a, R> {
    pub(super) fn new(rng: &'a mut R) -> Self {
        let wobble = rng.random_range(0.004..0.014);
        Self {
            rng,
            strokes: Vec::new(),
            wobble,
        }
    }

    pub(super) fn r(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.random_range(lo..hi)
    }

    pub(super) fn chance(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }

    /// One draw of [`Drawer::r`] per `[lo, hi]`, in order.
    pub(super) fn rs<const N: usize>(&mut self, ranges: [[f32; 2]; N]) -> [f32; N] {
        ranges.map(|[lo, hi]| self.r(lo, hi))
    }

    /// How a held tool lies: a tilt in `(-max_tilt, max_tilt)`, then whether it is mirrored.
    pub(super) fn pose(&mut self, max_tilt: f32) -> (f32, bool) {
        let angle = self.r(-max_tilt, max_tilt);
        (angle, self.chance(0.5))
    }

    /// Adds a stroke with a drawing-order priority (lower first; ties shuffled).
    pub(super) fn stroke(&mut self, order: u32, pts: Vec<[f32; 2]>, closed: bool) {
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

    pub(super) fn finish(mut self) -> Strokes {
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
