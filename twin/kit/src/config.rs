//! Loading the parameter file shared by every subcommand.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use twin::params::{Config, PAPER_TOML};

/// `--config FILE`, with the paper's parameters built in as the default.
#[derive(Debug, Clone, clap::Args)]
pub struct ConfigArgs {
    /// Parameter file (TOML, see config/paper.toml); the paper's Table I
    /// when left out.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
}

impl ConfigArgs {
    /// Reads and checks the parameter file, or returns the built-in one.
    pub fn load(&self) -> Result<Config> {
        match &self.config {
            None => Ok(Config::from_toml(
                PAPER_TOML,
                "config/paper.toml (built in)",
            )?),
            Some(path) => load_file(path),
        }
    }
}

impl ConfigArgs {
    /// Which model the file gives: `paper` when built in; the path, and
    /// for a fitted file its `# identified:` line, otherwise.
    pub fn model(&self) -> laser_bus::ModelInfo {
        match &self.config {
            None => laser_bus::ModelInfo::default(),
            Some(path) => laser_bus::ModelInfo::of_file(
                &path.display().to_string(),
                &std::fs::read_to_string(path).unwrap_or_default(),
            ),
        }
    }
}

fn load_file(path: &Path) -> Result<Config> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(Config::from_toml(&text, &path.display().to_string())?)
}
