//! ROI Align for training, as a sparse interpolation with an exact gradient.
//!
//! Every pooled row (one bin of one ROI) is a weighted sum of at most `4·sampling²` cells of the
//! feature map, so the pooling is a sparse matrix times the features. [`RoiTaps::pool`] runs it as
//! a candle custom op: a gather forward and the transposed scatter backward. The dense matrix of
//! [`crate::boxes::roi_align_matrix`] is the naive reference it is tested against; a dense matmul
//! cost 75× the arithmetic and most of a training step's ROI time.

use crate::boxes::{bilinear_taps, roi_samples, BoxF, RoiAlign};
use crate::error::Result;
use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use std::sync::Arc;

/// The sparse interpolation of a set of ROIs on an `fh × fw` map: row `(r·P + py)·P + px` has
/// `per_row` taps `(cell, weight)`; unused taps have weight 0.
#[derive(Debug)]
pub struct RoiTaps {
    rows: usize,
    cells: usize,
    per_row: usize,
    cell: Vec<u32>,
    weight: Vec<f32>,
}

impl RoiTaps {
    /// torchvision's ROI Align (`aligned = true`), as [`crate::boxes::roi_align_matrix`].
    pub fn new(rois: &[BoxF], align: RoiAlign) -> Self {
        let RoiAlign {
            fh, fw, sampling, ..
        } = align;
        let per_row = 4 * sampling * sampling;
        let rows = rois.len() * align.pool * align.pool;
        let mut cell = vec![0u32; rows * per_row];
        let mut weight = vec![0.0f32; rows * per_row];
        let inv = 1.0 / (sampling * sampling) as f32;
        roi_samples(rois, align, |row, s, y, x| {
            if let Some(taps) = bilinear_taps(fh, fw, y, x) {
                let o = row * per_row + 4 * s;
                for (t, (c, w)) in taps.into_iter().enumerate() {
                    cell[o + t] = c as u32;
                    weight[o + t] = inv * w;
                }
            }
        });
        Self {
            rows,
            cells: fh * fw,
            per_row,
            cell,
            weight,
        }
    }

    /// Pooled features `[rows, R]` from `feats` `[fh·fw, R]`, with the gradient to `feats`.
    pub fn pool(self: &Arc<Self>, feats: &Tensor) -> Result<Tensor> {
        Ok(feats
            .contiguous()?
            .apply_op1(TapsOp(self.clone(), Direction::Gather))?)
    }

    /// The non-zero taps `(cell, weight)` of one pooled row.
    fn taps(&self, row: usize) -> impl Iterator<Item = (usize, f32)> + '_ {
        let o = row * self.per_row;
        self.cell[o..o + self.per_row]
            .iter()
            .zip(&self.weight[o..o + self.per_row])
            .filter(|(_, &w)| w != 0.0)
            .map(|(&c, &w)| (c as usize, w))
    }

    /// `out[row] = Σ w · src[cell]` over each row's taps (`src` has `r` columns).
    fn gather(&self, src: &[f32], r: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; self.rows * r];
        for (row, dst) in out.chunks_exact_mut(r).enumerate() {
            for (c, w) in self.taps(row) {
                let s = &src[c * r..][..r];
                dst.iter_mut().zip(s).for_each(|(d, v)| *d += w * v);
            }
        }
        out
    }

    /// The transpose of [`Self::gather`]: `out[cell] += w · grad[row]`.
    fn scatter(&self, grad: &[f32], r: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; self.cells * r];
        for (row, g) in grad.chunks_exact(r).enumerate() {
            for (c, w) in self.taps(row) {
                let d = &mut out[c * r..][..r];
                d.iter_mut().zip(g).for_each(|(d, v)| *d += w * v);
            }
        }
        out
    }
}

/// The contiguous f32 data of a 2-D tensor argument and its column count.
fn matrix<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    rows: usize,
) -> candle_core::Result<(&'a [f32], usize)> {
    let data = match storage {
        CpuStorage::F32(d) => d,
        _ => candle_core::bail!("roi align: f32 features expected"),
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg("roi align: contiguous features expected".into()))?;
    match layout.dims() {
        [n, r] if *n == rows && *r > 0 => Ok((&data[start..end], *r)),
        d => candle_core::bail!("roi align: a [{rows}, R] matrix expected, got {d:?}"),
    }
}

/// Which way a [`TapsOp`] runs the taps.
#[derive(Clone, Copy)]
enum Direction {
    /// [`RoiTaps::gather`]: pooled rows from feature cells.
    Gather,
    /// [`RoiTaps::scatter`], the transpose: feature cells from pooled rows.
    Scatter,
}

/// The taps as a candle op. The gradient of either direction is the other, run untracked.
struct TapsOp(Arc<RoiTaps>, Direction);

impl CustomOp1 for TapsOp {
    fn name(&self) -> &'static str {
        match self.1 {
            Direction::Gather => "roi-align-gather",
            Direction::Scatter => "roi-align-scatter",
        }
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let taps = &self.0;
        let (from, to) = match self.1 {
            Direction::Gather => (taps.cells, taps.rows),
            Direction::Scatter => (taps.rows, taps.cells),
        };
        let (src, r) = matrix(s, l, from)?;
        let out = match self.1 {
            Direction::Gather => taps.gather(src, r),
            Direction::Scatter => taps.scatter(src, r),
        };
        Ok((CpuStorage::F32(out), Shape::from((to, r))))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let back = match self.1 {
            Direction::Gather => Direction::Scatter,
            Direction::Scatter => Direction::Gather,
        };
        Ok(Some(
            grad.contiguous()?
                .apply_op1_no_bwd(&TapsOp(self.0.clone(), back))?,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boxes::roi_align_matrix;
    use candle_core::{Device, Var};

    fn rois() -> Vec<BoxF> {
        vec![
            [16.0, 16.0, 80.0, 64.0],
            [-12.0, 3.5, 20.0, 9.0],      // crosses the left border
            [100.0, 70.0, 131.0, 95.5],   // crosses the bottom-right corner
            [40.2, 20.7, 41.0, 21.1],     // smaller than a cell
            [300.0, 300.0, 310.0, 320.0], // outside: all weights zero
        ]
    }

    #[test]
    fn sparse_pooling_and_its_gradient_match_the_dense_matrix() {
        let dev = Device::Cpu;
        let (fh, fw, r, pool, sampling) = (6, 8, 5, 3, 2);
        let rois = rois();
        let rows = rois.len() * pool * pool;
        let align = RoiAlign {
            fh,
            fw,
            spatial_scale: 1.0 / 16.0,
            pool,
            sampling,
        };
        let dense =
            Tensor::from_vec(roi_align_matrix(&rois, align), (rows, fh * fw), &dev).unwrap();
        let feats =
            Var::from_tensor(&Tensor::randn(0f32, 1.0, (fh * fw, r), &dev).unwrap()).unwrap();
        let upstream = Tensor::randn(0f32, 1.0, (rows, r), &dev).unwrap();
        let taps = Arc::new(RoiTaps::new(&rois, align));

        let sparse = taps.pool(feats.as_tensor()).unwrap();
        let reference = dense.matmul(feats.as_tensor()).unwrap();
        let diff = (&sparse - &reference)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(diff.to_scalar::<f32>().unwrap() < 1e-5);

        let g_sparse = (&sparse * &upstream)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g_dense = (&reference * &upstream)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let (a, b) = (g_sparse.get(&feats).unwrap(), g_dense.get(&feats).unwrap());
        let diff = (a - b).unwrap().abs().unwrap().max_all().unwrap();
        assert!(diff.to_scalar::<f32>().unwrap() < 1e-5);
        // The outside ROI pools to zeros; the gradient is not all zeros.
        let outside = sparse.narrow(0, 4 * pool * pool, pool * pool).unwrap();
        assert_eq!(
            outside
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap(),
            0.0
        );
        assert!(
            a.abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                > 0.0
        );
    }

    #[test]
    fn a_wrong_feature_shape_is_an_error() {
        let dev = Device::Cpu;
        let align = RoiAlign {
            fh: 6,
            fw: 8,
            spatial_scale: 1.0 / 16.0,
            pool: 2,
            sampling: 2,
        };
        let taps = Arc::new(RoiTaps::new(&rois(), align));
        let wrong = Tensor::zeros((47, 3), candle_core::DType::F32, &dev).unwrap();
        let err = taps.pool(&wrong).unwrap_err().to_string();
        assert!(err.contains("[48, R]"), "{err}");
    }
}
