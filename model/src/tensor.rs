//! NHWC f32 tensors: an owned [`Tensor`] and borrowed views over any `&[f32]` / `&mut [f32]` (a loaned
//! shared-memory sample, a slice of a bigger buffer), readable as faer matrices without copying.
//!
//! Layout contract: element `(n, y, x, c)` sits at `((n·H + y)·W + x)·C + c`. As a matrix the tensor is
//! `(N·H·W) × C`, row-major and contiguous (row stride `C`, column stride 1), so a 1×1 convolution is one
//! GEMM `X · Wᵀ`.

use faer::{MatMut, MatRef};

/// A shape in NHWC order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Nhwc {
    pub n: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
}

impl Nhwc {
    pub const fn new(n: usize, h: usize, w: usize, c: usize) -> Self {
        Self { n, h, w, c }
    }
    /// Number of elements.
    pub const fn len(&self) -> usize {
        self.n * self.h * self.w * self.c
    }
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Matrix rows `N·H·W` (one per pixel).
    pub const fn rows(&self) -> usize {
        self.n * self.h * self.w
    }
    /// Offset of element `(n, y, x, c)`.
    #[inline]
    pub const fn index(&self, n: usize, y: usize, x: usize, c: usize) -> usize {
        ((n * self.h + y) * self.w + x) * self.c + c
    }
}

impl std::fmt::Display for Nhwc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "[{}, {}, {}, {}] (NHWC)", self.n, self.h, self.w, self.c)
    }
}

/// A tensor or op argument with the wrong shape.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShapeError {
    #[error("a {shape} tensor needs {} elements, the buffer has {len}", shape.len())]
    BufferLength { shape: Nhwc, len: usize },
    #[error("{op}: {what} is {got}, expected {expected}")]
    Mismatch {
        op: &'static str,
        what: &'static str,
        expected: String,
        got: String,
    },
    #[error("{op}: {why}")]
    Invalid { op: &'static str, why: String },
}

impl ShapeError {
    pub(crate) fn mismatch(
        op: &'static str,
        what: &'static str,
        expected: impl std::fmt::Display,
        got: impl std::fmt::Display,
    ) -> Self {
        Self::Mismatch {
            op,
            what,
            expected: expected.to_string(),
            got: got.to_string(),
        }
    }

    /// `Ok` when `got == expected`, else [`ShapeError::mismatch`] with both.
    pub(crate) fn expect_eq<T: PartialEq + std::fmt::Display>(
        op: &'static str,
        what: &'static str,
        expected: T,
        got: T,
    ) -> Result<(), Self> {
        if got != expected {
            return Err(Self::mismatch(op, what, expected, got));
        }
        Ok(())
    }
}

/// An owned NHWC f32 tensor.
/// `Err(BufferLength)` unless a buffer of `len` floats holds exactly `shape`.
fn check_buffer_len(shape: Nhwc, len: usize) -> Result<(), ShapeError> {
    if len != shape.len() {
        return Err(ShapeError::BufferLength { shape, len });
    }
    Ok(())
}

#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    shape: Nhwc,
    data: Vec<f32>,
}

impl Tensor {
    pub fn zeros(shape: Nhwc) -> Self {
        Self {
            shape,
            data: vec![0.0; shape.len()],
        }
    }
    pub fn from_vec(shape: Nhwc, data: Vec<f32>) -> Result<Self, ShapeError> {
        check_buffer_len(shape, data.len())?;
        Ok(Self { shape, data })
    }
    pub fn shape(&self) -> Nhwc {
        self.shape
    }
    pub fn data(&self) -> &[f32] {
        &self.data
    }
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }
    pub fn into_vec(self) -> Vec<f32> {
        self.data
    }
    pub fn view(&self) -> TensorView<'_> {
        TensorView {
            shape: self.shape,
            data: &self.data,
        }
    }
    pub fn view_mut(&mut self) -> TensorViewMut<'_> {
        TensorViewMut {
            shape: self.shape,
            data: &mut self.data,
        }
    }
    pub fn as_mat(&self) -> MatRef<'_, f32> {
        self.view().as_mat()
    }
    pub fn as_mat_mut(&mut self) -> MatMut<'_, f32> {
        MatMut::from_row_major_slice_mut(&mut self.data, self.shape.rows(), self.shape.c)
    }
}

/// A borrowed, shape-checked NHWC view.
#[derive(Clone, Copy, Debug)]
pub struct TensorView<'a> {
    shape: Nhwc,
    data: &'a [f32],
}

impl<'a> TensorView<'a> {
    /// Fails unless `data.len()` is exactly `shape.len()`.
    pub fn new(data: &'a [f32], shape: Nhwc) -> Result<Self, ShapeError> {
        check_buffer_len(shape, data.len())?;
        Ok(Self { shape, data })
    }
    pub fn shape(&self) -> Nhwc {
        self.shape
    }
    pub fn data(&self) -> &'a [f32] {
        self.data
    }
    /// `(N·H·W) × C`, row-major, contiguous; no copy.
    pub fn as_mat(&self) -> MatRef<'a, f32> {
        MatRef::from_row_major_slice(self.data, self.shape.rows(), self.shape.c)
    }
    #[inline]
    pub fn at(&self, n: usize, y: usize, x: usize, c: usize) -> f32 {
        self.data[self.shape.index(n, y, x, c)]
    }
    pub fn to_tensor(&self) -> Tensor {
        Tensor {
            shape: self.shape,
            data: self.data.to_vec(),
        }
    }
}

/// A mutable borrowed, shape-checked NHWC view (e.g. over a loaned shared-memory sample).
#[derive(Debug)]
pub struct TensorViewMut<'a> {
    shape: Nhwc,
    data: &'a mut [f32],
}

impl<'a> TensorViewMut<'a> {
    /// Fails unless `data.len()` is exactly `shape.len()`.
    pub fn new(data: &'a mut [f32], shape: Nhwc) -> Result<Self, ShapeError> {
        check_buffer_len(shape, data.len())?;
        Ok(Self { shape, data })
    }
    pub fn shape(&self) -> Nhwc {
        self.shape
    }
    pub fn data(&self) -> &[f32] {
        self.data
    }
    pub fn data_mut(&mut self) -> &mut [f32] {
        self.data
    }
    pub fn into_data(self) -> &'a mut [f32] {
        self.data
    }
    /// A shorter-lived mutable reborrow.
    pub fn rb_mut(&mut self) -> TensorViewMut<'_> {
        TensorViewMut {
            shape: self.shape,
            data: self.data,
        }
    }
    pub fn as_view(&self) -> TensorView<'_> {
        TensorView {
            shape: self.shape,
            data: self.data,
        }
    }
    pub fn as_mat(&self) -> MatRef<'_, f32> {
        self.as_view().as_mat()
    }
    /// `(N·H·W) × C`, row-major, contiguous; no copy.
    pub fn as_mat_mut(&mut self) -> MatMut<'_, f32> {
        MatMut::from_row_major_slice_mut(self.data, self.shape.rows(), self.shape.c)
    }
}

/// ImageNet channel means and standard deviations (RGB, on [0, 1]) used by torchvision.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Writes `(rgb/255 − mean)/std` per channel into `out` (1×H×W×3) from interleaved RGB8 (`H·W·3`
/// bytes, row-major), the trunk's input convention.
pub fn normalize_imagenet_rgb8_into(
    rgb: &[u8],
    mut out: TensorViewMut<'_>,
) -> Result<(), ShapeError> {
    let s = out.shape();
    if s.c != 3 || s.n != 1 {
        return Err(ShapeError::mismatch(
            "normalize_imagenet_rgb8",
            "output shape",
            "[1, H, W, 3]",
            s,
        ));
    }
    ShapeError::expect_eq(
        "normalize_imagenet_rgb8",
        "RGB8 byte count",
        s.len(),
        rgb.len(),
    )?;
    let scale = [0, 1, 2].map(|c| 1.0 / (255.0 * IMAGENET_STD[c]));
    let shift = [0, 1, 2].map(|c| -IMAGENET_MEAN[c] / IMAGENET_STD[c]);
    for (dst, src) in out.data_mut().chunks_exact_mut(3).zip(rgb.chunks_exact(3)) {
        for c in 0..3 {
            dst[c] = src[c] as f32 * scale[c] + shift[c];
        }
    }
    Ok(())
}

/// [`normalize_imagenet_rgb8_into`] into a new 1×H×W×3 tensor.
pub fn normalize_imagenet_rgb8(
    rgb: &[u8],
    height: usize,
    width: usize,
) -> Result<Tensor, ShapeError> {
    let mut t = Tensor::zeros(Nhwc::new(1, height, width, 3));
    normalize_imagenet_rgb8_into(rgb, t.view_mut())?;
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_check_length_and_map_to_matrices() {
        let data: Vec<f32> = (0..24).map(|i| i as f32).collect();
        let shape = Nhwc::new(1, 2, 3, 4);
        assert!(TensorView::new(&data[..23], shape).is_err());
        let v = TensorView::new(&data, shape).unwrap();
        let m = v.as_mat();
        assert_eq!((m.nrows(), m.ncols()), (6, 4));
        // Pixel (y=1, x=2) is row 5; channel 3 is its last element.
        assert_eq!(m[(5, 3)], 23.0);
        assert_eq!(v.at(0, 1, 2, 3), 23.0);
        assert_eq!(m.row_stride(), 4);
        assert_eq!(m.col_stride(), 1);
        // No copy: the matrix points into the slice.
        assert_eq!(m.as_ptr(), data.as_ptr());
    }

    #[test]
    fn mutable_view_writes_through() {
        let mut data = vec![0.0f32; 12];
        let mut v = TensorViewMut::new(&mut data, Nhwc::new(1, 1, 3, 4)).unwrap();
        v.as_mat_mut()[(2, 1)] = 7.0;
        assert_eq!(data[9], 7.0);
    }

    #[test]
    fn imagenet_normalisation_matches_formula() {
        let rgb = [0u8, 128, 255, 10, 20, 30];
        let t = normalize_imagenet_rgb8(&rgb, 1, 2).unwrap();
        for (i, &b) in rgb.iter().enumerate() {
            let c = i % 3;
            let want = (b as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            assert!((t.data()[i] - want).abs() < 1e-5);
        }
        assert!(normalize_imagenet_rgb8(&rgb, 2, 2).is_err());
    }
}
