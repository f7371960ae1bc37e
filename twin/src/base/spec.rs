//! The spec syntax of a base profile, one for the command line, the
//! `[base]` table and the bus:
//!
//! - `still`
//! - `sine:axis=z,f=2,deg=1`: the base's attitude about its z axis, 1 deg
//!   at 2 Hz (z is yaw, y is pitch, x is roll)
//! - `sines:axis=z,f=1;3,deg=0.5;0.2`: a sum of sines (up to 8)
//! - `random:axis=y,lo=1,hi=20,rms_dps=1,seed=3`: band-limited random
//!   rates, flat from `lo` to `hi` Hz, `rms_dps` deg/s RMS
//! - `imu`: the rates an IMU on the platform publishes on `hw/imu`, live
//!   (the twin only)
//! - `csv:FILE`: measured rates, rows `t_s,p,q,r` in rad/s (the command
//!   line only: a file is read by the process, not by the model)

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::{BaseAxis, BaseMotion, MAX_SINES, Sine};

/// Why a spec cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpecError {
    /// Not one of the kinds.
    #[error(
        "`{0}`: a base profile is still, sine:axis=z,f=2,deg=1, sines:axis=z,f=1;3,deg=0.5;0.2, \
         random:axis=y,lo=1,hi=20,rms_dps=1,seed=3, imu or csv:FILE"
    )]
    Kind(String),
    /// A field that is missing, unknown, repeated or not a number.
    #[error("`{spec}`: {why}")]
    Field {
        /// The whole spec.
        spec: String,
        /// What is wrong.
        why: String,
    },
    /// A measured series that cannot be used.
    #[error("base series: {0}")]
    Series(String),
}

/// A spec: a profile, or a file of measured rates to read.
#[derive(Debug, Clone, PartialEq)]
pub enum BaseSpec {
    /// A profile.
    Motion(BaseMotion),
    /// `csv:FILE`.
    Csv(String),
}

impl FromStr for BaseSpec {
    type Err = SpecError;

    fn from_str(s: &str) -> Result<Self, SpecError> {
        let s = s.trim();
        if let Some(path) = s.strip_prefix("csv:") {
            if path.is_empty() {
                return Err(field(s, "csv: needs a file name"));
            }
            return Ok(BaseSpec::Csv(path.to_owned()));
        }
        s.parse::<BaseMotion>().map(BaseSpec::Motion)
    }
}

fn field(spec: &str, why: impl Into<String>) -> SpecError {
    SpecError::Field {
        spec: spec.to_owned(),
        why: why.into(),
    }
}

/// `key=value` pairs, each key once and known.
fn pairs<'a>(
    spec: &str,
    body: &'a str,
    known: &[&str],
) -> Result<Vec<(&'a str, &'a str)>, SpecError> {
    let mut out: Vec<(&str, &str)> = Vec::new();
    for part in body.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let Some((k, v)) = part.split_once('=') else {
            return Err(field(spec, format!("`{part}` is not key=value")));
        };
        let (k, v) = (k.trim(), v.trim());
        if !known.contains(&k) {
            return Err(field(
                spec,
                format!("unknown field `{k}` (expected {})", known.join(", ")),
            ));
        }
        if out.iter().any(|(o, _)| *o == k) {
            return Err(field(spec, format!("`{k}` given twice")));
        }
        out.push((k, v));
    }
    Ok(out)
}

fn number(spec: &str, key: &str, v: &str) -> Result<f64, SpecError> {
    v.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| field(spec, format!("{key} = `{v}` is not a finite number")))
}

fn get<'a>(spec: &str, p: &[(&str, &'a str)], key: &str) -> Result<&'a str, SpecError> {
    p.iter()
        .find(|(k, _)| *k == key)
        .map(|(_, v)| *v)
        .ok_or_else(|| field(spec, format!("missing `{key}`")))
}

fn axis(spec: &str, p: &[(&str, &str)]) -> Result<BaseAxis, SpecError> {
    match get(spec, p, "axis")? {
        "x" => Ok(BaseAxis::X),
        "y" => Ok(BaseAxis::Y),
        "z" => Ok(BaseAxis::Z),
        other => Err(field(spec, format!("axis = `{other}`: x, y or z"))),
    }
}

impl FromStr for BaseMotion {
    type Err = SpecError;

    fn from_str(s: &str) -> Result<Self, SpecError> {
        let s = s.trim();
        let (kind, body) = s.split_once(':').unwrap_or((s, ""));
        let motion = match kind {
            "csv" => {
                return Err(field(
                    s,
                    "a measured series is for laser simulate --base csv:FILE; here give a profile",
                ));
            }
            "still" if body.is_empty() => BaseMotion::Still,
            "imu" if body.is_empty() => BaseMotion::Imu,
            "sine" | "sines" => {
                let p = pairs(s, body, &["axis", "f", "deg"])?;
                let list = |key: &str| -> Result<Vec<f64>, SpecError> {
                    get(s, &p, key)?
                        .split(';')
                        .map(|v| number(s, key, v.trim()))
                        .collect()
                };
                let (f, deg) = (list("f")?, list("deg")?);
                if f.len() != deg.len() {
                    return Err(field(
                        s,
                        format!("{} frequencies but {} amplitudes", f.len(), deg.len()),
                    ));
                }
                if kind == "sine" && f.len() != 1 {
                    return Err(field(s, "sine takes one f and one deg (sines: for more)"));
                }
                if f.len() > MAX_SINES {
                    return Err(field(s, format!("{} sines: at most {MAX_SINES}", f.len())));
                }
                let mut parts = [Sine { hz: 0.0, deg: 0.0 }; MAX_SINES];
                for (k, (hz, deg)) in f.iter().zip(&deg).enumerate() {
                    parts[k] = Sine { hz: *hz, deg: *deg };
                }
                BaseMotion::Sines {
                    axis: axis(s, &p)?,
                    count: f.len(),
                    parts,
                }
            }
            "random" => {
                let p = pairs(s, body, &["axis", "lo", "hi", "rms_dps", "seed"])?;
                let seed = match p.iter().find(|(k, _)| *k == "seed") {
                    None => 1,
                    Some((_, v)) => v
                        .parse::<u64>()
                        .map_err(|_| field(s, format!("seed = `{v}`: a whole number")))?,
                };
                BaseMotion::Random {
                    axis: axis(s, &p)?,
                    lo_hz: number(s, "lo", get(s, &p, "lo")?)?,
                    hi_hz: number(s, "hi", get(s, &p, "hi")?)?,
                    rms_dps: number(s, "rms_dps", get(s, &p, "rms_dps")?)?,
                    seed,
                }
            }
            _ => return Err(SpecError::Kind(s.to_owned())),
        };
        motion.validate().map_err(|e| field(s, e.to_string()))?;
        Ok(motion)
    }
}

impl fmt::Display for BaseMotion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BaseMotion::Still => f.write_str("still"),
            BaseMotion::Imu => f.write_str("imu"),
            BaseMotion::Sines { axis, count, parts } => {
                let parts = &parts[..(*count).min(MAX_SINES)];
                let join = |g: fn(&Sine) -> f64| {
                    parts
                        .iter()
                        .map(|s| g(s).to_string())
                        .collect::<Vec<_>>()
                        .join(";")
                };
                let kind = if parts.len() == 1 { "sine" } else { "sines" };
                write!(
                    f,
                    "{kind}:axis={axis},f={},deg={}",
                    join(|s| s.hz),
                    join(|s| s.deg)
                )
            }
            BaseMotion::Random {
                axis,
                lo_hz,
                hi_hz,
                rms_dps,
                seed,
            } => write!(
                f,
                "random:axis={axis},lo={lo_hz},hi={hi_hz},rms_dps={rms_dps},seed={seed}"
            ),
        }
    }
}

impl Serialize for BaseMotion {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for BaseMotion {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        if text.trim().starts_with("csv:") {
            return Err(serde::de::Error::custom(
                "csv: profiles are read by the process: give them on the command line \
                 (--base csv:FILE)",
            ));
        }
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl schemars::JsonSchema for BaseMotion {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "BaseMotion".into()
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "description": "A base profile: still, sine:axis=z,f=2,deg=1, \
                sines:axis=z,f=1;3,deg=0.5;0.2 or random:axis=y,lo=1,hi=20,rms_dps=1,seed=3"
        })
    }
}
