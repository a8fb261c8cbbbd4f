//! The pretraining stages that run before the detection loss: the sketch encoder as a category
//! classifier of sketches (`--pretrain-sketch`, optionally with a cosine margin) and the trunk
//! as a category classifier of object crops (`--pretrain-trunk`), each with a throw-away linear
//! classifier.

use crate::data::{DataSource, Sample};
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use crate::net::Network;
use crate::trainer::{Sgd, TrainConfig};
use candle_core::{DType, Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

/// The scale of the cosine-margin logits (CosFace's `s`).
pub const COSINE_SCALE: f32 = 16.0;

/// CosFace logits `[B, K]`: `COSINE_SCALE · cos(features_i, w_k)`, and the same less
/// `COSINE_SCALE · margin` at each row's label (the one the loss sees).
pub fn cosine_margin_logits(
    features: &Tensor,
    w: &Tensor,
    labels: &[u32],
    margin: f32,
) -> Result<(Tensor, Tensor)> {
    let unit = |x: &Tensor| -> Result<Tensor> {
        let norm = (x.sqr()?.sum_keepdim(1)? + 1e-12)?.sqrt()?;
        Ok(x.broadcast_div(&norm)?)
    };
    let cos = (unit(features)?.matmul(&unit(w)?.t()?)? * COSINE_SCALE as f64)?;
    let k = w.dim(0)?;
    let mut offset = vec![0.0f32; labels.len() * k];
    for (i, &l) in labels.iter().enumerate() {
        offset[i * k + l as usize] = COSINE_SCALE * margin;
    }
    let offset = Tensor::from_vec(offset, (labels.len(), k), features.device())?;
    Ok(((&cos - offset)?, cos))
}

/// One step of a pretraining stage: a linear classifier `(w, b)` on `features` (`[B, C]`),
/// cross-entropy against `labels`, an SGD step at `lr` on `vars`. Returns (loss, batch accuracy);
/// a non-finite loss is a divergence, named by `what`.
fn classifier_step(
    features: &Tensor,
    (w, b): (&Var, &Var),
    labels: &[u32],
    margin: f32,
    (sgd, vars, cfg, lr): (&mut Sgd, &BTreeMap<String, Var>, &TrainConfig, f64),
    what: impl Fn() -> String,
) -> Result<(f32, f32)> {
    // The loss sees `train`; the batch accuracy is read from `logits`.
    let (train, logits) = if margin > 0.0 {
        cosine_margin_logits(features, w.as_tensor(), labels, margin)?
    } else {
        let l = features
            .matmul(&w.as_tensor().t()?)?
            .broadcast_add(b.as_tensor())?;
        (l.clone(), l)
    };
    let target = Tensor::from_vec(labels.to_vec(), labels.len(), features.device())?;
    let loss = candle_nn::loss::cross_entropy(&train, &target)?;
    let pred: Vec<u32> = logits.argmax(1)?.to_vec1()?;
    let correct = pred.iter().zip(labels).filter(|(p, l)| p == l).count();
    let accuracy = correct as f32 / labels.len().max(1) as f32;
    let value = loss.to_scalar::<f32>()?;
    if !value.is_finite() {
        return Err(TrainError::Diverged {
            iteration: 0,
            loss: value,
            parts: what(),
            last_good: 0,
            dir: String::new(),
        });
    }
    let grads = loss.backward()?;
    sgd.step(vars, &grads, cfg, lr)?;
    Ok((value, accuracy))
}

/// A throw-away linear classifier of `classes` on `c` features for a pretraining stage: weight
/// `[classes, c]` drawn N(0, 0.01²) from `seed`, bias zero, both added to `vars` as
/// `{name}.weight` and `{name}.bias`.
fn linear_classifier(
    vars: &mut BTreeMap<String, Var>,
    name: &str,
    seed: u64,
    (classes, c): (usize, usize),
    dev: &Device,
) -> Result<(Var, Var)> {
    let mut init = crate::net::Init::new(seed);
    let w = Var::from_tensor(&Tensor::from_vec(
        init.normal(classes * c, 0.01),
        (classes, c),
        dev,
    )?)?;
    let b = Var::zeros(classes, DType::F32, dev)?;
    vars.insert(format!("{name}.weight"), w.clone());
    vars.insert(format!("{name}.bias"), b.clone());
    Ok((w, b))
}

/// Pretrain the sketch encoder alone: `cfg.sketch_pretrain_steps` steps of category
/// classification (a throw-away linear classifier on Fs, cross-entropy) over batches of
/// `per_class` train sketches of every category. A detector trained from scratch learns the
/// sketch conditioning slowly when Fs starts out uninformative; this gives it separable Fs from
/// step one. Returns the last step's (loss, batch accuracy), or `None` when the source has no
/// labelled sketches.
pub fn pretrain_sketch(
    net: &Network,
    source: &dyn DataSource,
    cfg: &TrainConfig,
    per_class: usize,
    on_step: &mut dyn FnMut(u64, f32, f32),
) -> Result<Option<(f32, f32)>> {
    let dev = &net.device;
    let c = net.config.feature_channels();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5EED_5EED);
    let Some(first) = source.sketch_batch(&mut rng, per_class)? else {
        return Ok(None);
    };
    let classes = first.iter().map(|(_, k)| *k).max().unwrap_or(0) as usize + 1;
    let mut vars: BTreeMap<String, Var> = net.sketch_vars();
    let (w, b) = linear_classifier(
        &mut vars,
        "pretrain.classifier",
        cfg.seed ^ 0xC1A5,
        (classes, c),
        dev,
    )?;
    let mut sgd = Sgd::new();
    let mut batch = Some(first);
    let mut last = None;
    let validation = source.validation_sketches()?;
    for step in 0..cfg.sketch_pretrain_steps {
        let items = match batch.take() {
            Some(items) => items,
            None => source
                .sketch_batch(&mut rng, per_class)?
                .unwrap_or_default(),
        };
        let graphs: Vec<&SketchGraph> = items.iter().map(|(g, _)| g).collect();
        let labels: Vec<u32> = items.iter().map(|(_, k)| *k).collect();
        let fs = net.sketch(&graphs, true)?;
        let (value, accuracy) = classifier_step(
            &fs,
            (&w, &b),
            &labels,
            cfg.sketch_pretrain_margin,
            (&mut sgd, &vars, cfg, cfg.lr * 5.0),
            || format!("sketch pretraining step {step}"),
        )?;
        on_step(step + 1, value, accuracy);
        last = Some((value, accuracy));
        let done = step + 1;
        if let Some(held_out) = &validation {
            if done.is_multiple_of(200) || done == cfg.sketch_pretrain_steps {
                let (all, balanced) =
                    sketch_validation(net, (&w, &b), cfg.sketch_pretrain_margin, held_out)?;
                eprintln!(
                    "sketch pretraining step {done}: held-out accuracy {all:.3}, per-category mean \
                     {balanced:.3} ({} sketches, eight categories)",
                    held_out.len()
                );
            }
        }
    }
    Ok(last)
}

/// Accuracy of the pretraining classifier on `held_out` (classes 0-7, argmax over those eight
/// only): over all sketches, and the mean of the per-category accuracies.
fn sketch_validation(
    net: &Network,
    (w, b): (&Var, &Var),
    margin: f32,
    held_out: &[(SketchGraph, u32)],
) -> Result<(f32, f32)> {
    const EIGHT: usize = 8;
    let mut hits = [0usize; EIGHT];
    let mut seen = [0usize; EIGHT];
    for chunk in held_out.chunks(128) {
        let graphs: Vec<&SketchGraph> = chunk.iter().map(|(g, _)| g).collect();
        let fs = net.sketch(&graphs, false)?;
        let logits = if margin > 0.0 {
            cosine_margin_logits(&fs, w.as_tensor(), &vec![0; chunk.len()], 0.0)?.1
        } else {
            fs.matmul(&w.as_tensor().t()?)?
                .broadcast_add(b.as_tensor())?
        };
        let pred: Vec<u32> = logits.narrow(1, 0, EIGHT)?.argmax(1)?.to_vec1()?;
        for (p, (_, label)) in pred.iter().zip(chunk) {
            let l = (*label as usize).min(EIGHT - 1);
            seen[l] += 1;
            hits[l] += usize::from(p == label);
        }
    }
    let total: usize = seen.iter().sum();
    let all = hits.iter().sum::<usize>() as f32 / total.max(1) as f32;
    let present: Vec<f32> = (0..EIGHT)
        .filter(|&k| seen[k] > 0)
        .map(|k| hits[k] as f32 / seen[k] as f32)
        .collect();
    let balanced = present.iter().sum::<f32>() / present.len().max(1) as f32;
    Ok((all, balanced))
}

/// One object crop for trunk pretraining: `size × size` RGB in [0, 1] (HWC), the object's mask
/// over the crop, and its category index.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectCrop {
    pub rgb: Vec<f32>,
    pub mask: Vec<bool>,
    pub category: u32,
}

/// A `size × size` window on every category seen in `sample` (its pixels' bounding-box centre,
/// the window kept inside the image), with that category's mask. Needs the per-pixel labels and
/// an image at least `size` on each side; otherwise none.
pub fn object_crops(sample: &Sample, size: usize) -> Vec<ObjectCrop> {
    let (w, h) = (sample.width, sample.height);
    if sample.labels.len() != w * h || w < size || h < size {
        return Vec::new();
    }
    // Per label: min x, min y, max x, max y.
    let mut bounds: BTreeMap<u8, [usize; 4]> = BTreeMap::new();
    for (i, &l) in sample.labels.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let (x, y) = (i % w, i / w);
        let b = bounds.entry(l).or_insert([x, y, x, y]);
        *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
    }
    bounds
        .into_iter()
        .map(|(label, [x0, y0, x1, y1])| {
            let left = ((x0 + x1) / 2).saturating_sub(size / 2).min(w - size);
            let top = ((y0 + y1) / 2).saturating_sub(size / 2).min(h - size);
            let mut rgb = Vec::with_capacity(size * size * 3);
            let mut mask = Vec::with_capacity(size * size);
            for y in top..top + size {
                let row = (y * w + left) * 3;
                rgb.extend_from_slice(&sample.rgb[row..row + size * 3]);
                mask.extend(
                    sample.labels[y * w + left..y * w + left + size]
                        .iter()
                        .map(|&l| l == label),
                );
            }
            ObjectCrop {
                rgb,
                mask,
                category: label as u32 - 1,
            }
        })
        .collect()
}

/// Per crop, the weights of Fc's `fh × fw` cells for pooling: the cells whose centre pixel is on
/// the object, evenly; every cell when none is (an object thinner than a cell).
pub fn crop_cell_weights(mask: &[bool], size: usize, stride: usize) -> Vec<f32> {
    let cells = size / stride;
    let on: Vec<bool> = (0..cells * cells)
        .map(|i| {
            let (y, x) = (
                (i / cells) * stride + stride / 2,
                (i % cells) * stride + stride / 2,
            );
            mask[y.min(size - 1) * size + x.min(size - 1)]
        })
        .collect();
    let n = on.iter().filter(|&&b| b).count();
    on.iter()
        .map(|&b| match n {
            0 => 1.0 / on.len() as f32,
            _ => b as u8 as f32 / n as f32,
        })
        .collect()
}

/// Tiles per row of a mosaic of `n` crops: as square as it gets.
fn mosaic_columns(n: usize) -> usize {
    (n as f64).sqrt().ceil() as usize
}

/// The crops tiled into one image (the trunk takes one), [`mosaic_columns`] across, row by row:
/// (RGB HWC, width, height). Neighbours in the mosaic act like the clutter of a scene.
pub fn tile_crops(crops: &[ObjectCrop], size: usize) -> (Vec<f32>, usize, usize) {
    let cols = mosaic_columns(crops.len());
    let (mw, mh) = (cols * size, crops.len().div_ceil(cols) * size);
    let mut mosaic = vec![0.0f32; mw * mh * 3];
    for (i, crop) in crops.iter().enumerate() {
        let (ox, oy) = ((i % cols) * size, (i / cols) * size);
        for y in 0..size {
            let dst = ((oy + y) * mw + ox) * 3;
            mosaic[dst..dst + size * 3]
                .copy_from_slice(&crop.rgb[y * size * 3..(y + 1) * size * 3]);
        }
    }
    (mosaic, mw, mh)
}

/// Row `i` (of `crops.len()`): crop `i`'s pooling weights ([`crop_cell_weights`]) over the cells
/// of the mosaic's Fc at `stride`, zero outside its tile.
pub fn mosaic_cell_weights(crops: &[ObjectCrop], size: usize, stride: usize) -> Vec<f32> {
    let cols = mosaic_columns(crops.len());
    let cell = size / stride;
    let fw = cols * cell;
    let cells = fw * crops.len().div_ceil(cols) * cell;
    let mut weights = vec![0.0f32; crops.len() * cells];
    for (i, crop) in crops.iter().enumerate() {
        let (cx, cy) = ((i % cols) * cell, (i / cols) * cell);
        for (j, wt) in crop_cell_weights(&crop.mask, size, stride)
            .into_iter()
            .enumerate()
        {
            weights[i * cells + (cy + j / cell) * fw + cx + j % cell] = wt;
        }
    }
    weights
}

/// Scenes for trunk pretraining come from this far into the source's stream, away from the
/// iterations detection training draws.
const TRUNK_PRETRAIN_SCENES: u64 = 1 << 40;

/// Pretrain the trunk alone: `cfg.trunk_pretrain_steps` steps of category classification over
/// batches of `batch` object crops ([`object_crops`], a fifth of the input width on a side, with
/// the training augmentation), through a throw-away linear classifier on Fc pooled over the
/// object's cells ([`crop_cell_weights`]). The stand-in for the paper's ImageNet-pretrained
/// trunk: a crop batch holds many more objects per second of compute than one scene per step.
/// Returns the last step's (loss, batch accuracy), or `None` when the source has no masks.
pub fn pretrain_trunk(
    net: &Network,
    source: &mut dyn DataSource,
    cfg: &TrainConfig,
    batch: usize,
    on_step: &mut dyn FnMut(u64, f32, f32),
) -> Result<Option<(f32, f32)>> {
    let dev = &net.device;
    let c = net.config.trunk.out_channels();
    let stride = net.config.trunk.stride();
    let size = (net.config.input.width / 5 / 16).max(1) * 16;
    let batch = batch.max(1);
    let classes = sketchgrasp_world::Category::ALL.len();
    let trunk = |k: &str| ["conv1.", "bn1.", "layer"].iter().any(|p| k.starts_with(p));
    let mut vars: BTreeMap<String, Var> = net
        .params
        .vars
        .iter()
        .filter(|(k, _)| trunk(k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let (w, b) = linear_classifier(
        &mut vars,
        "pretrain.trunk_classifier",
        cfg.seed ^ 0x7A0C,
        (classes, c),
        dev,
    )?;
    let mut sgd = Sgd::new();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x7A0C_7A0C);
    let (mut scene, mut pending) = (TRUNK_PRETRAIN_SCENES, Vec::<ObjectCrop>::new());
    let mut last = None;
    for step in 0..cfg.trunk_pretrain_steps {
        let mut empty_scenes = 0;
        while pending.len() < batch {
            let mut sample = source.sample(scene)?;
            scene += 1;
            cfg.augment.apply(&mut sample, &mut rng);
            let crops = object_crops(&sample, size);
            if crops.is_empty() {
                empty_scenes += 1;
                if empty_scenes == 16 {
                    return Ok(None);
                }
            }
            pending.extend(crops);
        }
        let crops: Vec<ObjectCrop> = pending.drain(..batch).collect();
        let (mosaic, mw, mh) = tile_crops(&crops, size);
        let fc = net.trunk(&net.image_tensor(&mosaic, mh, mw)?, true)?;
        let cells = fc.dim(2)? * fc.dim(3)?;
        let weights = mosaic_cell_weights(&crops, size, stride);
        let weights = Tensor::from_vec(weights, (batch, cells), dev)?;
        let pooled = weights.matmul(&fc.reshape((c, cells))?.t()?)?;
        let labels: Vec<u32> = crops.iter().map(|crop| crop.category).collect();
        let (value, accuracy) = classifier_step(
            &pooled,
            (&w, &b),
            &labels,
            0.0,
            (&mut sgd, &vars, cfg, cfg.lr),
            || format!("trunk pretraining step {step}"),
        )?;
        on_step(step + 1, value, accuracy);
        last = Some((value, accuracy));
    }
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_margin_logits_match_a_naive_computation() {
        let dev = candle_core::Device::Cpu;
        let (f, w) = (
            vec![1.0f32, 2.0, -1.0, 0.5, 0.0, 3.0],
            vec![
                0.3f32, -1.0, 2.0, 1.0, 1.0, 1.0, -2.0, 0.5, 0.1, 0.0, 4.0, -1.0,
            ],
        );
        let (b, k, c) = (2, 4, 3);
        let labels = [2u32, 0];
        let ft = Tensor::from_vec(f.clone(), (b, c), &dev).unwrap();
        let wt = Tensor::from_vec(w.clone(), (k, c), &dev).unwrap();
        let (train, logits) = cosine_margin_logits(&ft, &wt, &labels, 0.35).unwrap();
        let (train, logits) = (
            train.to_vec2::<f32>().unwrap(),
            logits.to_vec2::<f32>().unwrap(),
        );
        let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
        for i in 0..b {
            let fi = &f[i * c..(i + 1) * c];
            for j in 0..k {
                let wj = &w[j * c..(j + 1) * c];
                let dot: f32 = fi.iter().zip(wj).map(|(a, b)| a * b).sum();
                let cos = COSINE_SCALE * dot / (norm(fi) * norm(wj));
                let want = cos
                    - if j == labels[i] as usize {
                        COSINE_SCALE * 0.35
                    } else {
                        0.0
                    };
                assert!((logits[i][j] - cos).abs() < 1e-4, "({i}, {j})");
                assert!((train[i][j] - want).abs() < 1e-4, "({i}, {j})");
            }
        }
    }

    fn two_object_scene() -> Sample {
        let (width, height) = (40usize, 30usize);
        let rgb: Vec<f32> = (0..width * height * 3).map(|i| i as f32).collect();
        let mut labels = vec![0u8; width * height];
        for y in 10..14 {
            for x in 6..12 {
                labels[y * width + x] = 3;
            }
        }
        for y in 2..28 {
            labels[y * width + 38] = 4;
        }
        Sample {
            width,
            height,
            rgb,
            queries: Vec::new(),
            labels,
        }
    }

    #[test]
    fn object_crops_centre_each_category_and_stay_inside_the_image() {
        let scene = two_object_scene();
        let size = 16;
        let crops = object_crops(&scene, size);
        assert_eq!(crops.len(), 2);
        // (crop, category, top-left corner expected in the scene)
        for (crop, category, (left, top)) in [(&crops[0], 2, (0, 3)), (&crops[1], 3, (24, 6))] {
            assert_eq!(crop.category, category);
            for y in 0..size {
                for x in 0..size {
                    let (sx, sy) = (left + x, top + y);
                    let at = sy * scene.width + sx;
                    assert_eq!(
                        crop.mask[y * size + x],
                        scene.labels[at] as u32 == category + 1
                    );
                    for ch in 0..3 {
                        assert_eq!(crop.rgb[(y * size + x) * 3 + ch], scene.rgb[at * 3 + ch]);
                    }
                }
            }
        }
        // No masks, or an image smaller than a crop: none.
        let mut bare = two_object_scene();
        bare.labels.clear();
        assert!(object_crops(&bare, size).is_empty());
        assert!(object_crops(&scene, 32).is_empty());
    }

    #[test]
    fn mosaic_weights_pool_each_crop_over_its_own_object_cells() {
        let (size, stride) = (16usize, 4usize);
        let scene = two_object_scene();
        let mut crops = object_crops(&scene, size);
        // A third crop whose object misses every cell centre: pooled over its whole tile.
        crops.push(ObjectCrop {
            rgb: vec![0.5; size * size * 3],
            mask: (0..size * size).map(|i| i == 0).collect(),
            category: 5,
        });
        let (mosaic, mw, mh) = tile_crops(&crops, size);
        assert_eq!((mw, mh), (2 * size, 2 * size));
        assert_eq!(mosaic.len(), mw * mh * 3);
        // Naive: paint each crop's index where its object is, in mosaic pixels; a cell belongs to
        // crop i's object when its centre pixel is painted i.
        let mut owner = vec![usize::MAX; mw * mh];
        let mut tile = vec![usize::MAX; mw * mh];
        for (i, crop) in crops.iter().enumerate() {
            let (ox, oy) = ((i % 2) * size, (i / 2) * size);
            for y in 0..size {
                for x in 0..size {
                    tile[(oy + y) * mw + ox + x] = i;
                    if crop.mask[y * size + x] {
                        owner[(oy + y) * mw + ox + x] = i;
                    }
                    let px = ((oy + y) * mw + ox + x) * 3;
                    assert_eq!(&mosaic[px..px + 3], &crop.rgb[(y * size + x) * 3..][..3]);
                }
            }
        }
        let (fw, fh) = (mw / stride, mh / stride);
        let weights = mosaic_cell_weights(&crops, size, stride);
        assert_eq!(weights.len(), crops.len() * fw * fh);
        for i in 0..crops.len() {
            let centre =
                |k: usize| (k / fw * stride + stride / 2) * mw + k % fw * stride + stride / 2;
            let on: Vec<usize> = (0..fw * fh).filter(|&k| owner[centre(k)] == i).collect();
            let mine: Vec<usize> = if on.is_empty() {
                (0..fw * fh).filter(|&k| tile[centre(k)] == i).collect()
            } else {
                on
            };
            for k in 0..fw * fh {
                let want = if mine.contains(&k) {
                    1.0 / mine.len() as f32
                } else {
                    0.0
                };
                assert!(
                    (weights[i * fw * fh + k] - want).abs() < 1e-7,
                    "crop {i} cell {k}"
                );
            }
        }
    }
}
