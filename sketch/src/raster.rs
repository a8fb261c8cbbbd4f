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
    let reach = width * 0.5 + 0.5;
    for (a, b) in segments(graph, size, width) {
        let lo = |v: f32| ((v - reach - 0.5).floor().max(0.0) as usize).min(size);
        let hi = |v: f32| ((v + reach + 0.5).ceil().max(0.0) as usize).min(size);
        for row in lo(a[1].min(b[1]))..hi(a[1].max(b[1])) {
            for col in lo(a[0].min(b[0]))..hi(a[0].max(b[0])) {
                let q = [col as f32 + 0.5, row as f32 + 0.5];
                let c = coverage(point_segment_distance(q, a, b), width);
                let px = &mut img[row * size + col];
                *px = px.max(c);
            }
        }
    }
    img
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
        let size = self.size;
        let reach = width * 0.5 + 0.5;
        let lo = |v: f32| ((v - reach - 0.5).floor().max(0.0) as usize).min(size);
        let hi = |v: f32| ((v + reach + 0.5).ceil().max(0.0) as usize).min(size);
        for row in lo(a[1].min(b[1]))..hi(a[1].max(b[1])) {
            for col in lo(a[0].min(b[0]))..hi(a[0].max(b[0])) {
                let q = [col as f32 + 0.5, row as f32 + 0.5];
                let alpha = coverage(point_segment_distance(q, a, b), width);
                let px = &mut self.rgb[row * size + col];
                for k in 0..3 {
                    px[k] = px[k] * (1.0 - alpha) + colour[k] * alpha;
                }
            }
        }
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
