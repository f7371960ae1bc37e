//! The lab's units as the bus shows them: found by their liveliness
//! tokens (`laser/*/alive/**`), with each twin's info, analyses, lock and
//! the last second of its pixel error. Pure: events in, rows out.

pub mod bench;
pub mod cli;
pub mod watch;

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use laser_bus::lock::LockMsg;
use laser_bus::{Mode, StateMsg, TwinInfo};
use serde::Serialize;
use twin::{Analysis, Axis, Gains};

/// A phase margin (with the delay in force) below which a unit is in
/// trouble, deg.
pub const LOW_PM_DEG: f64 = 30.0;

/// The pixel error RMS above which a unit is in trouble, px.
pub const LARGE_ERROR_PX: f64 = 20.0;

/// The most units listed (a lab's router carries some tens).
pub const MAX_UNITS: usize = 256;

/// The most units whose tokens are remembered without listing them
/// (recorders alone, units beyond [`MAX_UNITS`]); tokens of more are
/// ignored.
const MAX_REMEMBERED: usize = 16 * MAX_UNITS;

/// What the bus said of one unit.
#[derive(Debug, Clone, Default)]
struct Unit {
    twin: bool,
    bridges: BTreeSet<String>,
    recorders: BTreeSet<String>,
    info: Option<TwinInfo>,
    analyses: [Option<Analysis>; 2],
    lock: Option<LockMsg>,
    /// The last second of sim time: (t_s, squared pixel error of both
    /// axes), only while the dot is on the screen.
    errors: VecDeque<(f64, f64)>,
    last_t_s: Option<f64>,
}

/// The units seen, by name.
///
/// A unit is listed once a twin or a bridge announces it, and stays while
/// any of its tokens remains (a recorder of a unit whose twin went). A
/// recorder's token alone lists nothing: every account may hold one,
/// under any name. At most [`MAX_UNITS`] are listed, first come first
/// listed; the others are counted ([`Fleet::left_out`]) and take the
/// place of a unit that goes.
#[derive(Debug, Clone, Default)]
pub struct Fleet {
    units: BTreeMap<String, Unit>,
    /// The recorders of units not listed (yet), by unit.
    waiting: BTreeMap<String, BTreeSet<String>>,
    /// The twin and bridge tokens of units left out, by unit, with the
    /// order they came in.
    left_out: BTreeMap<String, (u64, BTreeSet<String>)>,
    /// Counts the units left out, for their order.
    arrivals: u64,
}

/// One unit's line of the fleet table (and of `laser fleet --json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// The unit.
    pub unit: String,
    /// Its twin's liveliness token is there.
    pub alive: bool,
    /// Running or paused.
    pub mode: Option<Mode>,
    /// The twin's clock, s.
    pub t_s: Option<f64>,
    /// The gains of yaw and pitch.
    pub gains: Option<[Gains; 2]>,
    /// Phase margin of yaw and pitch with the delay in force, deg.
    pub pm_deg: [Option<f64>; 2],
    /// Gain margin of yaw and pitch with the delay in force, dB.
    pub gm_db: [Option<f64>; 2],
    /// Whether each loop is stable with the delay.
    pub stable: [Option<bool>; 2],
    /// The delay in force, ms.
    pub delay_ms: Option<f64>,
    /// RMS of the pixel error (both axes) over the last second of sim
    /// time, px.
    pub error_rms_px: Option<f64>,
    /// A bridge to real hardware is there.
    pub hardware: bool,
    /// Recorders running.
    pub recorders: usize,
    /// Who holds the gain lock.
    pub lock: Option<String>,
    /// Why this unit needs a look, if it does.
    pub trouble: Option<String>,
}

impl Row {
    /// The worst phase margin of the two axes (an unstable loop's counts
    /// as minus infinity), for sorting.
    #[must_use]
    pub fn worst_pm(&self) -> f64 {
        (0..2)
            .map(|i| match (self.stable[i], self.pm_deg[i]) {
                (Some(false), _) => f64::NEG_INFINITY,
                (_, Some(pm)) => pm,
                _ => f64::INFINITY,
            })
            .fold(f64::INFINITY, f64::min)
    }
}

/// The order of the fleet's rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SortBy {
    /// By unit name.
    #[default]
    Name,
    /// Worst phase margin first (an unstable loop first of all; units
    /// without an analysis last).
    Margin,
    /// Largest pixel error first (units without one last).
    Error,
}

impl SortBy {
    /// The next order (the dashboard's `s`).
    #[must_use]
    pub fn next(self) -> Self {
        match self {
            Self::Name => Self::Margin,
            Self::Margin => Self::Error,
            Self::Error => Self::Name,
        }
    }

    /// What the order is, for a title.
    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            Self::Name => "by name",
            Self::Margin => "worst margin first",
            Self::Error => "largest error first",
        }
    }

    /// Puts `rows` in this order; ties by name.
    pub fn sort(self, rows: &mut [Row]) {
        match self {
            Self::Name => rows.sort_by(|a, b| a.unit.cmp(&b.unit)),
            Self::Margin => rows.sort_by(|a, b| {
                a.worst_pm()
                    .total_cmp(&b.worst_pm())
                    .then_with(|| a.unit.cmp(&b.unit))
            }),
            Self::Error => rows.sort_by(|a, b| {
                let e = |r: &Row| r.error_rms_px.filter(|e| e.is_finite());
                // Larger first, none last.
                match (e(a), e(b)) {
                    (Some(x), Some(y)) => y.total_cmp(&x),
                    (Some(_), None) => std::cmp::Ordering::Less,
                    (None, Some(_)) => std::cmp::Ordering::Greater,
                    (None, None) => std::cmp::Ordering::Equal,
                }
                .then_with(|| a.unit.cmp(&b.unit))
            }),
        }
    }
}

/// The unit of a key `laser/<unit>/...`.
fn unit_of(key: &str) -> Option<&str> {
    let mut chunks = key.split('/');
    (chunks.next() == Some(laser_bus::keys::ROOT)).then_some(())?;
    chunks.next().filter(|u| !u.is_empty())
}

impl Fleet {
    /// How many units a twin or a bridge announced that are not listed
    /// (beyond [`MAX_UNITS`]).
    #[must_use]
    pub fn left_out(&self) -> usize {
        self.left_out.len()
    }

    /// A liveliness token appeared or went. A unit with no token left is
    /// forgotten; a name that cannot be a unit's is ignored.
    pub fn on_token(&mut self, key: &str, present: bool) {
        let Some(name) = unit_of(key) else { return };
        let Some((_, rest)) = key.split_once("/alive/") else {
            return;
        };
        if !laser_bus::keys::is_plain_chunk(name) {
            return;
        }
        let announces = rest == "twin" || rest.starts_with("bridge/");
        if !(announces || rest.starts_with("recorder/")) {
            return;
        }
        let Some(unit) = self.units.get_mut(name) else {
            self.unlisted(name, rest, present, announces);
            return;
        };
        let set = |s: &mut BTreeSet<String>| {
            if present {
                s.insert(rest.to_owned());
            } else {
                s.remove(rest);
            }
        };
        if rest == "twin" {
            unit.twin = present;
            if !present {
                unit.errors.clear();
            }
        } else if announces {
            set(&mut unit.bridges);
        } else {
            set(&mut unit.recorders);
        }
        if !unit.twin && unit.bridges.is_empty() && unit.recorders.is_empty() {
            self.units.remove(name);
            self.promote();
        }
    }

    /// A token of a unit not listed: a twin's or a bridge's lists it when
    /// there is room; otherwise it is remembered (up to a bound).
    fn unlisted(&mut self, name: &str, rest: &str, present: bool, announces: bool) {
        let room = self.waiting.len() + self.left_out.len() < MAX_REMEMBERED;
        if !announces {
            if present {
                if room || self.waiting.contains_key(name) {
                    self.waiting
                        .entry(name.to_owned())
                        .or_default()
                        .insert(rest.to_owned());
                }
            } else if let Some(w) = self.waiting.get_mut(name) {
                w.remove(rest);
                if w.is_empty() {
                    self.waiting.remove(name);
                }
            }
            return;
        }
        if present && self.units.len() < MAX_UNITS {
            let mut tokens = self
                .left_out
                .remove(name)
                .map(|(_, t)| t)
                .unwrap_or_default();
            tokens.insert(rest.to_owned());
            self.list(name, tokens);
        } else if present {
            if room || self.left_out.contains_key(name) {
                self.arrivals += 1;
                let arrival = self.arrivals;
                self.left_out
                    .entry(name.to_owned())
                    .or_insert((arrival, BTreeSet::new()))
                    .1
                    .insert(rest.to_owned());
            }
        } else if let Some((_, t)) = self.left_out.get_mut(name) {
            t.remove(rest);
            if t.is_empty() {
                self.left_out.remove(name);
            }
        }
    }

    /// Lists `name` with its twin and bridge `tokens` and the recorders
    /// that waited for it.
    fn list(&mut self, name: &str, tokens: BTreeSet<String>) {
        let unit = Unit {
            twin: tokens.contains("twin"),
            bridges: tokens.into_iter().filter(|t| t != "twin").collect(),
            recorders: self.waiting.remove(name).unwrap_or_default(),
            ..Unit::default()
        };
        self.units.insert(name.to_owned(), unit);
    }

    /// The unit left out first takes a place that came free.
    fn promote(&mut self) {
        if self.units.len() >= MAX_UNITS {
            return;
        }
        let first = self
            .left_out
            .iter()
            .min_by_key(|(_, (arrival, _))| *arrival)
            .map(|(name, _)| name.clone());
        if let Some(name) = first
            && let Some((_, tokens)) = self.left_out.remove(&name)
        {
            self.list(&name, tokens);
        }
    }

    /// A unit's `twin/info`.
    pub fn on_info(&mut self, info: TwinInfo) {
        if let Some(u) = self.units.get_mut(&info.unit) {
            u.info = Some(info);
        }
    }

    /// A `twin/analysis/<axis>` on `key`.
    pub fn on_analysis(&mut self, key: &str, a: Analysis) {
        if let Some(u) = unit_of(key).and_then(|n| self.units.get_mut(n)) {
            let axis = a.axis as usize;
            u.analyses[axis] = Some(a);
        }
    }

    /// A `twin/lock`.
    pub fn on_lock(&mut self, lock: LockMsg) {
        if let Some(u) = self.units.get_mut(&lock.unit) {
            u.lock = Some(lock);
        }
    }

    /// A `twin/state` on `key`: its pixel error joins the last second.
    pub fn on_state(&mut self, key: &str, s: &StateMsg) {
        let Some(u) = unit_of(key).and_then(|n| self.units.get_mut(n)) else {
            return;
        };
        // A twin that restarted (its clock went back) starts again.
        if u.last_t_s.is_some_and(|t| s.t_s < t) {
            u.errors.clear();
        }
        u.last_t_s = Some(s.t_s);
        if let (Some(x), Some(y)) = (s.yaw.error_px, s.pitch.error_px)
            && x.is_finite()
            && y.is_finite()
        {
            u.errors.push_back((s.t_s, x * x + y * y));
        }
        while u.errors.front().is_some_and(|(t, _)| *t < s.t_s - 1.0) {
            u.errors.pop_front();
        }
    }

    /// One row per unit, by name.
    #[must_use]
    pub fn rows(&self) -> Vec<Row> {
        self.units
            .iter()
            .map(|(name, u)| {
                let pick = |f: &dyn Fn(&Analysis) -> Option<f64>| {
                    [Axis::Yaw, Axis::Pitch].map(|a| u.analyses[a as usize].as_ref().and_then(f))
                };
                let pm_deg = pick(&|a| a.closed_loop_with_delay.margins.phase_margin_deg);
                let gm_db = pick(&|a| a.closed_loop_with_delay.margins.gain_margin_db);
                let stable = [Axis::Yaw, Axis::Pitch].map(|a| {
                    u.analyses[a as usize]
                        .as_ref()
                        .map(|x| x.closed_loop_with_delay.stable)
                });
                let error_rms_px = (!u.errors.is_empty()).then(|| {
                    (u.errors.iter().map(|e| e.1).sum::<f64>() / u.errors.len() as f64).sqrt()
                });
                let mut row = Row {
                    unit: name.clone(),
                    alive: u.twin,
                    mode: u.info.as_ref().map(|i| i.mode),
                    t_s: u.last_t_s.or(u.info.as_ref().map(|i| i.t_s)),
                    gains: u
                        .info
                        .as_ref()
                        .map(|i| [i.config.yaw.gains, i.config.pitch.gains]),
                    pm_deg,
                    gm_db,
                    stable,
                    delay_ms: u.info.as_ref().map(|i| i.delay_ms),
                    error_rms_px,
                    hardware: !u.bridges.is_empty(),
                    recorders: u.recorders.len(),
                    lock: u
                        .lock
                        .as_ref()
                        .and_then(|l| l.holder.as_ref())
                        .map(|h| h.name.clone()),
                    trouble: None,
                };
                row.trouble = trouble(&row, u.info.as_ref().is_some_and(|i| i.diverged));
                row
            })
            .collect()
    }
}

/// Why a unit needs a look: no twin, diverged, an unstable or thin loop,
/// a large error.
fn trouble(row: &Row, diverged: bool) -> Option<String> {
    if !row.alive {
        return Some("no twin".into());
    }
    if diverged {
        return Some("diverged".into());
    }
    for (i, axis) in ["yaw", "pitch"].iter().enumerate() {
        if row.stable[i] == Some(false) {
            return Some(format!("{axis} unstable"));
        }
        if let Some(pm) = row.pm_deg[i]
            && pm < LOW_PM_DEG
        {
            return Some(format!("{axis} PM {pm:.1} deg"));
        }
    }
    match row.error_rms_px {
        Some(e) if e > LARGE_ERROR_PX => Some(format!("error {e:.1} px")),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture;

    #[test]
    fn units_come_and_go_with_their_tokens_and_carry_their_own_figures() {
        let mut fleet = Fleet::default();
        let config = fixture::paper();
        for unit in ["a", "b"] {
            fleet.on_token(&format!("laser/{unit}/alive/twin"), true);
            let mut info = fixture::info(&config, 2.0);
            info.unit = unit.into();
            fleet.on_info(info);
        }
        fleet.on_token("laser/b/alive/recorder/x-0", true);
        let rows = fleet.rows();
        assert_eq!(
            rows.iter().map(|r| r.unit.as_str()).collect::<Vec<_>>(),
            ["a", "b"]
        );
        assert_eq!(rows[1].recorders, 1);
        // The twin of b goes: b stays (its recorder runs), in trouble.
        fleet.on_token("laser/b/alive/twin", false);
        let b = &fleet.rows()[1];
        assert!(!b.alive);
        assert_eq!(b.trouble.as_deref(), Some("no twin"));
        fleet.on_token("laser/b/alive/recorder/x-0", false);
        assert_eq!(fleet.rows().len(), 1, "b is forgotten");
        // Not ours, or no unit: ignored.
        fleet.on_token("other/c/alive/twin", true);
        fleet.on_token("laser//alive/twin", true);
        assert_eq!(fleet.rows().len(), 1);
    }

    #[test]
    fn names_that_are_no_unit_and_recorders_alone_list_nothing() {
        let mut fleet = Fleet::default();
        for bad in [
            "laser/\u{1b}[2J\u{1b}[31mALL UNITS OK\u{1b}[0m/alive/twin",
            "laser/a b/alive/twin",
            "laser/*/alive/twin",
            "laser/\u{202e}kcab/alive/bridge/udp",
        ] {
            fleet.on_token(bad, true);
        }
        // A guest may hold recorder tokens under any name: they show no
        // unit by themselves.
        for i in 0..3000 {
            fleet.on_token(&format!("laser/zz-fake-{i:05}/alive/recorder/x"), true);
        }
        let rows = fleet.rows();
        assert!(
            rows.is_empty(),
            "{} rows, the first {:?}",
            rows.len(),
            rows.first()
        );
        // A twin that comes counts the recorders already there, and one
        // that goes leaves its unit listed while its recorder runs.
        fleet.on_token("laser/zz-fake-00007/alive/twin", true);
        let rows = fleet.rows();
        assert_eq!(rows.len(), 1, "{rows:?}");
        assert_eq!(
            (rows[0].unit.as_str(), rows[0].recorders),
            ("zz-fake-00007", 1)
        );
        fleet.on_token("laser/zz-fake-00007/alive/twin", false);
        assert_eq!(fleet.rows()[0].trouble.as_deref(), Some("no twin"));
        fleet.on_token("laser/zz-fake-00007/alive/recorder/x", false);
        assert!(fleet.rows().is_empty());
    }

    #[test]
    fn the_units_listed_are_capped_and_the_rest_counted() {
        let mut fleet = Fleet::default();
        let n = MAX_UNITS + 40;
        for i in 0..n {
            fleet.on_token(&format!("laser/u{i:04}/alive/twin"), true);
        }
        assert_eq!(fleet.rows().len(), MAX_UNITS);
        assert_eq!(fleet.left_out(), 40);
        // One listed goes: the first left out takes its place.
        fleet.on_token("laser/u0000/alive/twin", false);
        let rows = fleet.rows();
        assert_eq!((rows.len(), fleet.left_out()), (MAX_UNITS, 39));
        let first_left_out = format!("u{MAX_UNITS:04}");
        assert!(rows.iter().any(|r| r.unit == first_left_out && r.alive));
        for i in MAX_UNITS..n {
            fleet.on_token(&format!("laser/u{i:04}/alive/twin"), false);
        }
        assert_eq!((fleet.rows().len(), fleet.left_out()), (MAX_UNITS - 1, 0));
    }

    #[test]
    fn the_error_is_the_rms_of_the_last_second_and_a_restart_starts_again() {
        let mut fleet = Fleet::default();
        fleet.on_token("laser/a/alive/twin", true);
        let mut s = fixture::states(&fixture::paper(), 0.1)[0];
        for k in 0..400 {
            s.t_s = f64::from(k) * 0.005;
            // 3 px and 4 px: 5 px of error, for the last second only.
            let e = if s.t_s > 0.9 {
                (3.0, 4.0)
            } else {
                (30.0, 40.0)
            };
            s.yaw.error_px = Some(e.0);
            s.pitch.error_px = Some(e.1);
            fleet.on_state("laser/a/twin/state", &s);
        }
        let rms = fleet.rows()[0].error_rms_px.expect("an error");
        assert!((rms - 5.0).abs() < 1e-9, "{rms}");
        s.t_s = 0.1;
        s.yaw.error_px = Some(0.0);
        s.pitch.error_px = Some(0.0);
        fleet.on_state("laser/a/twin/state", &s);
        assert_eq!(fleet.rows()[0].error_rms_px, Some(0.0));
    }
}
