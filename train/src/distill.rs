//! Teaching a trained sketch encoder how people draw, without moving what the detector learned
//! (`--distill-sketch N`, with `--init-from`).
//!
//! The detector downstream of Fs was trained on generated sketches; it grounds a category well
//! when Fs lands where the generated sketches of that category put it. So the encoder is trained
//! alone, against a frozen copy of itself (the teacher, i.e. the loaded weights, evaluated once at
//! the start): a human sketch of category c should give the teacher's mean Fs of generated
//! sketches of c, and a generated sketch should keep the teacher's own Fs. The rest of the network
//! is untouched, so the generated-sketch behaviour is kept as far as the second term holds. The BatchNorm runs on its running statistics throughout (as at inference), so
//! what is trained is what runs.

use crate::data::DataSource;
use crate::error::{Result, TrainError};
use crate::graph::SketchGraph;
use crate::net::Network;
use crate::trainer::{Sgd, TrainConfig};
use candle_core::{Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

/// The eight grasp categories are classes `0..CLASSES`.
const CLASSES: usize = 8;
/// Generated sketches per category whose teacher Fs anchor the generated-sketch term.
const POOL_PER_CLASS: usize = 96;
/// Fresh generated sketches per category for the held-out drift figure.
const HELD_OUT_PER_CLASS: usize = 16;
/// The centroid classifier's logits are `−d² / (T · scale)`.
const CENTROID_TEMPERATURE: f32 = 0.1;

/// How long and on what the distillation trains.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistillSettings {
    pub steps: u64,
    /// Human (and as many generated) sketches per category in each step.
    pub per_class: usize,
    /// Weight of the generated sketches' term against the human sketches'.
    pub keep: f32,
}

/// What one report of the distillation says.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DistillReport {
    pub step: u64,
    /// This step's loss: squared error relative to the teacher's mean squared norm of Fs, plus
    /// the human sketches' cross-entropy over the distances to the teacher's centroids.
    pub loss: f32,
    /// Nearest-teacher-centroid accuracy on the held-out human sketches, over all of them.
    pub human_accuracy: f32,
    /// The same, the mean of the per-category accuracies.
    pub human_category_mean: f32,
    /// Relative squared error to the teacher's Fs on generated sketches never trained on.
    pub generated_drift: f32,
}

/// Teacher targets: the per-class mean Fs and a pool of generated sketches with their own Fs,
/// captured from the encoder as loaded ([`Teacher::capture`]) before anything trains it.
pub struct Teacher {
    /// A frozen copy of the loaded network ([`Teacher::with_frozen`]): each step's generated
    /// sketches are then fresh (augmented when the source augments) with targets from it;
    /// without one they come from `pool`.
    frozen: Option<Network>,
    centroids: Tensor,
    pool: Vec<(SketchGraph, Tensor)>,
    held_out: Vec<(SketchGraph, Tensor)>,
    /// Mean squared norm of the teacher's Fs: the loss's unit.
    scale: f32,
}

fn encode(net: &Network, graphs: &[&SketchGraph]) -> Result<Tensor> {
    let mut parts = Vec::new();
    for chunk in graphs.chunks(128) {
        parts.push(net.sketch(chunk, false)?.detach());
    }
    Ok(Tensor::cat(&parts, 0)?)
}

impl Teacher {
    /// The targets given by `net`'s sketch encoder as it is now.
    pub fn capture(net: &Network, source: &dyn DataSource, seed: u64) -> Result<Self> {
        teacher(
            net,
            source,
            &mut ChaCha8Rng::seed_from_u64(seed ^ 0x7EAC_4E12),
        )
    }

    /// Targets for fresh generated sketches from `frozen`, the loaded network kept apart.
    pub fn with_frozen(self, frozen: Network) -> Self {
        Self {
            frozen: Some(frozen),
            ..self
        }
    }
}

fn teacher(net: &Network, source: &dyn DataSource, rng: &mut ChaCha8Rng) -> Result<Teacher> {
    let missing =
        || TrainError::Data("--distill-sketch needs a source with generated sketches".into());
    let pool = source
        .generated_sketches(rng, POOL_PER_CLASS, false)?
        .ok_or_else(missing)?;
    let held = source
        .generated_sketches(rng, HELD_OUT_PER_CLASS, false)?
        .ok_or_else(missing)?;
    let fs = encode(net, &pool.iter().map(|(g, _)| g).collect::<Vec<_>>())?;
    let held_fs = encode(net, &held.iter().map(|(g, _)| g).collect::<Vec<_>>())?;
    let c = fs.dim(1)?;
    let mut centroids = Vec::with_capacity(CLASSES);
    for k in 0..CLASSES as u32 {
        let rows: Vec<u32> = (0..pool.len() as u32)
            .filter(|&i| pool[i as usize].1 == k)
            .collect();
        if rows.is_empty() {
            return Err(TrainError::Data(format!(
                "no generated sketch of class {k}"
            )));
        }
        let idx = Tensor::from_vec(rows.clone(), rows.len(), &net.device)?;
        centroids.push(fs.index_select(&idx, 0)?.mean_keepdim(0)?);
    }
    let centroids = Tensor::cat(&centroids, 0)?.reshape((CLASSES, c))?;
    let scale = fs
        .sqr()?
        .sum_keepdim(1)?
        .mean_all()?
        .to_scalar::<f32>()?
        .max(1e-12);
    let rows = |list: Vec<(SketchGraph, u32)>, t: &Tensor| -> Result<Vec<(SketchGraph, Tensor)>> {
        list.into_iter()
            .enumerate()
            .map(|(i, (g, _))| Ok((g, t.get(i)?)))
            .collect()
    };
    Ok(Teacher {
        frozen: None,
        centroids,
        pool: rows(pool, &fs)?,
        held_out: rows(held, &held_fs)?,
        scale,
    })
}

/// Squared distance of each row of `fs` `[B, C]` to each centroid `[K, C]`: `[B, K]`.
fn squared_distances(fs: &Tensor, centroids: &Tensor) -> Result<Tensor> {
    Ok((fs
        .sqr()?
        .sum_keepdim(1)?
        .broadcast_add(&centroids.sqr()?.sum_keepdim(1)?.t()?)?
        - (fs.matmul(&centroids.t()?)? * 2.0)?)?)
}

/// Nearest-centroid class of each row of `fs` (squared distance).
fn nearest(fs: &Tensor, centroids: &Tensor) -> Result<Vec<u32>> {
    Ok(squared_distances(fs, centroids)?.argmin(1)?.to_vec1()?)
}

fn evaluate(
    net: &Network,
    teacher: &Teacher,
    human: &[(SketchGraph, u32)],
) -> Result<(f32, f32, f32)> {
    let fs = encode(net, &human.iter().map(|(g, _)| g).collect::<Vec<_>>())?;
    let pred = nearest(&fs, &teacher.centroids)?;
    let mut hits = [0usize; CLASSES];
    let mut seen = [0usize; CLASSES];
    for (p, (_, l)) in pred.iter().zip(human) {
        let l = (*l as usize).min(CLASSES - 1);
        seen[l] += 1;
        hits[l] += usize::from(*p as usize == l);
    }
    let all = hits.iter().sum::<usize>() as f32 / seen.iter().sum::<usize>().max(1) as f32;
    let per: Vec<f32> = (0..CLASSES)
        .filter(|&k| seen[k] > 0)
        .map(|k| hits[k] as f32 / seen[k] as f32)
        .collect();
    let mean = per.iter().sum::<f32>() / per.len().max(1) as f32;
    let graphs: Vec<&SketchGraph> = teacher.held_out.iter().map(|(g, _)| g).collect();
    let targets: Vec<&Tensor> = teacher.held_out.iter().map(|(_, t)| t).collect();
    let student = encode(net, &graphs)?;
    let drift = (student - Tensor::stack(&targets, 0)?)?
        .sqr()?
        .sum_keepdim(1)?
        .mean_all()?
        .to_scalar::<f32>()?
        / teacher.scale;
    Ok((all, mean, drift))
}

/// `settings.steps` steps of distillation of the sketch encoder of `net` towards `teacher` (see
/// the module docs); each batch holds `per_class` human and `per_class` generated sketches of
/// every category, the generated ones' error weighted by `keep`. Only the sketch encoder changes;
/// the rate warms up over `cfg.warmup` steps from `cfg.lr` and decays linearly to zero. Reports before the first step, every 100
/// steps and at the end.
pub fn distill_sketch(
    net: &Network,
    teacher: &Teacher,
    source: &dyn DataSource,
    cfg: &TrainConfig,
    settings: DistillSettings,
    on_report: &mut dyn FnMut(&DistillReport),
) -> Result<Option<DistillReport>> {
    let DistillSettings {
        steps,
        per_class,
        keep,
    } = settings;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x0D15_7111);
    let Some(held_human) = source.validation_sketches()? else {
        return Ok(None);
    };
    let vars: BTreeMap<String, Var> = net.sketch_vars();
    let mut sgd = Sgd::new();
    let mut last = None;
    let report = |step: u64, loss: f32| -> Result<DistillReport> {
        let (human_accuracy, human_category_mean, generated_drift) =
            evaluate(net, teacher, &held_human)?;
        Ok(DistillReport {
            step,
            loss,
            human_accuracy,
            human_category_mean,
            generated_drift,
        })
    };
    on_report(&report(0, f32::NAN)?);
    for step in 1..=steps {
        let human = source
            .human_sketches(&mut rng, per_class)?
            .ok_or_else(|| TrainError::Data("--distill-sketch needs human sketches".into()))?;
        let mut graphs: Vec<&SketchGraph> = human.iter().map(|(g, _)| g).collect();
        let mut targets: Vec<Tensor> = human
            .iter()
            .map(|(_, k)| teacher.centroids.get(*k as usize))
            .collect::<candle_core::Result<_>>()?;
        let fresh = match &teacher.frozen {
            Some(frozen) => {
                let list = source
                    .generated_sketches(&mut rng, per_class, true)?
                    .unwrap_or_default();
                let fs = encode(frozen, &list.iter().map(|(g, _)| g).collect::<Vec<_>>())?;
                list.into_iter()
                    .enumerate()
                    .map(|(i, (g, _))| Ok((g, fs.get(i)?)))
                    .collect::<Result<Vec<_>>>()?
            }
            None => Vec::new(),
        };
        for (g, t) in &fresh {
            graphs.push(g);
            targets.push(t.clone());
        }
        if teacher.frozen.is_none() {
            for _ in 0..per_class * CLASSES {
                let (g, t) = &teacher.pool[rng.random_range(0..teacher.pool.len())];
                graphs.push(g);
                targets.push(t.clone());
            }
        }
        let fs = net.sketch(&graphs, false)?;
        // Per sketch: the human ones' error to their centroid, the generated ones' to their own
        // teacher Fs, which weighs `keep` times as much (the detector must not lose them).
        let n = human.len();
        let error = (&fs - Tensor::stack(&targets, 0)?)?.sqr()?.sum_keepdim(1)?;
        let regression = ((error.narrow(0, 0, n)?.mean_all()?
            + (error.narrow(0, n, graphs.len() - n)?.mean_all()? * keep as f64)?)?
            / teacher.scale as f64)?;
        // And the human sketches classified by their distance to the teacher's centroids, so
        // that the nearest centroid is their own, not only a near one.
        let labels: Vec<u32> = human.iter().map(|(_, k)| *k).collect();
        let logits = (squared_distances(&fs.narrow(0, 0, labels.len())?, &teacher.centroids)?
            / (-CENTROID_TEMPERATURE * teacher.scale) as f64)?;
        let target = Tensor::from_vec(labels.clone(), labels.len(), &net.device)?;
        let loss = (regression + candle_nn::loss::cross_entropy(&logits, &target)?)?;
        let value = loss.to_scalar::<f32>()?;
        if !value.is_finite() {
            return Err(TrainError::Diverged {
                iteration: step,
                loss: value,
                parts: format!("sketch distillation step {step}"),
                last_good: 0,
                dir: String::new(),
            });
        }
        let grads = loss.backward()?;
        // Linear warm-up, then linear decay to zero at the last step.
        let warm = (step as f64 / cfg.warmup.max(1) as f64).min(1.0);
        let lr = cfg.lr * warm * (1.0 - (step - 1) as f64 / steps as f64);
        sgd.step(&vars, &grads, cfg, lr)?;
        if step.is_multiple_of(100) || step == steps {
            let r = report(step, value)?;
            on_report(&r);
            last = Some(r);
        }
    }
    Ok(last)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_centroid_matches_a_naive_search() {
        let dev = candle_core::Device::Cpu;
        let fs = vec![0.0f32, 0.0, 3.0, 1.0, -2.0, 5.0, 0.9, 0.1];
        let cs = vec![1.0f32, 0.0, 0.0, 5.0, 3.0, 0.0];
        let got = nearest(
            &Tensor::from_vec(fs.clone(), (4, 2), &dev).unwrap(),
            &Tensor::from_vec(cs.clone(), (3, 2), &dev).unwrap(),
        )
        .unwrap();
        let want: Vec<u32> = fs
            .chunks(2)
            .map(|f| {
                let d = |c: &[f32]| (f[0] - c[0]).powi(2) + (f[1] - c[1]).powi(2);
                (0..3)
                    .min_by(|&a, &b| d(&cs[a * 2..a * 2 + 2]).total_cmp(&d(&cs[b * 2..b * 2 + 2])))
                    .unwrap() as u32
            })
            .collect();
        assert_eq!(got, want);
    }
}
