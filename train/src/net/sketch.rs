//! The sketch encoders behind [`Network::sketch`], per `sketch.kind`: the EdgeConv GCN over the
//! stroke graph (`sketch.*`), or the paper's image variant (`sketch_cnn.*`): the graph rasterised
//! exactly as the runtime's `ImageSketchEncoder` does, through the sketch trunk (the same
//! [`TrunkNet`] code as the main trunk), global mean pool, then the `sketch_cnn.proj` linear layer
//! without activation.

use super::params::Builder;
use super::trunk::TrunkNet;
use super::Network;
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use candle_core::{Tensor, Var};
use sketchgrasp_model::config::{ModelConfig, SketchEncoderKind};
use sketchgrasp_sketch::{raster, ImageSketchEncoder};
use std::collections::BTreeMap;

/// Name prefix of the image variant's tensors (the runtime's `Trunk::new(.., "sketch_cnn.")`).
const SKETCH_CNN: &str = "sketch_cnn.";
/// Name prefix of the GCN's tensors.
const GCN: &str = "sketch.";

/// The configured sketch encoder's layout.
pub(super) enum SketchNet {
    Graph,
    Image { trunk: TrunkNet, raster_size: usize },
}

impl SketchNet {
    /// Creates the encoder's parameters for `config.sketch` (validated by the caller).
    pub(super) fn build(b: &mut Builder, config: &ModelConfig) -> Result<Self> {
        let c = config.feature_channels();
        match config.sketch.kind {
            SketchEncoderKind::Graph => {
                let h = config.sketch.hidden;
                b.linear("sketch.conv0.lin", h, 4, (2.0 / 4.0f32).sqrt())?;
                for l in 1..=3 {
                    // Residual branches start small so the stacked GCN begins near the identity.
                    b.linear(
                        &format!("sketch.conv{l}.lin"),
                        h,
                        2 * h,
                        (1.0 / (2 * h) as f32).sqrt(),
                    )?;
                }
                b.linear("sketch.proj", c, 4 * h, (2.0 / (4 * h) as f32).sqrt())?;
                b.bn("sketch.bn", c, 1.0)?;
                Ok(Self::Graph)
            }
            SketchEncoderKind::Image => {
                // The runtime's own check (raster trunk present, raster side a multiple of 16 and
                // at least 32), so a model trained here always loads there.
                let raster_trunk = ImageSketchEncoder::check_config(&config.sketch)
                    .map_err(|e| TrainError::Unsupported(e.to_string()))?;
                let trunk = TrunkNet::build(b, SKETCH_CNN, raster_trunk)?;
                let ct = raster_trunk.out_channels();
                b.linear(
                    &format!("{SKETCH_CNN}proj"),
                    c,
                    ct,
                    (1.0 / ct as f32).sqrt(),
                )?;
                Ok(Self::Image {
                    trunk,
                    raster_size: config.sketch.raster_size,
                })
            }
        }
    }

    fn prefix(&self) -> &'static str {
        match self {
            Self::Graph => GCN,
            Self::Image { .. } => SKETCH_CNN,
        }
    }
}

impl Network {
    /// Fs `[B, C]` for a batch of sketch graphs, by the configured encoder. In training mode
    /// BatchNorm takes its statistics over the batch (the GCN: over the nodes of all graphs; the
    /// image variant: over all rasters' pixels); in evaluation the sketch trunk uses the
    /// statistics its `batch_norm` setting names, as the runtime does.
    pub fn sketch(&self, graphs: &[&SketchGraph], train: bool) -> Result<Tensor> {
        if graphs.is_empty() {
            return Err(TrainError::BadSample(
                "the sketch encoder got an empty batch".into(),
            ));
        }
        match &self.sketch_net {
            SketchNet::Graph => self.gcn(graphs, train),
            SketchNet::Image { trunk, raster_size } => {
                let x = self.rasters(graphs, *raster_size)?;
                let f = self.run_trunk(trunk, &x, train)?;
                let pooled = f.mean(3)?.mean(2)?;
                self.linear(&pooled, &format!("{SKETCH_CNN}proj"))
            }
        }
    }

    /// The sketch encoder's trainable parameters (`sketch.*` for the GCN, `sketch_cnn.*` for the
    /// image variant): what sketch pretraining and distillation update.
    pub fn sketch_vars(&self) -> BTreeMap<String, Var> {
        let prefix = self.sketch_net.prefix();
        self.params
            .vars
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect()
    }

    /// The image variant's input: each graph rasterised as the runtime does (line width
    /// `size / 112`, black ink on white, ImageNet-normalised), `[B, 3, size, size]`.
    fn rasters(&self, graphs: &[&SketchGraph], size: usize) -> Result<Tensor> {
        let width = ImageSketchEncoder::line_width(size);
        let mut chw: Vec<f32> = Vec::with_capacity(graphs.len() * 3 * size * size);
        for g in graphs {
            g.validate()?;
            let coverage = raster::rasterize(&g.to_stroke_graph(), size, width);
            let hwc = ImageSketchEncoder::input_from_raster(&coverage);
            for c in 0..3 {
                chw.extend(hwc.iter().skip(c).step_by(3));
            }
        }
        Ok(Tensor::from_vec(
            chw,
            (graphs.len(), 3, size, size),
            &self.device,
        )?)
    }

    /// The GCN over a batch of sketch graphs → Fs `[B, C]`, BatchNorm statistics (train mode)
    /// over the nodes of all graphs in the batch.
    fn gcn(&self, graphs: &[&SketchGraph], train: bool) -> Result<Tensor> {
        let mut xs = Vec::new();
        let mut idx_i = Vec::new();
        let mut idx_j = Vec::new();
        let mut mask = Vec::new();
        let mut offsets = Vec::new();
        let degree = graphs
            .iter()
            .flat_map(|g| g.neighbours.iter().map(|n| n.len() + 1))
            .max()
            .unwrap_or(1);
        let mut base = 0u32;
        for g in graphs {
            g.validate()?;
            offsets.push((base as usize, g.nodes.len()));
            for (i, p) in g.nodes.iter().enumerate() {
                xs.extend_from_slice(p);
                // N(i) = neighbours ∪ {i}, each once: candle's max sends the gradient to every
                // tied entry, so a repeated neighbour would count twice. Padding slots are masked
                // to 0, which never beats a real entry (ReLU outputs are ≥ 0).
                let mut list: Vec<u32> = vec![i as u32];
                for &j in &g.neighbours[i] {
                    if !list.contains(&(j as u32)) {
                        list.push(j as u32);
                    }
                }
                for slot in 0..degree {
                    idx_i.push(base + i as u32);
                    idx_j.push(base + list.get(slot).copied().unwrap_or(i as u32));
                    mask.push(if slot < list.len() { 1.0f32 } else { 0.0 });
                }
            }
            base += g.nodes.len() as u32;
        }
        let n = base as usize;
        let dev = &self.device;
        let x = Tensor::from_vec(xs, (n, 2), dev)?;
        let ii = Tensor::from_vec(idx_i, n * degree, dev)?;
        let jj = Tensor::from_vec(idx_j, n * degree, dev)?;
        let mask = Tensor::from_vec(mask, (n * degree, 1), dev)?;
        let edge_conv = |x: &Tensor, name: &str| -> Result<Tensor> {
            let xi = x.index_select(&ii, 0)?;
            let xj = x.index_select(&jj, 0)?;
            let e = Tensor::cat(&[&xi, &(xj - &xi)?], 1)?;
            let y = self.linear(&e, name)?.relu()?.broadcast_mul(&mask)?;
            let hdim = y.dim(1)?;
            Ok(y.reshape((n, degree, hdim))?.max(1)?)
        };
        let x0 = edge_conv(&x, "sketch.conv0.lin")?;
        let x1 = (&x0 + edge_conv(&x0, "sketch.conv1.lin")?)?;
        let x2 = (&x1 + edge_conv(&x1, "sketch.conv2.lin")?)?;
        let x3 = (&x2 + edge_conv(&x2, "sketch.conv3.lin")?)?;
        let cat = Tensor::cat(&[&x0, &x1, &x2, &x3], 1)?;
        let y = self.linear(&cat, "sketch.proj")?;
        let y = self.bn(&y, "sketch.bn", train)?.relu()?;
        let pooled: Vec<Tensor> = offsets
            .iter()
            .map(|&(o, len)| y.narrow(0, o, len)?.max_keepdim(0))
            .collect::<candle_core::Result<_>>()?;
        Ok(Tensor::cat(&pooled, 0)?)
    }
}
