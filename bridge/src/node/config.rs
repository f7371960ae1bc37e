//! `bridge.toml` and the flags' values: inputs, layouts, CSV traces.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Deserialize;
use twin::bus::hw::BridgeMode;

use crate::decode::{self, DecodeError};
use crate::{Layout, Sample};

/// `bridge.toml`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeFile {
    /// `follow` (default) or `shadow`.
    #[serde(default)]
    pub compare: BridgeMode,
    /// Take hardware telemetry published on the bus (default true).
    pub zenoh: Option<bool>,
    /// Seconds without data before a source is stale (default 1).
    pub stale_s: Option<f64>,
    /// Most messages a second from one source (default 20000).
    pub max_rate_hz: Option<f64>,
    /// UDP inputs.
    #[serde(default)]
    pub udp: Vec<UdpInput>,
    /// CSV traces.
    #[serde(default)]
    pub csv: Vec<CsvInput>,
}

/// A `[[udp]]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UdpInput {
    /// Address to bind, `0.0.0.0:9870`.
    pub bind: SocketAddr,
    /// `json` or `binary`.
    pub format: UdpFormat,
    /// Field names of binary frames.
    pub layout: Option<Vec<String>>,
}

/// Datagram format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UdpFormat {
    /// One JSON object per datagram.
    Json,
    /// Packed little-endian f64 values.
    Binary,
}

impl UdpFormat {
    /// The input's kind in source names: `udp-json` or `udp-binary`.
    pub fn name(self) -> &'static str {
        match self {
            UdpFormat::Json => "udp-json",
            UdpFormat::Binary => "udp-binary",
        }
    }
}

/// A `[[csv]]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CsvInput {
    /// The trace.
    pub path: PathBuf,
    /// Replay by its time (default) or as fast as possible.
    pub realtime: Option<bool>,
}

pub fn layout_of(names: &[String]) -> Result<Layout> {
    if names.is_empty() {
        return Layout::new(&decode::FULL_LAYOUT).map_err(anyhow::Error::msg);
    }
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    Layout::new(&names).map_err(|e| anyhow::anyhow!("--layout: {e}"))
}

pub fn load_file(path: &Path) -> Result<BridgeFile> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))
}

/// Reads a CSV trace: its layout from the header, its rows decoded.
pub fn read_csv(path: &Path) -> Result<Vec<Result<Vec<Sample>, DecodeError>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines
        .next()
        .context("an empty CSV trace")?
        .split(',')
        .collect();
    let layout =
        Layout::new(&header).map_err(|e| anyhow::anyhow!("{}: header: {e}", path.display()))?;
    Ok(lines
        .map(|l| layout.text(&l.split(',').collect::<Vec<_>>()))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_readme_example_configuration_loads() {
        let readme = include_str!("../../../README.md");
        let start = readme
            .find("compare = \"follow\"")
            .expect("example in README");
        let end = start + readme[start..].find("```").expect("end of example");
        let file: BridgeFile = toml::from_str(&readme[start..end]).expect("valid bridge.toml");
        assert_eq!(file.compare, BridgeMode::Follow);
        assert_eq!(file.udp.len(), 1);
        assert_eq!(file.udp[0].format, UdpFormat::Binary);
        let layout = file.udp[0].layout.clone().unwrap_or_default();
        assert!(layout_of(&layout).is_ok());
        assert_eq!(file.csv[0].path, PathBuf::from("amp-trace.csv"));
        assert!(
            toml::from_str::<BridgeFile>("comapre = \"follow\"").is_err(),
            "typos are refused"
        );
    }
}
