//! A run's files: checkpoints (parameters, momentum, state) and the runtime's model files.

use super::{AuxSeg, Sgd, TrainConfig};
use crate::error::{io_err, Result, TrainError};
use crate::net::Network;
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use sketchgrasp_model::config::ModelConfig;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// The JSON beside a checkpoint.
#[derive(Serialize, Deserialize)]
struct CheckpointState {
    iteration: u64,
    train: TrainConfig,
    model_toml: String,
}

pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const STATE_FILE: &str = "checkpoint.json";
pub const LOG_FILE: &str = "train_log.jsonl";

/// Where `keep_checkpoints` puts the model of the checkpoint at `iteration`.
pub fn kept_checkpoint_dir(out: &Path, iteration: u64) -> PathBuf {
    out.join(format!("iter-{iteration:06}"))
}

/// Write `model.toml` + `model.safetensors` (the runtime's files) into `dir`.
pub fn export_model(net: &Network, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let tensors: HashMap<String, Tensor> = net.params.export().into_iter().collect();
    write_atomic(dir, "model.safetensors", |p| {
        candle_core::safetensors::save(&tensors, p).map_err(|e| io_err(p, e))
    })?;
    write_atomic(dir, "model.toml", |p| {
        std::fs::write(p, net.config.to_toml_string()).map_err(|e| io_err(p, e))
    })
}

/// Load the runtime's files from `dir` into a fresh network.
pub fn load_model(dir: &Path) -> Result<Network> {
    let cfg = ModelConfig::load(&dir.join("model.toml"))
        .map_err(|e| TrainError::Unsupported(e.to_string()))?;
    let net = Network::new(&cfg, 0)?;
    init_from(&net, dir)?;
    Ok(net)
}

/// Overwrite `net`'s weights with those of the model directory `dir` (its `model.safetensors`).
/// Every tensor must be there with `net`'s shape; the architecture file is not compared, so a
/// stride-16 model can start a stride-8 run.
pub fn init_from(net: &Network, dir: &Path) -> Result<()> {
    let path = dir.join("model.safetensors");
    let tensors =
        candle_core::safetensors::load(&path, &net.device).map_err(|e| io_err(&path, e))?;
    net.params
        .import(&tensors.into_iter().collect(), &path.display().to_string())
}

fn write_atomic(dir: &Path, name: &str, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let tmp = dir.join(format!(".{name}.tmp"));
    write(&tmp)?;
    let dst = dir.join(name);
    std::fs::rename(&tmp, &dst).map_err(|e| io_err(&dst, e))
}

pub(super) fn params_finite(net: &Network) -> Result<bool> {
    for t in net.params.export().values() {
        let s = t.sum_all()?.to_scalar::<f32>()?;
        if !s.is_finite() {
            return Ok(false);
        }
    }
    Ok(true)
}

pub(super) fn save_checkpoint(
    net: &Network,
    aux: Option<&AuxSeg>,
    sgd: &Sgd,
    cfg: &TrainConfig,
    dir: &Path,
    iteration: u64,
) -> Result<()> {
    let mut tensors: HashMap<String, Tensor> = net.params.export().into_iter().collect();
    for (k, v) in aux.iter().flat_map(|a| a.vars.iter()) {
        tensors.insert(k.clone(), v.as_tensor().detach());
    }
    for (k, v) in &sgd.momentum {
        tensors.insert(format!("momentum.{k}"), v.clone());
    }
    write_atomic(dir, CHECKPOINT_FILE, |p| {
        candle_core::safetensors::save(&tensors, p).map_err(|e| io_err(p, e))
    })?;
    let state = CheckpointState {
        iteration,
        train: cfg.clone(),
        model_toml: net.config.to_toml_string(),
    };
    let json = serde_json::to_string_pretty(&state).map_err(|e| io_err(dir, e))?;
    write_atomic(dir, STATE_FILE, |p| {
        std::fs::write(p, json).map_err(|e| io_err(p, e))
    })?;
    export_model(net, dir)
}

/// Restore parameters and momentum from `dir`; returns the iteration to continue from.
pub fn load_checkpoint(net: &Network, sgd: &mut Sgd, dir: &Path) -> Result<u64> {
    let ck = |why: String| TrainError::Checkpoint {
        path: dir.display().to_string(),
        why,
    };
    let state_path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&state_path).map_err(|e| io_err(&state_path, e))?;
    let state: CheckpointState =
        serde_json::from_str(&text).map_err(|e| ck(format!("{STATE_FILE}: {e}")))?;
    let saved = ModelConfig::from_toml_str(&state.model_toml).map_err(|e| ck(e.to_string()))?;
    if saved != net.config {
        return Err(ck(
            "the checkpoint was trained with a different model config".into(),
        ));
    }
    let path = dir.join(CHECKPOINT_FILE);
    let tensors: BTreeMap<String, Tensor> = candle_core::safetensors::load(&path, &net.device)
        .map_err(|e| io_err(&path, e))?
        .into_iter()
        .collect();
    net.params.import(&tensors, &path.display().to_string())?;
    sgd.momentum = tensors
        .iter()
        .filter_map(|(k, v)| {
            k.strip_prefix("momentum.")
                .map(|n| (n.to_string(), v.clone()))
        })
        .collect();
    Ok(state.iteration)
}

/// Restore the auxiliary head from a checkpoint (a run that turned it on later starts it fresh).
pub(super) fn load_aux(aux: &AuxSeg, dir: &Path) -> Result<()> {
    let path = dir.join(CHECKPOINT_FILE);
    let tensors = candle_core::safetensors::load(&path, aux.vars["aux_seg.bias"].device())
        .map_err(|e| io_err(&path, e))?;
    for (name, var) in &aux.vars {
        if let Some(t) = tensors.get(name) {
            var.set(t)?;
        }
    }
    Ok(())
}

/// Where a run keeps its files.
pub struct RunDir {
    pub dir: PathBuf,
}

impl RunDir {
    pub fn has_checkpoint(&self) -> bool {
        self.dir.join(STATE_FILE).exists()
    }
}
