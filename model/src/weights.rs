//! Weights from safetensors files: f32, f16 and bf16 tensors, converted to f32 on load.
//!
//! [`Weights`] is a store that layers *take* tensors from by name with the shape they expect; once a
//! model is built, [`Weights::finish`] fails naming every tensor nobody took, so a renamed layer or a
//! file for another architecture never loads silently. Every failure names the tensor. BN's
//! `*.num_batches_tracked` counters (int64 in torchvision state dicts) are skipped on load.
//! [`average`] averages files of one architecture (checkpoint averaging).

use safetensors::{Dtype, SafeTensors};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    #[error("cannot read weights file {path}: {reason}")]
    Io { path: String, reason: String },
    #[error(
        "weights file {source_name} is not valid safetensors (truncated or corrupt?): {reason}"
    )]
    Format { source_name: String, reason: String },
    #[error(
        "tensor `{name}` in {source_name} has dtype {dtype}; only F32, F16 and BF16 are supported"
    )]
    Dtype {
        source_name: String,
        name: String,
        dtype: String,
    },
    #[error("tensor `{name}` is missing from {source_name}")]
    Missing { source_name: String, name: String },
    #[error("tensor `{name}` in {source_name} has shape {got:?}, expected {expected:?}")]
    Shape {
        source_name: String,
        name: String,
        expected: Vec<usize>,
        got: Vec<usize>,
    },
    #[error("{} unexpected tensor(s) in {source_name}: {}", names.len(), names.join(", "))]
    Unexpected {
        source_name: String,
        names: Vec<String>,
    },
    #[error("tensor `{name}`: {reason}")]
    Invalid { name: String, reason: String },
}

/// A named f32 tensor with its PyTorch shape.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl NamedTensor {
    pub fn new(name: impl Into<String>, shape: Vec<usize>, data: Vec<f32>) -> Self {
        Self {
            name: name.into(),
            shape,
            data,
        }
    }
}

/// A consuming store of f32 tensors by name.
#[derive(Clone, Debug)]
pub struct Weights {
    source_name: String,
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    taken: BTreeSet<String>,
}

impl Weights {
    /// Reads a safetensors file.
    pub fn load(path: &Path) -> Result<Self, WeightsError> {
        let bytes = std::fs::read(path).map_err(|e| WeightsError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// Parses safetensors bytes; `source_name` appears in errors.
    pub fn from_bytes(bytes: &[u8], source_name: &str) -> Result<Self, WeightsError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Format {
            source_name: source_name.to_string(),
            reason: e.to_string(),
        })?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.iter() {
            // torchvision state dicts carry BN's int64 step counter; inference has no use for it.
            if name.ends_with(".num_batches_tracked") {
                continue;
            }
            let raw = view.data();
            let data: Vec<f32> = match view.dtype() {
                Dtype::F32 => raw
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
                Dtype::F16 => raw
                    .chunks_exact(2)
                    .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
                    .collect(),
                Dtype::BF16 => raw
                    .chunks_exact(2)
                    .map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32())
                    .collect(),
                other => {
                    return Err(WeightsError::Dtype {
                        source_name: source_name.to_string(),
                        name: name.to_string(),
                        dtype: format!("{other:?}"),
                    })
                }
            };
            tensors.insert(name.to_string(), (view.shape().to_vec(), data));
        }
        Ok(Self {
            source_name: source_name.to_string(),
            tensors,
            taken: BTreeSet::new(),
        })
    }

    /// An in-memory store (random initialisation, tests, conversions).
    pub fn from_tensors(
        source_name: &str,
        tensors: impl IntoIterator<Item = NamedTensor>,
    ) -> Result<Self, WeightsError> {
        let mut map = BTreeMap::new();
        for t in tensors {
            if t.shape.iter().product::<usize>() != t.data.len() {
                return Err(WeightsError::Invalid {
                    name: t.name,
                    reason: format!(
                        "shape {:?} does not match {} elements",
                        t.shape,
                        t.data.len()
                    ),
                });
            }
            if map.insert(t.name.clone(), (t.shape, t.data)).is_some() {
                return Err(WeightsError::Invalid {
                    name: t.name,
                    reason: "appears twice".into(),
                });
            }
        }
        Ok(Self {
            source_name: source_name.to_string(),
            tensors: map,
            taken: BTreeSet::new(),
        })
    }

    pub fn source_name(&self) -> &str {
        &self.source_name
    }
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }
    /// All names in the store, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.tensors.get(name).map(|(s, _)| s.as_slice())
    }

    /// Takes tensor `name`, which must have exactly `shape`; marks it consumed.
    pub fn take(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>, WeightsError> {
        let Some((got, _)) = self.tensors.get(name) else {
            return Err(WeightsError::Missing {
                source_name: self.source_name.clone(),
                name: name.to_string(),
            });
        };
        if got.as_slice() != shape {
            return Err(WeightsError::Shape {
                source_name: self.source_name.clone(),
                name: name.to_string(),
                expected: shape.to_vec(),
                got: got.clone(),
            });
        }
        let (_, data) = self.tensors.remove(name).expect("present: checked above");
        // A NaN or infinite weight makes every output meaningless without failing anything.
        if let Some((i, v)) = data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(WeightsError::Invalid {
                name: name.to_string(),
                reason: format!(
                    "value {i} of {} in {} is {v} (corrupt weights, or training diverged)",
                    data.len(),
                    self.source_name
                ),
            });
        }
        self.taken.insert(name.to_string());
        Ok(data)
    }

    /// Succeeds only if every tensor was taken; otherwise names the leftovers.
    pub fn finish(self) -> Result<(), WeightsError> {
        if self.tensors.is_empty() {
            Ok(())
        } else {
            Err(WeightsError::Unexpected {
                source_name: self.source_name,
                names: self.tensors.into_keys().collect(),
            })
        }
    }
}

/// The element-wise mean of several weight files of one architecture (checkpoint averaging),
/// accumulated in f64. Every store must hold the same tensor names with the same shapes; the
/// first difference is an error naming the tensor and the file.
pub fn average(stores: &[Weights]) -> Result<Vec<NamedTensor>, WeightsError> {
    let Some(first) = stores.first() else {
        return Err(WeightsError::Invalid {
            name: "(none)".into(),
            reason: "nothing to average: no weight files given".into(),
        });
    };
    for other in &stores[1..] {
        let missing = |from: &Weights, name: &str| WeightsError::Missing {
            source_name: from.source_name.clone(),
            name: name.to_string(),
        };
        if let Some(name) = first.names().find(|n| !other.contains(n)) {
            return Err(missing(other, name));
        }
        if let Some(name) = other.names().find(|n| !first.contains(n)) {
            return Err(missing(first, name));
        }
        for (name, (shape, _)) in &first.tensors {
            let got = &other.tensors[name].0;
            if got != shape {
                return Err(WeightsError::Shape {
                    source_name: other.source_name.clone(),
                    name: name.clone(),
                    expected: shape.clone(),
                    got: got.clone(),
                });
            }
        }
    }
    let n = stores.len() as f64;
    Ok(first
        .tensors
        .iter()
        .map(|(name, (shape, _))| {
            let mut sum = vec![0f64; shape.iter().product()];
            for store in stores {
                for (acc, &v) in sum.iter_mut().zip(&store.tensors[name].1) {
                    *acc += v as f64;
                }
            }
            let data = sum.into_iter().map(|v| (v / n) as f32).collect();
            NamedTensor::new(name.clone(), shape.clone(), data)
        })
        .collect())
}

/// Writes f32 tensors `(name, shape, data)` to a safetensors file.
pub fn save_safetensors(
    path: &Path,
    tensors: &[(&str, &[usize], &[f32])],
) -> Result<(), WeightsError> {
    let bytes = safetensors_bytes(tensors)?;
    std::fs::write(path, bytes).map_err(|e| WeightsError::Io {
        path: path.display().to_string(),
        reason: e.to_string(),
    })
}

/// [`save_safetensors`] for [`NamedTensor`]s.
pub fn save_named(path: &Path, tensors: &[NamedTensor]) -> Result<(), WeightsError> {
    let refs: Vec<(&str, &[usize], &[f32])> = tensors
        .iter()
        .map(|t| (t.name.as_str(), t.shape.as_slice(), t.data.as_slice()))
        .collect();
    save_safetensors(path, &refs)
}

/// Serialises f32 tensors to safetensors bytes.
pub fn safetensors_bytes(tensors: &[(&str, &[usize], &[f32])]) -> Result<Vec<u8>, WeightsError> {
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, shape, data)| {
            if shape.iter().product::<usize>() != data.len() {
                return Err(WeightsError::Invalid {
                    name: name.to_string(),
                    reason: format!("shape {shape:?} does not match {} elements", data.len()),
                });
            }
            Ok((
                name.to_string(),
                shape.to_vec(),
                data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ))
        })
        .collect::<Result<_, _>>()?;
    let views = raw
        .iter()
        .map(|(name, shape, bytes)| {
            safetensors::tensor::TensorView::new(Dtype::F32, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| WeightsError::Invalid {
                    name: name.clone(),
                    reason: e.to_string(),
                })
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize(views, None).map_err(|e| WeightsError::Invalid {
        name: "<file>".into(),
        reason: e.to_string(),
    })
}
