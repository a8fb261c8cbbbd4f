//! Flags every service shares: the run's prefix and node name, and where the network comes from.
//! Settings come from flags only, never from hidden environment variables.

use std::path::PathBuf;

use sketchgrasp_detector::Network;
use sketchgrasp_model::config::ModelConfig;

#[derive(clap::Args, Clone, Debug)]
pub struct CommonArgs {
    /// iceoryx2 prefix of this run (every process of a run uses the same one).
    #[arg(long)]
    pub prefix: String,
    /// Node name (defaults to the service's name).
    #[arg(long)]
    pub name: Option<String>,
}

impl CommonArgs {
    pub fn node_name<'a>(&'a self, default: &'a str) -> &'a str {
        self.name.as_deref().unwrap_or(default)
    }
}

#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// Model directory with `model.toml` and `model.safetensors`.
    #[arg(long, default_value = "models/default")]
    pub model: PathBuf,
    /// Use a seeded random network instead of trained weights (tests and benchmarks).
    #[arg(long, value_name = "SEED")]
    pub random_weights: Option<u64>,
    /// Architecture for `--random-weights` (default: `MODEL/model.toml` if present, else the
    /// paper's network).
    #[arg(long)]
    pub model_config: Option<PathBuf>,
}

/// The network could not be built; says which file and why.
#[derive(Debug, thiserror::Error)]
pub enum ModelLoadError {
    #[error("cannot load the model from {dir}: {detail}")]
    Load { dir: String, detail: String },
    #[error("cannot build a random network: {0}")]
    Random(String),
}

impl ModelArgs {
    /// The architecture these flags select.
    pub fn config(&self) -> Result<ModelConfig, ModelLoadError> {
        let path = match &self.model_config {
            Some(p) => Some(p.clone()),
            None => Some(self.model.join("model.toml")).filter(|p| p.exists()),
        };
        match path {
            Some(p) => ModelConfig::load(&p).map_err(|e| ModelLoadError::Load {
                dir: p.display().to_string(),
                detail: e.to_string(),
            }),
            None if self.random_weights.is_some() => Ok(ModelConfig::paper()),
            None => Err(ModelLoadError::Load {
                dir: self.model.display().to_string(),
                detail: "model.toml is missing (pass --model DIR, or --random-weights SEED)".into(),
            }),
        }
    }

    pub fn load(&self) -> Result<Network, ModelLoadError> {
        match self.random_weights {
            Some(seed) => Network::random(&self.config()?, seed)
                .map_err(|e| ModelLoadError::Random(e.to_string())),
            None => Network::load(&self.model).map_err(|e| ModelLoadError::Load {
                dir: self.model.display().to_string(),
                detail: e.to_string(),
            }),
        }
    }
}

/// The flags of a service that runs the network: its run and node, and which model.
#[derive(clap::Args, Clone, Debug)]
pub struct NetworkArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// A service binary's whole `main`: parses its flags, runs it, and turns an error into one line on
/// stderr (`[name] error: …` with its causes) and exit status 1.
pub fn service_main<A: clap::Parser>(
    name: &str,
    run: impl FnOnce(A) -> anyhow::Result<()>,
) -> std::process::ExitCode {
    match run(A::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("[{name}] error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
