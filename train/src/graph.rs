//! The stroke graph the GCN consumes: nodes in [0, 1] and, per node, its graph neighbours (the
//! previous and next kept point of its stroke). The GCN adds the node itself to N(i).
//!
//! `sketchgrasp-sketch` owns the project's preprocessing; this is the same contract (RDP per stroke
//! at ε on the 0-255 scale, edges between consecutive kept points, aspect-preserving normalisation)
//! so training does not wait on it, and [`SketchGraph::from_parts`] takes any graph built elsewhere.

use crate::error::{Result, TrainError};
use sketchgrasp_sketch::StrokeGraph;

#[derive(Clone, Debug, PartialEq)]
pub struct SketchGraph {
    pub nodes: Vec<[f32; 2]>,
    pub neighbours: Vec<Vec<usize>>,
}

impl SketchGraph {
    pub fn from_parts(nodes: Vec<[f32; 2]>, neighbours: Vec<Vec<usize>>) -> Result<Self> {
        let g = Self { nodes, neighbours };
        g.validate()?;
        Ok(g)
    }

    pub fn validate(&self) -> Result<()> {
        if self.nodes.is_empty() {
            return Err(TrainError::BadSample("sketch graph has no nodes".into()));
        }
        if self.neighbours.len() != self.nodes.len() {
            return Err(TrainError::BadSample(format!(
                "sketch graph has {} nodes but {} neighbour lists",
                self.nodes.len(),
                self.neighbours.len()
            )));
        }
        if let Some(bad) = self
            .neighbours
            .iter()
            .flatten()
            .find(|&&j| j >= self.nodes.len())
        {
            return Err(TrainError::BadSample(format!(
                "sketch graph neighbour {bad} out of range"
            )));
        }
        if self.nodes.iter().flatten().any(|v| !v.is_finite()) {
            return Err(TrainError::BadSample(
                "sketch graph has a non-finite node".into(),
            ));
        }
        Ok(())
    }

    /// The same graph as the sketch crate's [`StrokeGraph`] (what its rasteriser and encoders
    /// take): an edge `[i, j]` per neighbour `j ≠ i` of `i`; strokes are the runs of nodes linked
    /// to their predecessor (how [`Self::from_strokes`] and the sketch crate lay them out).
    pub fn to_stroke_graph(&self) -> StrokeGraph {
        let mut stroke = 0u32;
        let stroke_ids = (0..self.nodes.len())
            .map(|i| {
                if i > 0 && !self.neighbours[i].contains(&(i - 1)) {
                    stroke += 1;
                }
                stroke
            })
            .collect();
        let edges = self
            .neighbours
            .iter()
            .enumerate()
            // A graph from `dataset_data::graph_of` lists the node itself too (the GCN's N(i)).
            .flat_map(|(i, nb)| {
                nb.iter()
                    .filter(move |&&j| j != i)
                    .map(move |&j| [i as u32, j as u32])
            })
            .collect();
        StrokeGraph {
            nodes: self.nodes.clone(),
            stroke_ids,
            edges,
        }
    }

    /// Strokes on the 0-255 scale → graph, at most `max_nodes` nodes (longest strokes kept whole
    /// first would bias the shape, so points are dropped uniformly instead).
    pub fn from_strokes(strokes: &[Vec<[f32; 2]>], epsilon: f32, max_nodes: usize) -> Result<Self> {
        let mut kept: Vec<Vec<[f32; 2]>> = strokes
            .iter()
            .filter(|s| !s.is_empty())
            .map(|s| rdp(s, epsilon))
            .collect();
        let total: usize = kept.iter().map(Vec::len).sum();
        if total == 0 {
            return Err(TrainError::BadSample("sketch has no points".into()));
        }
        if total > max_nodes {
            let keep_ratio = max_nodes as f32 / total as f32;
            for s in &mut kept {
                let n = ((s.len() as f32 * keep_ratio).floor() as usize).max(1);
                let picked: Vec<[f32; 2]> = (0..n)
                    .map(|i| {
                        s[if n == 1 {
                            0
                        } else {
                            i * (s.len() - 1) / (n - 1)
                        }]
                    })
                    .collect();
                *s = picked;
            }
        }
        let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
        for p in kept.iter().flatten() {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        let scale = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
        let mut nodes = Vec::new();
        let mut neighbours = Vec::new();
        for s in &kept {
            let base = nodes.len();
            for (i, p) in s.iter().enumerate() {
                nodes.push([(p[0] - lo[0]) / scale, (p[1] - lo[1]) / scale]);
                let mut nb = Vec::new();
                if i > 0 {
                    nb.push(base + i - 1);
                }
                if i + 1 < s.len() {
                    nb.push(base + i + 1);
                }
                neighbours.push(nb);
            }
        }
        Self::from_parts(nodes, neighbours)
    }
}

/// Ramer-Douglas-Peucker simplification of one polyline.
pub fn rdp(points: &[[f32; 2]], epsilon: f32) -> Vec<[f32; 2]> {
    if points.len() < 3 {
        return points.to_vec();
    }
    let mut keep = vec![false; points.len()];
    keep[0] = true;
    keep[points.len() - 1] = true;
    let mut stack = vec![(0usize, points.len() - 1)];
    while let Some((a, b)) = stack.pop() {
        let (pa, pb) = (points[a], points[b]);
        let (dx, dy) = (pb[0] - pa[0], pb[1] - pa[1]);
        let len = (dx * dx + dy * dy).sqrt();
        let mut best = (0.0f32, a);
        for i in a + 1..b {
            let p = points[i];
            let d = if len > 0.0 {
                ((p[0] - pa[0]) * dy - (p[1] - pa[1]) * dx).abs() / len
            } else {
                ((p[0] - pa[0]).powi(2) + (p[1] - pa[1]).powi(2)).sqrt()
            };
            if d > best.0 {
                best = (d, i);
            }
        }
        if best.0 > epsilon {
            keep[best.1] = true;
            stack.push((a, best.1));
            stack.push((best.1, b));
        }
    }
    points
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| *p)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rdp_drops_collinear_points() {
        let line: Vec<[f32; 2]> = (0..10).map(|i| [i as f32, 2.0 * i as f32]).collect();
        assert_eq!(rdp(&line, 1.0), vec![[0.0, 0.0], [9.0, 18.0]]);
    }

    #[test]
    fn graph_links_consecutive_points_only() {
        let strokes = vec![
            vec![[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]],
            vec![[10.0, 10.0]],
        ];
        let g = SketchGraph::from_strokes(&strokes, 2.0, 256).unwrap();
        assert_eq!(g.nodes.len(), 4);
        assert_eq!(g.neighbours, vec![vec![1], vec![0, 2], vec![1], vec![]]);
        assert_eq!(g.nodes[1], [1.0, 0.0]);
        assert_eq!(g.nodes[2], [1.0, 0.5]);
    }

    #[test]
    fn the_sketch_crates_graph_comes_back_whole() {
        // As `dataset_data::graph_of` converts it (N(i), the node itself first), then back.
        let original = StrokeGraph::from_strokes(&[
            (0, vec![[0.0, 0.0], [1.0, 0.0], [1.0, 0.5]]),
            (1, vec![[0.1, 0.1]]),
            (2, vec![[0.0, 0.9], [0.5, 0.9]]),
        ]);
        let nb = original.neighbours();
        let g = SketchGraph::from_parts(
            original.nodes.clone(),
            (0..original.num_nodes())
                .map(|i| nb.of(i).iter().map(|&j| j as usize).collect())
                .collect(),
        )
        .unwrap();
        let mut back = g.to_stroke_graph();
        assert_eq!(back.nodes, original.nodes);
        assert_eq!(back.stroke_ids, vec![0, 0, 0, 1, 2, 2]);
        let mut want = original.edges.clone();
        want.sort();
        back.edges.sort();
        assert_eq!(back.edges, want);
    }

    #[test]
    fn bad_graph_is_a_typed_error() {
        let err = SketchGraph::from_parts(vec![[0.0, 0.0]], vec![vec![3]]).unwrap_err();
        assert!(err.to_string().contains("out of range"), "{err}");
    }
}
