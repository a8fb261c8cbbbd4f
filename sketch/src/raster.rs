//! Anti-aliased rasterising of stroke graphs, and pictures of what the encoder sees.
//!
//! Coverage model: a pixel's ink is `clamp(w/2 + 0.5 − d, 0, 1)` with `d` the distance from the
//! pixel centre to the nearest segment and `w` the line width in pixels: a 1-pixel-wide soft edge
//! around a stroke of width `w`. Graph coordinates `u ∈ [0, 1]` map to pixel coordinates
//! `pad + u·(size − 2·pad)` with `pad = w` (so strokes on the border are not clipped); pixel
//! `(col, row)` has its centre at `(col + 0.5, row + 0.5)`. Every edge `[a, b]` with `a < b` is one
//! segment; a node without edges is a dot (a zero-length segment).
//!
//! [`rasterize`] visits only each segment's bounding box; [`rasterize_reference`] evaluates every
//! pixel against every segment. The coverage is monotone in `d`, so the two agree exactly.

use crate::preprocess::{point_segment_distance, StrokeGraph};
use std::path::Path;

/// The segments of a graph in pixel coordinates.
pub fn segments(graph: &StrokeGraph, size: usize, width: f32) -> Vec<([f32; 2], [f32; 2])> {
    let pad = width;
    let span = size as f32 - 2.0 * pad;
    let px = |p: [f32; 2]| [pad + p[0] * span, pad + p[1] * span];
    let mut has_edge = vec![false; graph.num_nodes()];
    let mut out = Vec::new();
    for e in &graph.edges {
        let (a, b) = (e[0] as usize, e[1] as usize);
        if a < b && b < graph.num_nodes() {
            out.push((px(graph.nodes[a]), px(graph.nodes[b])));
            has_edge[a] = true;
            has_edge[b] = true;
        }
    }
    for (i, &p) in graph.nodes.iter().enumerate() {
        if !has_edge[i] {
            out.push((px(p), px(p)));
        }
    }
    out
}

fn coverage(d: f32, width: f32) -> f32 {
    (width * 0.5 + 0.5 - d).clamp(0.0, 1.0)
}

/// Ink coverage in [0, 1], `size × size`, row-major (row 0 at the top).
pub fn rasterize(graph: &StrokeGraph, size: usize, width: f32) -> Vec<f32> {
    let mut img = vec![0.0f32; size * size];
    for (a, b) in segments(graph, size, width) {
        for_each_covered(a, b, width, size, |i, c| img[i] = img[i].max(c));
    }
    img
}

/// Calls `f(row · size + col, coverage)` for every pixel of the `size × size` grid within reach of
/// the segment `a`–`b` (its bounding box grown by the soft edge), row by row.
fn for_each_covered(
    a: [f32; 2],
    b: [f32; 2],
    width: f32,
    size: usize,
    mut f: impl FnMut(usize, f32),
) {
    let reach = width * 0.5 + 0.5;
    let lo = |v: f32| ((v - reach - 0.5).floor().max(0.0) as usize).min(size);
    let hi = |v: f32| ((v + reach + 0.5).ceil().max(0.0) as usize).min(size);
    for row in lo(a[1].min(b[1]))..hi(a[1].max(b[1])) {
        for col in lo(a[0].min(b[0]))..hi(a[0].max(b[0])) {
            let q = [col as f32 + 0.5, row as f32 + 0.5];
            f(
                row * size + col,
                coverage(point_segment_distance(q, a, b), width),
            );
        }
    }
}

/// Every pixel against every segment: the reference for [`rasterize`].
pub fn rasterize_reference(graph: &StrokeGraph, size: usize, width: f32) -> Vec<f32> {
    let segs = segments(graph, size, width);
    let mut img = vec![0.0f32; size * size];
    for row in 0..size {
        for col in 0..size {
            let q = [col as f32 + 0.5, row as f32 + 0.5];
            let d = segs
                .iter()
                .map(|&(a, b)| point_segment_distance(q, a, b))
                .fold(f32::INFINITY, f32::min);
            img[row * size + col] = coverage(d, width);
        }
    }
    img
}

/// An RGB picture built by alpha-blending anti-aliased shapes.
pub struct Canvas {
    size: usize,
    rgb: Vec<[f32; 3]>,
}

/// A distinct colour per stroke, for pictures.
pub fn stroke_colour(stroke: u32) -> [f32; 3] {
    const PALETTE: [[f32; 3]; 6] = [
        [0.12, 0.47, 0.71],
        [1.00, 0.50, 0.05],
        [0.17, 0.63, 0.17],
        [0.84, 0.15, 0.16],
        [0.58, 0.40, 0.74],
        [0.55, 0.34, 0.29],
    ];
    PALETTE[stroke as usize % PALETTE.len()]
}

impl Canvas {
    /// A white square canvas.
    pub fn new(size: usize) -> Self {
        Self {
            size,
            rgb: vec![[1.0; 3]; size * size],
        }
    }

    /// Blends one anti-aliased segment (pixel coordinates) in `colour`.
    pub fn segment(&mut self, a: [f32; 2], b: [f32; 2], width: f32, colour: [f32; 3]) {
        for_each_covered(a, b, width, self.size, |i, alpha| {
            let px = &mut self.rgb[i];
            for k in 0..3 {
                px[k] = px[k] * (1.0 - alpha) + colour[k] * alpha;
            }
        });
    }

    /// Writes the canvas as an 8-bit RGB PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), image::ImageError> {
        let bytes: Vec<u8> = self
            .rgb
            .iter()
            .flatten()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        image::save_buffer(
            path,
            &bytes,
            self.size as u32,
            self.size as u32,
            image::ExtendedColorType::Rgb8,
        )
    }

    pub fn pixel(&self, col: usize, row: usize) -> [f32; 3] {
        self.rgb[row * self.size + col]
    }
}

/// A picture of what the encoder sees: `full` (the sketch with every point, e.g. preprocessed with
/// ε = 0) as wide light-grey strokes, then the graph's edges coloured per stroke and its nodes as
/// dark dots, all in the same frame.
pub fn draw_graph(full: &StrokeGraph, graph: &StrokeGraph, size: usize) -> Canvas {
    let mut canvas = Canvas::new(size);
    let pad = 10.0;
    let to_px = |g: &StrokeGraph| segments(g, size, pad);
    for (a, b) in to_px(full) {
        canvas.segment(a, b, 5.0, [0.82, 0.82, 0.82]);
    }
    let span = size as f32 - 2.0 * pad;
    let px = |p: [f32; 2]| [pad + p[0] * span, pad + p[1] * span];
    for e in graph.edges.iter().filter(|e| e[0] < e[1]) {
        let (a, b) = (e[0] as usize, e[1] as usize);
        if b < graph.num_nodes() {
            let colour = stroke_colour(graph.stroke_ids[a]);
            canvas.segment(px(graph.nodes[a]), px(graph.nodes[b]), 1.5, colour);
        }
    }
    for &p in &graph.nodes {
        canvas.segment(px(p), px(p), 4.0, [0.1, 0.1, 0.1]);
    }
    canvas
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn fast_raster_equals_the_reference() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for trial in 0..20 {
            let strokes: Vec<(u32, Vec<[f32; 2]>)> = (0..rng.random_range(1..5))
                .map(|s| {
                    let n = rng.random_range(1..8);
                    let pts = (0..n)
                        .map(|_| [rng.random_range(0.0..=1.0), rng.random_range(0.0..=1.0)])
                        .collect();
                    (s, pts)
                })
                .collect();
            let g = StrokeGraph::from_strokes(&strokes);
            let (size, width) = ([17, 32, 64][trial % 3], [1.0, 2.0, 3.5][trial % 3]);
            assert_eq!(
                rasterize(&g, size, width),
                rasterize_reference(&g, size, width),
                "trial {trial}"
            );
        }
    }

    #[test]
    fn a_horizontal_line_has_its_area_and_soft_edges() {
        // From pixel x = 2 + 0.1·60 to 2 + 0.9·60 at y = 2 + 0.5·60 = 32 on a 64 canvas, width 2.
        let g = StrokeGraph::from_strokes(&[(0, vec![[0.1, 0.5], [0.9, 0.5]])]);
        let img = rasterize(&g, 64, 2.0);
        let at = |x: usize, y: usize| img[y * 64 + x];
        // The line runs along the pixel boundary y = 32: rows 31 and 32 have centres 0.5 away.
        assert_eq!(at(30, 31), 1.0);
        assert_eq!(at(30, 32), 1.0);
        assert_eq!(at(30, 30), 0.0);
        assert_eq!(at(30, 10), 0.0);
        let area: f32 = img.iter().sum();
        let expected = 48.0 * 2.0 + std::f32::consts::PI; // body + two round caps of radius 1
        assert!(
            (area - expected).abs() < 0.05 * expected,
            "{area} vs {expected}"
        );
        // Anti-aliased: a diagonal has intermediate values.
        let d = rasterize(
            &StrokeGraph::from_strokes(&[(0, vec![[0.0, 0.0], [1.0, 0.7]])]),
            64,
            1.0,
        );
        assert!(d.iter().any(|&v| v > 0.05 && v < 0.95));
    }

    #[test]
    fn pictures_draw_strokes_nodes_and_edges() {
        let g =
            StrokeGraph::from_strokes(&[(0, vec![[0.0, 0.0], [1.0, 1.0]]), (1, vec![[1.0, 0.0]])]);
        let c = draw_graph(&g, &g, 100);
        // Node at the top-left corner (pixel 10, 10) is dark; the middle of the diagonal carries the
        // first stroke's colour over grey; an empty corner stays white.
        assert!(c.pixel(10, 10).iter().all(|&v| v < 0.3));
        let mid = c.pixel(50, 50);
        assert!(
            (mid[2] - stroke_colour(0)[2]).abs() < 0.2 && mid[0] < 0.5,
            "{mid:?}"
        );
        assert_eq!(c.pixel(10, 89), [1.0; 3]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("g.png");
        c.save_png(&path).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 100);
    }
}
