//! The training-only auxiliary head: per-cell category segmentation of Fc, with balanced weights.

use crate::data::Sample;
use crate::error::Result;
use candle_core::{DType, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

/// An auxiliary head for training only (never exported): per Fc cell, the category of the object
/// seen at the cell's centre pixel, or background. It makes the trunk tell categories apart in
/// the image, the half of sketch grounding the detection losses teach slowly from scratch.
pub struct AuxSeg {
    pub vars: BTreeMap<String, Var>,
}

impl AuxSeg {
    pub const CLASSES: usize = 1 + sketchgrasp_world::Category::ALL.len();

    pub fn new(channels: usize, seed: u64, dev: &candle_core::Device) -> Result<Self> {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA5E6);
        let std = (1.0 / channels as f64).sqrt() as f32;
        let w: Vec<f32> = (0..Self::CLASSES * channels)
            .map(|_| std * (2.0 * rng.random::<f32>() - 1.0))
            .collect();
        let mut vars = BTreeMap::new();
        vars.insert(
            "aux_seg.weight".to_string(),
            Var::from_tensor(&Tensor::from_vec(w, (Self::CLASSES, channels), dev)?)?,
        );
        vars.insert(
            "aux_seg.bias".to_string(),
            Var::from_tensor(&Tensor::zeros(Self::CLASSES, DType::F32, dev)?)?,
        );
        Ok(Self { vars })
    }

    /// Cross-entropy over the cells of `fc` (1 × C × fh × fw); `None` without labels.
    pub(super) fn loss(
        &self,
        fc: &Tensor,
        sample: &Sample,
        stride: usize,
    ) -> Result<Option<Tensor>> {
        if sample.labels.len() != sample.width * sample.height {
            return Ok(None);
        }
        let (_, c, fh, fw) = fc.dims4()?;
        let mut targets = Vec::with_capacity(fh * fw);
        for iy in 0..fh {
            for ix in 0..fw {
                let y = (iy * stride + stride / 2).min(sample.height - 1);
                let x = (ix * stride + stride / 2).min(sample.width - 1);
                targets.push(sample.labels[y * sample.width + x] as u32);
            }
        }
        let cells = fc.reshape((c, fh * fw))?.t()?;
        let w = self.vars["aux_seg.weight"].as_tensor();
        let b = self.vars["aux_seg.bias"].as_tensor();
        let logits = cells.matmul(&w.t()?)?.broadcast_add(b)?;
        let cell_weights = Tensor::from_vec(balanced_cell_weights(&targets), fh * fw, fc.device())?;
        let targets = Tensor::from_vec(targets, fh * fw, fc.device())?;
        // Per-cell cross-entropy, −log softmax at the target.
        let nll = candle_nn::ops::log_softmax(&logits, 1)?
            .gather(&targets.unsqueeze(1)?, 1)?
            .squeeze(1)?
            .neg()?;
        Ok(Some((nll * cell_weights)?.sum_all()?))
    }
}

/// Weights of the auxiliary loss's cells: object cells and table cells each get half the weight
/// (all of it when one kind is missing), spread evenly within the kind. Objects cover a few per
/// cent of a scene, so a plain mean would teach mostly "table or not", not which category.
pub fn balanced_cell_weights(targets: &[u32]) -> Vec<f32> {
    let objects = targets.iter().filter(|&&t| t != 0).count();
    let table = targets.len() - objects;
    let share = if objects == 0 || table == 0 { 1.0 } else { 0.5 };
    targets
        .iter()
        .map(|&t| share / if t == 0 { table } else { objects } as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn balanced_weights_give_objects_and_table_half_each() {
        let w = balanced_cell_weights(&[0, 0, 0, 0, 0, 0, 3, 5]);
        assert!(w[..6].iter().all(|&x| (x - 0.5 / 6.0).abs() < 1e-7));
        assert!(w[6..].iter().all(|&x| (x - 0.25).abs() < 1e-7));
        let table_only = balanced_cell_weights(&[0; 4]);
        assert!(table_only.iter().all(|&x| (x - 0.25).abs() < 1e-7));
        let objects_only = balanced_cell_weights(&[2, 7]);
        assert!(objects_only.iter().all(|&x| (x - 0.5).abs() < 1e-7));
    }

    /// A 40 × 30 scene with a cup (label 3) in a box and a knife (label 4) at the right edge.
    /// The weighted loss against a naive per-cell log-softmax, on a 2 × 3 map with two object cells.
    #[test]
    fn aux_loss_matches_a_naive_weighted_cross_entropy() -> Result<()> {
        let dev = candle_core::Device::Cpu;
        let (c, fh, fw, stride) = (4usize, 2usize, 3usize, 2usize);
        let aux = AuxSeg::new(c, 7, &dev)?;
        let fc_vals: Vec<f32> = (0..c * fh * fw)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) / 3.0)
            .collect();
        let fc = Tensor::from_vec(fc_vals.clone(), (1, c, fh, fw), &dev)?;
        let (width, height) = (fw * stride, fh * stride);
        let mut labels = vec![0u8; width * height];
        labels[stride / 2 * width + stride / 2] = 4; // cell (0, 0)
        labels[(stride + stride / 2) * width + 2 * stride + stride / 2] = 8; // cell (1, 2)
        let sample = Sample {
            width,
            height,
            rgb: vec![0.0; width * height * 3],
            queries: Vec::new(),
            labels,
        };
        let got = aux
            .loss(&fc, &sample, stride)?
            .expect("labels given")
            .to_scalar::<f32>()?;
        let w = aux.vars["aux_seg.weight"].as_tensor().to_vec2::<f32>()?;
        let b = aux.vars["aux_seg.bias"].as_tensor().to_vec1::<f32>()?;
        let targets = [4usize, 0, 0, 0, 0, 8];
        let mut want = 0.0f64;
        for (cell, &t) in targets.iter().enumerate() {
            let logits: Vec<f64> = (0..AuxSeg::CLASSES)
                .map(|k| {
                    b[k] as f64
                        + (0..c)
                            .map(|ch| w[k][ch] as f64 * fc_vals[ch * fh * fw + cell] as f64)
                            .sum::<f64>()
                })
                .collect();
            let lse = logits.iter().map(|l| l.exp()).sum::<f64>().ln();
            let weight = if t == 0 { 0.5 / 4.0 } else { 0.5 / 2.0 };
            want += weight * (lse - logits[t]);
        }
        assert!(
            (got as f64 - want).abs() < 1e-5 * want.abs().max(1.0),
            "{got} vs {want}"
        );
        Ok(())
    }
}
