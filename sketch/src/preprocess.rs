//! From strokes to the graph the GCN sees: the exact preprocessing, step by step.
//!
//! 1. Validate ([`Sketch::validate`] with real-valued bounds).
//! 2. Align and scale as QuickDraw does for raw input: subtract the bounding-box minimum, multiply by
//!    `255 / max(width, height)` (aspect ratio kept; the longer side spans 0..=255). QuickDraw
//!    simplified data is already in this frame and passes through unchanged. No rounding.
//! 3. Ramer-Douglas-Peucker per stroke with tolerance `rdp_epsilon` on that 0-255 scale: an
//!    interior point survives when its distance to the segment between the current endpoints is
//!    greater than ε (distance to the segment, so closed strokes work). Endpoints always survive;
//!    ε ≤ 0 keeps every point. Single-point strokes stay single points.
//! 4. Cap at `max_nodes` = N_s points in all, only when there are more: each stroke keeps its
//!    endpoints (its first point if it has one); if even those exceed N_s, strokes are kept in
//!    drawing order while their endpoints fit and the later ones dropped. The remaining budget
//!    `B = N_s − Σ endpoints` is shared over the strokes' interior points in proportion to their
//!    counts (`floor(B·iₛ/I)`, the leftover by largest remainder, ties to the earlier stroke); a stroke
//!    given `q` of its `i` interior points keeps interior number `floor((2j+1)·i / (2q))` for
//!    `j = 0..q` (evenly spread by index; interior points are numbered 0..i after the first point).
//! 5. Normalise into [0, 1] keeping aspect ratio: divide by 255 (so the longer side of the original
//!    drawing spans [0, 1]; y still points down).
//!
//! The graph ([`StrokeGraph`]): one node per kept point, ordered stroke by stroke in drawing order
//! and within a stroke in point order; `stroke_ids[n]` is the node's stroke index in the input
//! sketch; edges both ways between consecutive nodes of a stroke (`[a, a+1]` then `[a+1, a]`), none
//! between strokes and no self-loops. The GCN's neighbourhood adds the self-loop (see
//! [`StrokeGraph::neighbours`]).

use crate::types::{CoordRange, Sketch, SketchError};
use sketchgrasp_model::config::SketchEncoderConfig;

/// The preprocessing parameters (from [`SketchEncoderConfig`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PreprocessConfig {
    /// RDP tolerance on the 0-255 scale.
    pub rdp_epsilon: f32,
    /// Cap N_s on the node count (at least 2).
    pub max_nodes: usize,
}

impl Default for PreprocessConfig {
    /// The paper's: ε = 2.0, N_s = 256.
    fn default() -> Self {
        Self {
            rdp_epsilon: 2.0,
            max_nodes: 256,
        }
    }
}

impl From<&SketchEncoderConfig> for PreprocessConfig {
    fn from(c: &SketchEncoderConfig) -> Self {
        Self {
            rdp_epsilon: c.rdp_epsilon,
            max_nodes: c.max_nodes,
        }
    }
}

/// The stroke graph: the shared input of the runtime GCN and the training code.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StrokeGraph {
    /// Node features: `(x, y)` in [0, 1].
    pub nodes: Vec<[f32; 2]>,
    /// Per node, the index of its stroke in the input sketch (non-decreasing).
    pub stroke_ids: Vec<u32>,
    /// Directed edges `[from, to]`, both directions of every consecutive pair within a stroke.
    pub edges: Vec<[u32; 2]>,
}

/// Neighbour lists in compressed form: node `i`'s neighbours are
/// `indices[offsets[i]..offsets[i + 1]]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Neighbours {
    pub offsets: Vec<u32>,
    pub indices: Vec<u32>,
}

impl Neighbours {
    pub fn of(&self, i: usize) -> &[u32] {
        &self.indices[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }
    pub fn num_nodes(&self) -> usize {
        self.offsets.len() - 1
    }
}

impl StrokeGraph {
    pub fn num_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// Number of distinct strokes with at least one node.
    pub fn num_strokes(&self) -> usize {
        let mut n = 0;
        let mut last = None;
        for &s in &self.stroke_ids {
            if last != Some(s) {
                n += 1;
                last = Some(s);
            }
        }
        n
    }

    /// The GCN's neighbourhood N(i), per `model::config`: the node itself first, then the targets
    /// of its edges `[i, j]` in edge order (for a preprocessed graph: its previous and next point in
    /// the same stroke). Edges naming nodes that do not exist are ignored here
    /// (`gcn::validate_graph` rejects them).
    pub fn neighbours(&self) -> Neighbours {
        let mut nb = Neighbours {
            offsets: Vec::new(),
            indices: Vec::new(),
        };
        self.neighbours_into(&mut nb);
        nb
    }

    /// [`StrokeGraph::neighbours`] into reused buffers.
    pub fn neighbours_into(&self, nb: &mut Neighbours) {
        let n = self.nodes.len();
        let valid = |e: &&[u32; 2]| (e[0] as usize) < n && (e[1] as usize) < n;
        // offsets[i + 1] first counts node i's entries (itself + its out-edges), then is summed.
        nb.offsets.clear();
        nb.offsets.resize(n + 1, 1);
        nb.offsets[0] = 0;
        for e in self.edges.iter().filter(valid) {
            nb.offsets[e[0] as usize + 1] += 1;
        }
        for i in 0..n {
            nb.offsets[i + 1] += nb.offsets[i];
        }
        nb.indices.clear();
        nb.indices.resize(nb.offsets[n] as usize, 0);
        // Fill cursor per node: start at its offset; self first.
        for i in 0..n {
            nb.indices[nb.offsets[i] as usize] = i as u32;
        }
        let mut fill: Vec<u32> = nb.offsets[..n].iter().map(|o| o + 1).collect();
        for e in self.edges.iter().filter(valid) {
            let i = e[0] as usize;
            nb.indices[fill[i] as usize] = e[1];
            fill[i] += 1;
        }
    }

    /// Builds a graph from per-stroke node lists (already preprocessed), with the edge rule above.
    pub fn from_strokes(strokes: &[(u32, Vec<[f32; 2]>)]) -> Self {
        let mut g = StrokeGraph::default();
        for (id, points) in strokes {
            let first = g.nodes.len() as u32;
            for (k, p) in points.iter().enumerate() {
                g.nodes.push(*p);
                g.stroke_ids.push(*id);
                if k > 0 {
                    let a = first + k as u32 - 1;
                    g.edges.push([a, a + 1]);
                    g.edges.push([a + 1, a]);
                }
            }
        }
        g
    }
}

/// Runs steps 1-5 of the module docs.
pub fn preprocess(sketch: &Sketch, config: &PreprocessConfig) -> Result<StrokeGraph, SketchError> {
    if config.max_nodes < 2 {
        return Err(SketchError::Schema(format!(
            "max_nodes must be at least 2, not {}",
            config.max_nodes
        )));
    }
    sketch.validate(CoordRange::Real)?;
    let (lo, hi) = sketch.bounds().ok_or(SketchError::EmptyDrawing)?;
    let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    if extent <= 0.0 {
        return Err(SketchError::ZeroExtent);
    }
    let scale = 255.0 / extent;
    let strokes: Vec<Vec<[f32; 2]>> = sketch
        .strokes
        .iter()
        .map(|s| {
            let aligned: Vec<[f32; 2]> = s
                .points
                .iter()
                .map(|p| [(p[0] - lo[0]) * scale, (p[1] - lo[1]) * scale])
                .collect();
            let keep = rdp(&aligned, config.rdp_epsilon);
            keep.iter().map(|&k| aligned[k]).collect()
        })
        .collect();
    let counts: Vec<usize> = strokes.iter().map(Vec::len).collect();
    let picks = cap_nodes(&counts, config.max_nodes);
    let kept: Vec<(u32, Vec<[f32; 2]>)> = picks
        .into_iter()
        .enumerate()
        .filter(|(_, p)| !p.is_empty())
        .map(|(s, p)| {
            let pts = p
                .iter()
                .map(|&k| {
                    let q = strokes[s][k];
                    [q[0] / 255.0, q[1] / 255.0]
                })
                .collect();
            (s as u32, pts)
        })
        .collect();
    Ok(StrokeGraph::from_strokes(&kept))
}

/// Distance from `p` to the segment `a`-`b` (to `a` when the segment is a point).
pub fn point_segment_distance(p: [f32; 2], a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (ex, ey) = (a[0] + t * dx - p[0], a[1] + t * dy - p[1]);
    (ex * ex + ey * ey).sqrt()
}

/// Ramer-Douglas-Peucker: the indices of the points kept, ascending. Iterative (an explicit stack),
/// so 100,000-point strokes cannot overflow the call stack.
pub fn rdp(points: &[[f32; 2]], epsilon: f32) -> Vec<usize> {
    let n = points.len();
    if n <= 2 || epsilon <= 0.0 || epsilon.is_nan() {
        return (0..n).collect();
    }
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut stack = vec![(0, n - 1)];
    while let Some((first, last)) = stack.pop() {
        let mut best = (0.0f32, 0);
        for k in first + 1..last {
            let d = point_segment_distance(points[k], points[first], points[last]);
            if d > best.0 {
                best = (d, k);
            }
        }
        if best.0 > epsilon {
            keep[best.1] = true;
            stack.push((first, best.1));
            stack.push((best.1, last));
        }
    }
    (0..n).filter(|&k| keep[k]).collect()
}

/// Step 4: which points of each stroke survive the cap, given each stroke's point count.
pub fn cap_nodes(counts: &[usize], max_nodes: usize) -> Vec<Vec<usize>> {
    let total: usize = counts.iter().sum();
    if total <= max_nodes {
        return counts.iter().map(|&c| (0..c).collect()).collect();
    }
    // Endpoints first, strokes in drawing order while they fit.
    let mut fixed: Vec<usize> = vec![0; counts.len()];
    let mut used = 0;
    for (s, &c) in counts.iter().enumerate() {
        let m = c.min(2);
        if used + m > max_nodes {
            break;
        }
        fixed[s] = m;
        used += m;
    }
    let interior: Vec<usize> = counts
        .iter()
        .zip(&fixed)
        .map(|(&c, &m)| if m == 2 { c - 2 } else { 0 })
        .collect();
    let budget = max_nodes - used;
    let all: usize = interior.iter().sum();
    let mut quota: Vec<usize> = vec![0; counts.len()];
    if all > 0 {
        let mut rem: Vec<(usize, usize)> = Vec::new();
        let mut given = 0;
        for (s, &i) in interior.iter().enumerate() {
            // u128 keeps budget·i exact for any count.
            let num = budget as u128 * i as u128;
            quota[s] = (num / all as u128) as usize;
            given += quota[s];
            rem.push(((num % all as u128) as usize, s));
        }
        // Largest remainder first, earlier stroke on ties.
        rem.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(_, s) in rem.iter().take(budget.min(all) - given) {
            quota[s] += 1;
        }
    }
    counts
        .iter()
        .enumerate()
        .map(|(s, &c)| match fixed[s] {
            0 => vec![],
            1 => vec![0],
            _ => {
                let (i, q) = (interior[s], quota[s]);
                let mut v = Vec::with_capacity(q + 2);
                v.push(0);
                v.extend((0..q).map(|j| 1 + (2 * j + 1) * i / (2 * q)));
                v.push(c - 1);
                v
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Stroke;

    /// The textbook recursion, as the reference for the iterative version.
    fn rdp_recursive(points: &[[f32; 2]], eps: f32) -> Vec<usize> {
        fn go(p: &[[f32; 2]], first: usize, last: usize, eps: f32, out: &mut Vec<usize>) {
            let mut best = (0.0f32, 0);
            for k in first + 1..last {
                let d = point_segment_distance(p[k], p[first], p[last]);
                if d > best.0 {
                    best = (d, k);
                }
            }
            if best.0 > eps {
                go(p, first, best.1, eps, out);
                go(p, best.1, last, eps, out);
            } else {
                out.push(last);
            }
        }
        if points.len() <= 2 || eps <= 0.0 {
            return (0..points.len()).collect();
        }
        let mut out = vec![0];
        go(points, 0, points.len() - 1, eps, &mut out);
        out
    }

    #[test]
    fn rdp_collapses_collinear_points_and_keeps_endpoints() {
        let line: Vec<[f32; 2]> = (0..10).map(|i| [i as f32, 2.0 * i as f32]).collect();
        assert_eq!(rdp(&line, 2.0), vec![0, 9]);
        assert_eq!(rdp(&line, 0.0), (0..10).collect::<Vec<_>>());
        // A corner 5 units off the chord survives ε = 2, not ε = 6.
        let corner = [[0.0, 0.0], [5.0, 5.0], [10.0, 0.0]];
        assert_eq!(rdp(&corner, 2.0), vec![0, 1, 2]);
        assert_eq!(rdp(&corner, 6.0), vec![0, 2]);
        // A closed stroke (start = end) keeps its far point.
        let closed = [[0.0, 0.0], [3.0, 0.0], [10.0, 0.0], [3.0, 1.0], [0.0, 0.0]];
        assert_eq!(rdp(&closed, 2.0), vec![0, 2, 4]);
        assert_eq!(rdp(&[[1.0, 1.0]], 2.0), vec![0]);
        assert_eq!(rdp(&[], 2.0), Vec::<usize>::new());
    }

    #[test]
    fn rdp_matches_the_recursive_reference() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for trial in 0..200 {
            let n = rng.random_range(0..60);
            let mut p = [0.0f32, 0.0];
            let pts: Vec<[f32; 2]> = (0..n)
                .map(|_| {
                    p = [
                        p[0] + rng.random_range(-5.0..5.0),
                        p[1] + rng.random_range(-5.0..5.0),
                    ];
                    p
                })
                .collect();
            let eps = [0.0, 0.5, 2.0, 8.0][trial % 4];
            assert_eq!(rdp(&pts, eps), rdp_recursive(&pts, eps), "trial {trial}");
        }
    }

    #[test]
    fn cap_keeps_endpoints_and_spreads_interior_points() {
        assert_eq!(cap_nodes(&[3, 1], 10), vec![vec![0, 1, 2], vec![0]]);
        // 12 points, cap 6: endpoints 2 + 2 + 1, one interior point left for the long stroke.
        let picks = cap_nodes(&[8, 3, 1], 6);
        assert_eq!(picks, vec![vec![0, 4, 7], vec![0, 2], vec![0]]);
        // Interior quota spread evenly by index.
        assert_eq!(cap_nodes(&[11], 4), vec![vec![0, 3, 7, 10]]);
        // More strokes than the cap: later strokes are dropped.
        assert_eq!(
            cap_nodes(&[2, 2, 2], 5),
            vec![vec![0, 1], vec![0, 1], vec![]]
        );
        for counts in [vec![300], vec![100, 1, 57, 2, 400], vec![3; 200]] {
            for cap in [2, 7, 64, 256] {
                let picks = cap_nodes(&counts, cap);
                let n: usize = picks.iter().map(Vec::len).sum();
                assert_eq!(n, cap.min(counts.iter().sum()), "{counts:?} cap {cap}");
                for (p, &c) in picks.iter().zip(&counts) {
                    assert!(p.windows(2).all(|w| w[0] < w[1]) && p.iter().all(|&k| k < c));
                }
            }
        }
    }

    #[test]
    fn preprocess_aligns_scales_and_normalises() {
        // 510 wide, 100 tall, offset: the long side becomes [0, 1], aspect kept.
        let s = Sketch::new(vec![Stroke::new(vec![
            [10.0, 20.0],
            [265.0, 120.0],
            [520.0, 20.0],
        ])]);
        let g = preprocess(&s, &PreprocessConfig::default()).unwrap();
        assert_eq!(g.nodes, vec![[0.0, 0.0], [0.5, 100.0 / 510.0], [1.0, 0.0]]);
        assert_eq!(g.edges, vec![[0, 1], [1, 0], [1, 2], [2, 1]]);
        assert_eq!(g.stroke_ids, vec![0, 0, 0]);
        let all_same = Sketch::new(vec![Stroke::new(vec![[3.0, 3.0]; 4])]);
        assert_eq!(
            preprocess(&all_same, &PreprocessConfig::default()),
            Err(SketchError::ZeroExtent)
        );
    }

    #[test]
    fn neighbours_are_self_then_stroke_neighbours() {
        let g = StrokeGraph::from_strokes(&[
            (0, vec![[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]),
            (2, vec![[0.5, 0.5]]),
            (3, vec![[0.9, 0.9], [1.0, 1.0]]),
        ]);
        let nb = g.neighbours();
        let lists: Vec<Vec<u32>> = (0..g.num_nodes()).map(|i| nb.of(i).to_vec()).collect();
        assert_eq!(
            lists,
            vec![
                vec![0, 1],
                vec![1, 0, 2],
                vec![2, 1],
                vec![3],
                vec![4, 5],
                vec![5, 4]
            ]
        );
        // Same as self ∪ edge targets.
        for i in 0..g.num_nodes() {
            let mut from_edges: Vec<u32> = g
                .edges
                .iter()
                .filter(|e| e[0] as usize == i)
                .map(|e| e[1])
                .collect();
            from_edges.push(i as u32);
            from_edges.sort();
            let mut l = lists[i].clone();
            l.sort();
            assert_eq!(l, from_edges);
        }
        assert_eq!(g.num_strokes(), 3);
    }
}
