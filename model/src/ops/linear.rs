//! Fully connected layer on row matrices: `Y = act(X · Wᵀ + b)` with `X` rows × in, `W` out × in
//! (PyTorch layout), optional batch norm over the outputs folded in at construction.

use super::batch_norm::fold_bias;
use super::BatchNorm;
use crate::tensor::ShapeError;
use faer::prelude::ReborrowMut;
use faer::{Accum, MatMut, MatRef, Par};

#[derive(Clone, Debug)]
pub struct Linear {
    in_features: usize,
    out_features: usize,
    /// Folded `Wᵀ`, in × out, row-major: the GEMM's right operand.
    weight_t: Vec<f32>,
    bias: Vec<f32>,
}

impl Linear {
    /// From PyTorch-layout weights `[out, in]`, optional bias `[out]` and optional BN over `out`.
    pub fn new(
        in_features: usize,
        out_features: usize,
        weight: &[f32],
        bias: Option<&[f32]>,
        bn: Option<&BatchNorm>,
    ) -> Result<Self, ShapeError> {
        if in_features == 0 || out_features == 0 {
            return Err(ShapeError::Invalid {
                op: "linear",
                why: format!("features must be positive (in {in_features}, out {out_features})"),
            });
        }
        if weight.len() != in_features * out_features {
            return Err(ShapeError::mismatch(
                "linear",
                "weight length",
                format!(
                    "{} (= {out_features}×{in_features})",
                    in_features * out_features
                ),
                weight.len(),
            ));
        }
        let (b, scale) = fold_bias("linear", bias, out_features, bn, |bn| {
            ShapeError::expect_eq("linear", "batch-norm channels", out_features, bn.channels())
        })?;
        let mut weight_t = vec![0.0; in_features * out_features];
        for o in 0..out_features {
            for i in 0..in_features {
                weight_t[i * out_features + o] = weight[o * in_features + i] * scale[o];
            }
        }
        Ok(Self {
            in_features,
            out_features,
            weight_t,
            bias: b,
        })
    }
    pub fn in_features(&self) -> usize {
        self.in_features
    }
    pub fn out_features(&self) -> usize {
        self.out_features
    }
    /// Folded `Wᵀ` (in × out) as a matrix.
    pub fn weight_t(&self) -> MatRef<'_, f32> {
        MatRef::from_row_major_slice(&self.weight_t, self.in_features, self.out_features)
    }
    pub fn bias(&self) -> &[f32] {
        &self.bias
    }

    fn check(&self, input: MatRef<'_, f32>, output: &MatMut<'_, f32>) -> Result<(), ShapeError> {
        ShapeError::expect_eq("linear", "input columns", self.in_features, input.ncols())?;
        if output.nrows() != input.nrows() || output.ncols() != self.out_features {
            return Err(ShapeError::mismatch(
                "linear",
                "output shape",
                format!("{} × {}", input.nrows(), self.out_features),
                format!("{} × {}", output.nrows(), output.ncols()),
            ));
        }
        Ok(())
    }

    /// Fast path: one faer GEMM, then bias and ReLU.
    pub fn forward(
        &self,
        input: MatRef<'_, f32>,
        mut output: MatMut<'_, f32>,
        relu: bool,
        par: Par,
    ) -> Result<(), ShapeError> {
        self.check(input, &output)?;
        faer::linalg::matmul::matmul(
            output.rb_mut(),
            Accum::Replace,
            input,
            self.weight_t(),
            1.0,
            par,
        );
        for r in 0..output.nrows() {
            for o in 0..self.out_features {
                let v = output[(r, o)] + self.bias[o];
                output[(r, o)] = if relu { v.max(0.0) } else { v };
            }
        }
        Ok(())
    }

    /// Reference: dot products in f64. Deliberately independent of the fast path (only the shape
    /// check is shared): the tests compare the two.
    pub fn forward_reference(
        &self,
        input: MatRef<'_, f32>,
        mut output: MatMut<'_, f32>,
        relu: bool,
    ) -> Result<(), ShapeError> {
        self.check(input, &output)?;
        for r in 0..input.nrows() {
            for o in 0..self.out_features {
                let mut acc = self.bias[o] as f64;
                for i in 0..self.in_features {
                    acc += input[(r, i)] as f64 * self.weight_t[i * self.out_features + o] as f64;
                }
                let v = acc as f32;
                output[(r, o)] = if relu { v.max(0.0) } else { v };
            }
        }
        Ok(())
    }
}
