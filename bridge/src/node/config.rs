//! `bridge.toml` and the flags' values: inputs, layouts, CSV traces.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use laser_bus::hw::BridgeMode;
use serde::Deserialize;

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
    /// The loop delay the gain guard assumes for the hardware, ms (default:
    /// the parameter file's `[sim]` equivalent delay).
    pub delay_ms: Option<f64>,
    /// Seconds of hardware time a gain change is watched for (default 3).
    pub watch_s: Option<f64>,
    /// Longest wait for the controller's echo of new gains, s (default 1).
    pub ack_timeout_s: Option<f64>,
    /// The controller's loop is not closed through the camera: its latency
    /// as measured does not enter the guard's delay (default false).
    #[serde(default)]
    pub camera_not_in_loop: bool,
}

/// A `[[udp]]` table: an input (`bind`, `format`), or with `direction =
/// "out"` the controller's `address` that gains and aim points go to.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UdpInput {
    /// `in` (default): telemetry comes in; `out`: commands go out.
    #[serde(default)]
    pub direction: Direction,
    /// Address to bind, `0.0.0.0:9870` (inputs).
    pub bind: Option<SocketAddr>,
    /// The controller's address (`direction = "out"`).
    pub address: Option<SocketAddr>,
    /// `json` or `binary` (inputs; an output is JSON).
    pub format: Option<UdpFormat>,
    /// Field names of binary frames.
    pub layout: Option<Vec<String>>,
}

/// Which way a `[[udp]]` table goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Telemetry in.
    #[default]
    In,
    /// Gains and aim points out, to the controller.
    Out,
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

pub(super) fn layout_of(names: &[String]) -> Result<Layout> {
    if names.is_empty() {
        return Layout::new(&decode::FULL_LAYOUT).map_err(anyhow::Error::msg);
    }
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    Layout::new(&names).map_err(|e| anyhow::anyhow!("--layout: {e}"))
}

pub(super) fn load_file(path: &Path) -> Result<BridgeFile> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))
}

/// Reads a CSV trace: its layout from the header, its rows decoded.
pub(super) fn read_csv(path: &Path) -> Result<Vec<Result<Vec<Sample>, DecodeError>>> {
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
    fn the_cli_reference_example_configuration_loads() {
        let readme = include_str!("../../../docs/cli.md");
        let start = readme
            .find("compare = \"follow\"")
            .expect("example in docs/cli.md");
        let end = start + readme[start..].find("```").expect("end of example");
        let file: BridgeFile = toml::from_str(&readme[start..end]).expect("valid bridge.toml");
        assert_eq!(file.compare, BridgeMode::Follow);
        assert_eq!(file.udp.len(), 1);
        assert_eq!(file.udp[0].format, Some(UdpFormat::Binary));
        let layout = file.udp[0].layout.clone().unwrap_or_default();
        assert!(layout_of(&layout).is_ok());
        assert_eq!(file.csv[0].path, PathBuf::from("amp-trace.csv"));
        assert!(
            toml::from_str::<BridgeFile>("comapre = \"follow\"").is_err(),
            "typos are refused"
        );
        let out: BridgeFile = toml::from_str(
            "watch_s = 5\n[[udp]]\ndirection = \"out\"\naddress = \"192.168.1.9:9871\"\n",
        )
        .expect("an output");
        assert_eq!(out.udp[0].direction, Direction::Out);
        assert_eq!(out.watch_s, Some(5.0));
    }

    #[test]
    fn the_tuning_guide_example_configuration_loads() {
        let guide = include_str!("../../../docs/tuning.md");
        let at = guide
            .find("Where the controller is, in `bridge.toml`:")
            .expect("the bridge.toml example in docs/tuning.md");
        let start = at + guide[at..].find("```toml\n").expect("its TOML") + 8;
        let end = start + guide[start..].find("```").expect("end of example");
        let file: BridgeFile = toml::from_str(&guide[start..end]).expect("valid bridge.toml");
        assert_eq!(file.udp[0].direction, Direction::Out);
        assert_eq!(
            file.udp[0].address,
            "192.168.1.20:9871".parse::<SocketAddr>().ok()
        );
        assert_eq!(
            (file.watch_s, file.ack_timeout_s, file.delay_ms),
            (Some(3.0), Some(1.0), Some(8.5))
        );
    }
}
