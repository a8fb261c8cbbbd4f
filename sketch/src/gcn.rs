//! The paper's graph sketch encoder: four EdgeConv layers over the stroke graph, max-pooled to Fs.
//!
//! Per `model::config` (the contract with training), with H hidden and C output channels:
//!
//! ```text
//! x0 = EdgeConv0(p)            p: node (x, y) in [0, 1]            2 → H
//! x1 = x0 + EdgeConv1(x0)      residual                             H → H
//! x2 = x1 + EdgeConv2(x1)
//! x3 = x2 + EdgeConv3(x2)
//! z  = [x0 ‖ x1 ‖ x2 ‖ x3]                                          4H
//! Fs = max over nodes of ReLU(BN(proj(z)))                          4H → C, BN eval, eps 1e-5
//! EdgeConv(x)ᵢ = max_{j ∈ N(i)} ReLU(W·[xᵢ ‖ xⱼ − xᵢ] + b),   N(i) = {i} ∪ graph neighbours
//! ```
//!
//! Tensors (PyTorch layout): `sketch.conv0.lin.{weight [H, 4], bias [H]}`,
//! `sketch.conv{1,2,3}.lin.{weight [H, 2H], bias [H]}`, `sketch.proj.{weight [C, 4H], bias [C]}`,
//! `sketch.bn.{weight, bias, running_mean, running_var} [C]`. H = 128, C = 1024 has 626,688
//! parameters (BN running statistics are buffers, not parameters).
//!
//! Two implementations behind one [`GraphSketchEncoder`]:
//! - [`GraphSketchEncoder::encode_reference`]: literal. Per layer, gather one row `[xᵢ ‖ xⱼ − xᵢ]` per
//!   (node, neighbour) pair, multiply by Wᵀ with naive loops, ReLU, max per node; BN applied as
//!   written.
//! - [`GraphSketchEncoder::encode`]: with `W = [Wa | Wb]`, `W·[xᵢ; xⱼ − xᵢ] = (Wa − Wb)·xᵢ + Wb·xⱼ`,
//!   so one per-node GEMM `X · [(Wa − Wb)ᵀ | Wbᵀ]` (N × 2H) gives both halves, and since ReLU and `+`
//!   are monotone, `x'ᵢ = ReLU(Aᵢ + b + max_{j∈N(i)} Bⱼ)`: the gather becomes a max over rows. BN is
//!   folded into `proj` at load, and the final max over nodes is taken before the bias and ReLU
//!   (`max_i ReLU(pᵢ + b) = ReLU(max_i pᵢ + b)`). Exact in real arithmetic; in f32 the two agree to
//!   rounding.

use crate::preprocess::StrokeGraph;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::{Rng, SeedableRng};
use sketchgrasp_model::config::SketchEncoderConfig;
use sketchgrasp_model::weights::{NamedTensor, Weights, WeightsError};

/// BatchNorm epsilon fixed by the config contract.
pub const BN_EPS: f32 = 1e-5;

/// Why a graph cannot be encoded.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum GraphError {
    #[error("the graph has no nodes")]
    Empty,
    #[error("the graph has {nodes} nodes but {ids} stroke ids")]
    StrokeIds { nodes: usize, ids: usize },
    #[error("node {node}: coordinate is not finite")]
    NonFinite { node: usize },
    #[error("edge {edge} = {from} → {to} names a node outside 0..{nodes}")]
    EdgeOutOfRange {
        edge: usize,
        from: u32,
        to: u32,
        nodes: usize,
    },
}

/// Names of the GCN's tensors, in the order [`GraphSketchEncoder::tensor_specs`] lists them.
fn conv_name(l: usize, what: &str) -> String {
    format!("sketch.conv{l}.lin.{what}")
}

/// The literal weights, PyTorch layout.
#[derive(Clone, Debug)]
struct RawParams {
    conv_w: [Vec<f32>; 4],
    conv_b: [Vec<f32>; 4],
    proj_w: Vec<f32>,
    proj_b: Vec<f32>,
    bn_weight: Vec<f32>,
    bn_bias: Vec<f32>,
    bn_mean: Vec<f32>,
    bn_var: Vec<f32>,
}

/// Reusable buffers for [`GraphSketchEncoder::encode_into`], so the hot path does not allocate
/// once they have grown to the largest graph seen.
#[derive(Default, Debug)]
pub struct Scratch {
    points: Vec<f32>,
    neighbours: Option<crate::preprocess::Neighbours>,
    z: Vec<f32>,
    ab: Vec<f32>,
    /// One node's max over its neighbours, H values.
    max: Vec<f32>,
    proj: Vec<f32>,
}

/// The graph sketch encoder (see the module docs).
#[derive(Clone, Debug)]
pub struct GraphSketchEncoder {
    hidden: usize,
    channels: usize,
    raw: RawParams,
    /// Per layer, `[(Wa − Wb)ᵀ | Wbᵀ]`: d_in × 2H, row-major.
    fused: [Vec<f32>; 4],
    /// `proj` with BN folded in: C × 4H, row-major (used transposed).
    proj_folded: Vec<f32>,
    proj_bias_folded: Vec<f32>,
    par: Par,
}

impl GraphSketchEncoder {
    /// The tensors the encoder reads, with their shapes.
    pub fn tensor_specs(hidden: usize, channels: usize) -> Vec<(String, Vec<usize>)> {
        let h = hidden;
        let mut v = Vec::new();
        for l in 0..4 {
            let d_in = if l == 0 { 2 } else { h };
            v.push((conv_name(l, "weight"), vec![h, 2 * d_in]));
            v.push((conv_name(l, "bias"), vec![h]));
        }
        v.push(("sketch.proj.weight".into(), vec![channels, 4 * h]));
        v.push(("sketch.proj.bias".into(), vec![channels]));
        for what in ["weight", "bias", "running_mean", "running_var"] {
            v.push((format!("sketch.bn.{what}"), vec![channels]));
        }
        v
    }

    /// Learnable parameters (everything but BN running statistics).
    pub fn num_parameters(hidden: usize, channels: usize) -> usize {
        Self::tensor_specs(hidden, channels)
            .iter()
            .filter(|(n, _)| !n.contains("running_"))
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }

    /// Takes the `sketch.*` tensors from `weights` (other tensors are left for other parts).
    pub fn new(
        config: &SketchEncoderConfig,
        channels: usize,
        weights: &mut Weights,
    ) -> Result<Self, WeightsError> {
        let h = config.hidden;
        if h == 0 || channels == 0 {
            return Err(WeightsError::Invalid {
                name: "sketch".into(),
                reason: format!("hidden ({h}) and channels ({channels}) must be positive"),
            });
        }
        let mut take = |name: &str, shape: &[usize]| -> Result<Vec<f32>, WeightsError> {
            let data = weights.take(name, shape)?;
            if let Some(k) = data.iter().position(|v| !v.is_finite()) {
                return Err(WeightsError::Invalid {
                    name: name.into(),
                    reason: format!("element {k} is not finite"),
                });
            }
            Ok(data)
        };
        let mut conv_w: [Vec<f32>; 4] = Default::default();
        let mut conv_b: [Vec<f32>; 4] = Default::default();
        for l in 0..4 {
            let d_in = if l == 0 { 2 } else { h };
            conv_w[l] = take(&conv_name(l, "weight"), &[h, 2 * d_in])?;
            conv_b[l] = take(&conv_name(l, "bias"), &[h])?;
        }
        let raw = RawParams {
            conv_w,
            conv_b,
            proj_w: take("sketch.proj.weight", &[channels, 4 * h])?,
            proj_b: take("sketch.proj.bias", &[channels])?,
            bn_weight: take("sketch.bn.weight", &[channels])?,
            bn_bias: take("sketch.bn.bias", &[channels])?,
            bn_mean: take("sketch.bn.running_mean", &[channels])?,
            bn_var: take("sketch.bn.running_var", &[channels])?,
        };
        if let Some(c) = raw.bn_var.iter().position(|&v| v + BN_EPS <= 0.0) {
            return Err(WeightsError::Invalid {
                name: "sketch.bn.running_var".into(),
                reason: format!(
                    "element {c} = {} makes var + eps non-positive",
                    raw.bn_var[c]
                ),
            });
        }
        Ok(Self::build(h, channels, raw))
    }

    /// Seeded random weights (PyTorch-default uniform init; BN statistics randomised too, so the
    /// fold is exercised), as tensors that [`GraphSketchEncoder::new`] and training can load.
    pub fn random_tensors(hidden: usize, channels: usize, seed: u64) -> Vec<NamedTensor> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        Self::tensor_specs(hidden, channels)
            .into_iter()
            .map(|(name, shape)| {
                let n: usize = shape.iter().product();
                let fan_in = if name.contains("conv") {
                    if name.ends_with("weight") {
                        shape[1]
                    } else {
                        // bias: same fan-in as its weight
                        if name.contains("conv0") {
                            4
                        } else {
                            2 * hidden
                        }
                    }
                } else {
                    4 * hidden
                };
                let bound = 1.0 / (fan_in as f32).sqrt();
                let (lo, hi) = match name.as_str() {
                    "sketch.bn.weight" | "sketch.bn.running_var" => (0.5, 1.5),
                    "sketch.bn.bias" | "sketch.bn.running_mean" => (-0.1, 0.1),
                    _ => (-bound, bound),
                };
                let data = (0..n).map(|_| rng.random_range(lo..hi)).collect();
                NamedTensor::new(name, shape, data)
            })
            .collect()
    }

    /// An encoder on [`GraphSketchEncoder::random_tensors`].
    pub fn random(config: &SketchEncoderConfig, channels: usize, seed: u64) -> Self {
        let tensors = Self::random_tensors(config.hidden, channels, seed);
        let mut w = Weights::from_tensors("random", tensors).expect("specs are consistent");
        Self::new(config, channels, &mut w).expect("random weights have the right shapes")
    }

    fn build(h: usize, channels: usize, raw: RawParams) -> Self {
        let fused = std::array::from_fn(|l| {
            let d = if l == 0 { 2 } else { h };
            let w = &raw.conv_w[l];
            let mut m = vec![0.0; d * 2 * h];
            for c in 0..h {
                for k in 0..d {
                    let (wa, wb) = (w[c * 2 * d + k], w[c * 2 * d + d + k]);
                    m[k * 2 * h + c] = wa - wb;
                    m[k * 2 * h + h + c] = wb;
                }
            }
            m
        });
        let k = 4 * h;
        let mut proj_folded = raw.proj_w.clone();
        let mut proj_bias_folded = vec![0.0; channels];
        for c in 0..channels {
            let s = raw.bn_weight[c] / (raw.bn_var[c] + BN_EPS).sqrt();
            for v in &mut proj_folded[c * k..(c + 1) * k] {
                *v *= s;
            }
            proj_bias_folded[c] = (raw.proj_b[c] - raw.bn_mean[c]) * s + raw.bn_bias[c];
        }
        Self {
            hidden: h,
            channels,
            raw,
            fused,
            proj_folded,
            proj_bias_folded,
            par: Par::Seq,
        }
    }

    /// Fs length C.
    pub fn channels(&self) -> usize {
        self.channels
    }
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// Parallelism of the GEMMs (default: single thread).
    pub fn with_parallelism(mut self, par: Par) -> Self {
        self.par = par;
        self
    }

    /// `threads` ≤ 1: single thread; otherwise a rayon pool of that many threads.
    pub fn with_threads(self, threads: usize) -> Self {
        let par = if threads <= 1 {
            Par::Seq
        } else {
            Par::rayon(threads)
        };
        self.with_parallelism(par)
    }

    /// Fs for one graph (fast path).
    pub fn encode(&self, graph: &StrokeGraph) -> Result<Vec<f32>, GraphError> {
        let mut out = vec![0.0; self.channels];
        self.encode_into(graph, &mut Scratch::default(), &mut out)?;
        Ok(out)
    }

    /// Fs into `out` (length C), reusing `scratch`.
    pub fn encode_into(
        &self,
        graph: &StrokeGraph,
        scratch: &mut Scratch,
        out: &mut [f32],
    ) -> Result<(), GraphError> {
        assert_eq!(out.len(), self.channels, "Fs buffer must have C elements");
        validate_graph(graph)?;
        let nb = scratch
            .neighbours
            .get_or_insert_with(|| crate::preprocess::Neighbours {
                offsets: Vec::new(),
                indices: Vec::new(),
            });
        graph.neighbours_into(nb);
        let nb = &*nb;
        let n = graph.num_nodes();
        let h = self.hidden;
        let width = 4 * h;
        scratch.z.resize(n * width, 0.0);
        scratch.ab.resize(n * 2 * h, 0.0);
        scratch.points.clear();
        scratch.points.extend(graph.nodes.iter().flatten());
        let pts = &scratch.points;
        for l in 0..4 {
            let bias = &self.raw.conv_b[l];
            {
                // x_{l-1} is the column block (l-1)·H..l·H of z (the points for layer 0).
                let input = if l == 0 {
                    MatRef::from_row_major_slice(pts, n, 2)
                } else {
                    MatRef::from_row_major_slice(&scratch.z, n, width).subcols((l - 1) * h, h)
                };
                let d = input.ncols();
                let m = MatRef::from_row_major_slice(&self.fused[l], d, 2 * h);
                let ab = MatMut::from_row_major_slice_mut(&mut scratch.ab, n, 2 * h);
                matmul(ab, Accum::Replace, input, m, 1.0, self.par);
            }
            scratch.max.resize(h, 0.0);
            let (ab, z, max) = (&scratch.ab, &mut scratch.z, &mut scratch.max);
            sketchgrasp_model::vectorised!(edge_tail(l, h, bias, nb, ab, z, max));
        }
        // Projection (BN folded), max over nodes, then bias and ReLU.
        scratch.proj.resize(n * self.channels, 0.0);
        {
            let zm = MatRef::from_row_major_slice(&scratch.z, n, width);
            let wt =
                MatRef::from_row_major_slice(&self.proj_folded, self.channels, width).transpose();
            let p = MatMut::from_row_major_slice_mut(&mut scratch.proj, n, self.channels);
            matmul(p, Accum::Replace, zm, wt, 1.0, self.par);
        }
        sketchgrasp_model::vectorised!(max_over_rows(&scratch.proj, &self.proj_bias_folded, out));
        Ok(())
    }

    /// Fs the literal way (the reference for [`GraphSketchEncoder::encode`]): gather
    /// `[xᵢ ‖ xⱼ − xᵢ]` per (node, neighbour), naive GEMM with Wᵀ, ReLU, max; BN as written.
    pub fn encode_reference(&self, graph: &StrokeGraph) -> Result<Vec<f32>, GraphError> {
        validate_graph(graph)?;
        let nb = graph.neighbours();
        let n = graph.num_nodes();
        let h = self.hidden;
        let mut x: Vec<Vec<f32>> = graph.nodes.iter().map(|p| p.to_vec()).collect();
        let mut concat: Vec<Vec<f32>> = vec![Vec::with_capacity(4 * h); n];
        for l in 0..4 {
            let d = x[0].len();
            let (w, b) = (&self.raw.conv_w[l], &self.raw.conv_b[l]);
            // Gather: one row per (i, j) pair.
            let mut rows: Vec<(usize, Vec<f32>)> = Vec::new();
            for i in 0..n {
                for &j in nb.of(i) {
                    let j = j as usize;
                    let mut e = x[i].clone();
                    e.extend((0..d).map(|k| x[j][k] - x[i][k]));
                    rows.push((i, e));
                }
            }
            // GEMM + ReLU + max per node.
            let mut y = vec![vec![f32::NEG_INFINITY; h]; n];
            for (i, e) in &rows {
                for c in 0..h {
                    let mut acc = b[c];
                    for k in 0..2 * d {
                        acc += w[c * 2 * d + k] * e[k];
                    }
                    y[*i][c] = y[*i][c].max(acc.max(0.0));
                }
            }
            if l > 0 {
                for i in 0..n {
                    for c in 0..h {
                        y[i][c] += x[i][c];
                    }
                }
            }
            for i in 0..n {
                concat[i].extend_from_slice(&y[i]);
            }
            x = y;
        }
        let raw = &self.raw;
        let k = 4 * h;
        let mut fs = vec![f32::NEG_INFINITY; self.channels];
        for z in &concat {
            for c in 0..self.channels {
                let mut acc = raw.proj_b[c];
                for t in 0..k {
                    acc += raw.proj_w[c * k + t] * z[t];
                }
                let bn = (acc - raw.bn_mean[c]) / (raw.bn_var[c] + BN_EPS).sqrt()
                    * raw.bn_weight[c]
                    + raw.bn_bias[c];
                fs[c] = fs[c].max(bn.max(0.0));
            }
        }
        Ok(fs)
    }
}

/// One EdgeConv layer's work after its GEMM: from `ab` (N × 2H: the node half A, the neighbour
/// half B) it writes x_l into its column block of `z` (N × 4H); `m` holds H values.
#[inline(always)]
fn edge_tail(
    l: usize,
    h: usize,
    bias: &[f32],
    neighbours: &crate::preprocess::Neighbours,
    ab: &[f32],
    z: &mut [f32],
    m: &mut [f32],
) {
    let width = 4 * h;
    let n = ab.len() / (2 * h);
    for i in 0..n {
        // Max over N(i) of the neighbour half, a whole row at a time so the loop over
        // channels is contiguous; N(i) includes i itself, so the max is never empty.
        m.fill(f32::NEG_INFINITY);
        for &j in neighbours.of(i) {
            let b = &ab[j as usize * 2 * h + h..(j as usize + 1) * 2 * h];
            for (mc, &bc) in m.iter_mut().zip(b) {
                *mc = mc.max(bc);
            }
        }
        let a = &ab[i * 2 * h..i * 2 * h + h];
        let (before, cur) = z[i * width..i * width + (l + 1) * h].split_at_mut(l * h);
        let edge = a
            .iter()
            .zip(bias)
            .zip(m.iter())
            .map(|((a, b), m)| (a + b + m).max(0.0));
        if l == 0 {
            cur.iter_mut().zip(edge).for_each(|(zc, e)| *zc = e);
        } else {
            // Residual: x_l = x_{l-1} + EdgeConv(x_{l-1}).
            let prev = &before[(l - 1) * h..];
            cur.iter_mut()
                .zip(prev)
                .zip(edge)
                .for_each(|((zc, p), e)| *zc = p + e);
        }
    }
}

/// `out = ReLU(max over the rows of proj + bias)`, proj N × C row-major.
#[inline(always)]
fn max_over_rows(proj: &[f32], bias: &[f32], out: &mut [f32]) {
    let c = out.len();
    out.copy_from_slice(&proj[..c]);
    for row in proj.chunks_exact(c).skip(1) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o = o.max(v);
        }
    }
    for (o, b) in out.iter_mut().zip(bias) {
        *o = (*o + b).max(0.0);
    }
}

/// Checks a graph before encoding: nodes, stroke ids and edges consistent, coordinates finite.
pub fn validate_graph(graph: &StrokeGraph) -> Result<(), GraphError> {
    let n = graph.num_nodes();
    if n == 0 {
        return Err(GraphError::Empty);
    }
    if graph.stroke_ids.len() != n {
        return Err(GraphError::StrokeIds {
            nodes: n,
            ids: graph.stroke_ids.len(),
        });
    }
    if let Some(node) = graph
        .nodes
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(GraphError::NonFinite { node });
    }
    if let Some((edge, e)) = graph
        .edges
        .iter()
        .enumerate()
        .find(|(_, e)| e[0] as usize >= n || e[1] as usize >= n)
    {
        return Err(GraphError::EdgeOutOfRange {
            edge,
            from: e[0],
            to: e[1],
            nodes: n,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use sketchgrasp_model::config::ModelConfig;

    fn config(hidden: usize) -> SketchEncoderConfig {
        SketchEncoderConfig {
            hidden,
            ..ModelConfig::paper().sketch
        }
    }

    /// A random graph: strokes of random lengths (dots included), points in [0, 1].
    fn random_graph(rng: &mut impl Rng, nodes: usize) -> StrokeGraph {
        let mut strokes = Vec::new();
        let mut left = nodes;
        let mut id = 0;
        while left > 0 {
            let len = rng.random_range(1..=left.min(40));
            let pts = (0..len)
                .map(|_| [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0)])
                .collect();
            strokes.push((id, pts));
            id += rng.random_range(1..3);
            left -= len;
        }
        StrokeGraph::from_strokes(&strokes)
    }

    fn assert_close(fast: &[f32], reference: &[f32], what: &str) {
        let scale = reference.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        for (c, (a, b)) in fast.iter().zip(reference).enumerate() {
            assert!(
                (a - b).abs() <= 1e-5 * scale,
                "{what}: channel {c}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn paper_layout_has_626688_parameters() {
        assert_eq!(GraphSketchEncoder::num_parameters(128, 1024), 626_688);
        let total: usize = GraphSketchEncoder::random_tensors(128, 1024, 0)
            .iter()
            .filter(|t| !t.name.contains("running_"))
            .map(|t| t.data.len())
            .sum();
        assert_eq!(total, 626_688);
    }

    #[test]
    fn fast_path_matches_the_literal_reference() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Hidden widths and node counts straddling SIMD and tile edges.
        for (hidden, channels) in [(128, 1024), (15, 17), (16, 33), (1, 1)] {
            let enc = GraphSketchEncoder::random(&config(hidden), channels, hidden as u64);
            for nodes in [1, 2, 3, 17, 64, 129] {
                let g = random_graph(&mut rng, nodes);
                let fast = enc.encode(&g).unwrap();
                let reference = enc.encode_reference(&g).unwrap();
                assert_eq!(fast.len(), channels);
                assert_close(&fast, &reference, &format!("H {hidden}, {nodes} nodes"));
            }
        }
    }

    #[test]
    fn scratch_reuse_and_threads_do_not_change_results() {
        let enc = GraphSketchEncoder::random(&config(128), 1024, 5);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let (big, small) = (random_graph(&mut rng, 200), random_graph(&mut rng, 7));
        let mut scratch = Scratch::default();
        let mut out = vec![0.0; 1024];
        enc.encode_into(&big, &mut scratch, &mut out).unwrap();
        enc.encode_into(&small, &mut scratch, &mut out).unwrap();
        assert_eq!(out, enc.encode(&small).unwrap());
        let par = enc.clone().with_parallelism(Par::rayon(2));
        assert_close(
            &par.encode(&big).unwrap(),
            &enc.encode(&big).unwrap(),
            "2 threads",
        );
    }

    /// Hand-computed: H = C = 1, conv0 picks xⱼ.x − xᵢ.x, the residual layers add nothing,
    /// proj sums the four copies, BN is the identity.
    #[test]
    fn hand_computed_edge_conv() {
        let mut t = GraphSketchEncoder::random_tensors(1, 1, 0);
        for x in &mut t {
            x.data = match x.name.as_str() {
                "sketch.conv0.lin.weight" => vec![0.0, 0.0, 1.0, 0.0],
                "sketch.proj.weight" => vec![1.0; 4],
                "sketch.bn.weight" => vec![1.0],
                "sketch.bn.running_var" => vec![1.0 - BN_EPS],
                _ => vec![0.0; x.data.len()],
            };
        }
        let mut w = Weights::from_tensors("hand", t).unwrap();
        let enc = GraphSketchEncoder::new(&config(1), 1, &mut w).unwrap();
        w.finish().unwrap();
        // One stroke at x = 0, 0.5, 1: x0 = [0.5, 0.5, 0] (max over self and stroke neighbours).
        let g = StrokeGraph::from_strokes(&[(0, vec![[0.0, 0.3], [0.5, 0.9], [1.0, 0.1]])]);
        assert_eq!(enc.encode_reference(&g).unwrap(), vec![2.0]);
        assert_eq!(enc.encode(&g).unwrap(), vec![2.0]);
        // Reversed, the first node sees nothing larger than itself: max is node 1's 0.5 → 2.0;
        // a lone dot sees only itself: 0.
        let dot = StrokeGraph::from_strokes(&[(0, vec![[0.2, 0.2]]), (1, vec![[0.9, 0.9]])]);
        assert_eq!(enc.encode(&dot).unwrap(), vec![0.0]);
        assert_eq!(enc.encode_reference(&dot).unwrap(), vec![0.0]);
    }

    #[test]
    fn features_are_deterministic_for_a_seed_and_survive_safetensors() {
        let cfg = config(128);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let g = random_graph(&mut rng, 50);
        let a = GraphSketchEncoder::random(&cfg, 1024, 42)
            .encode(&g)
            .unwrap();
        let b = GraphSketchEncoder::random(&cfg, 1024, 42)
            .encode(&g)
            .unwrap();
        let c = GraphSketchEncoder::random(&cfg, 1024, 43)
            .encode(&g)
            .unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(
            a.iter().filter(|v| **v > 0.0).count() > 100,
            "features mostly dead"
        );
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.safetensors");
        sketchgrasp_model::save_named(&path, &GraphSketchEncoder::random_tensors(128, 1024, 42))
            .unwrap();
        let mut w = Weights::load(&path).unwrap();
        let loaded = GraphSketchEncoder::new(&cfg, 1024, &mut w).unwrap();
        w.finish().unwrap();
        assert_eq!(loaded.encode(&g).unwrap(), a);
    }

    #[test]
    fn bad_weights_and_graphs_are_named() {
        let cfg = config(8);
        let load = |edit: &dyn Fn(&mut Vec<NamedTensor>)| {
            let mut t = GraphSketchEncoder::random_tensors(8, 16, 0);
            edit(&mut t);
            let mut w = Weights::from_tensors("t", t).unwrap();
            GraphSketchEncoder::new(&cfg, 16, &mut w).map(|_| ())
        };
        let err = load(&|t| t.retain(|x| x.name != "sketch.conv2.lin.bias")).unwrap_err();
        assert!(err.to_string().contains("sketch.conv2.lin.bias"), "{err}");
        // The one tensor `name` edited.
        let load_edited = |name: &str, edit: &dyn Fn(&mut NamedTensor)| {
            load(&|t| edit(t.iter_mut().find(|x| x.name == name).unwrap()))
        };
        let err = load_edited("sketch.proj.weight", &|x| x.shape = vec![32, 16]).unwrap_err();
        assert!(
            matches!(err, WeightsError::Shape { ref name, .. } if name == "sketch.proj.weight")
        );
        let err = load(&|t| t[0].data[3] = f32::NAN).unwrap_err();
        assert!(err.to_string().contains("sketch.conv0.lin.weight"), "{err}");
        let err = load_edited("sketch.bn.running_var", &|x| x.data[2] = -1.0).unwrap_err();
        assert!(err.to_string().contains("running_var"), "{err}");

        let enc = GraphSketchEncoder::random(&cfg, 16, 0);
        assert_eq!(enc.encode(&StrokeGraph::default()), Err(GraphError::Empty));
        let mut g = StrokeGraph::from_strokes(&[(0, vec![[0.0, 0.0], [1.0, 1.0]])]);
        g.edges.push([1, 7]);
        assert!(matches!(
            enc.encode(&g),
            Err(GraphError::EdgeOutOfRange { edge: 2, .. })
        ));
        g.edges.pop();
        g.nodes[1][0] = f32::INFINITY;
        assert_eq!(
            enc.encode_reference(&g),
            Err(GraphError::NonFinite { node: 1 })
        );
    }
}
