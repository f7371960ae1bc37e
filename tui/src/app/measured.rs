//! What the dashboard keeps of a measured frequency response
//! (`twin/frf/<axis>`, as `laser frf --publish` puts it): the loop's
//! points and the margins read off them.

use serde::Deserialize;
use twin::Axis;

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct OpenPoint {
    mag_db: f64,
    phase_deg: f64,
    #[serde(default)]
    coherence: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct LineIn {
    freq_hz: f64,
    open: OpenPoint,
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize)]
struct MarginsIn {
    #[serde(default)]
    phase_margin_deg: Option<f64>,
    #[serde(default)]
    crossover_hz: Option<f64>,
    #[serde(default)]
    gain_margin_db: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct ExciteIn {
    seq: u64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
struct FrfIn {
    axis: Axis,
    #[serde(default)]
    gains: Option<twin::Gains>,
    source: String,
    excite: ExciteIn,
    lines: Vec<LineIn>,
    #[serde(default)]
    measured: MarginsIn,
}

/// A measured loop, to draw over the model's Bode plot.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "FrfIn")]
pub struct MeasuredLoop {
    /// The axis.
    pub axis: Axis,
    /// `twin` or `hw`.
    pub source: String,
    /// The excitation it was measured with.
    pub excite: u64,
    /// `(freq_hz, mag_db, phase_deg)` of the loop at each line with
    /// enough coherence.
    pub points: Vec<(f64, f64, f64)>,
    /// Phase margin read off the points, deg.
    pub phase_margin_deg: Option<f64>,
    /// Its crossover, Hz.
    pub crossover_hz: Option<f64>,
    /// Gain margin, dB.
    pub gain_margin_db: Option<f64>,
    /// The gains it was measured with.
    pub gains: Option<twin::Gains>,
}

impl TryFrom<FrfIn> for MeasuredLoop {
    type Error = String;

    fn try_from(f: FrfIn) -> Result<Self, String> {
        let points: Vec<(f64, f64, f64)> = f
            .lines
            .iter()
            .filter(|l| {
                l.open
                    .coherence
                    .is_none_or(|c| c >= twin::frf::MIN_COHERENCE)
            })
            .map(|l| (l.freq_hz, l.open.mag_db, l.open.phase_deg))
            .filter(|(f, m, p)| f.is_finite() && *f > 0.0 && m.is_finite() && p.is_finite())
            .collect();
        if points.is_empty() {
            return Err("a measured response without a usable line".into());
        }
        Ok(Self {
            axis: f.axis,
            source: f.source,
            excite: f.excite.seq,
            points,
            phase_margin_deg: f.measured.phase_margin_deg.filter(|v| v.is_finite()),
            crossover_hz: f.measured.crossover_hz.filter(|v| v.is_finite()),
            gain_margin_db: f.measured.gain_margin_db.filter(|v| v.is_finite()),
            gains: f.gains,
        })
    }
}
