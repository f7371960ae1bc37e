//! The fuzz targets: every decoder of outside data and the twin's command
//! handling, each fed arbitrary bytes and checked for the properties any
//! input must keep. A panic or a failed assertion is a finding.
//!
//! Shared by the cargo-fuzz targets (`fuzz_targets/*.rs`) and by the
//! corpus run of the ordinary test suite (`tests/fuzz_corpus.rs`), so both
//! check the same things. Only the pure cores are used (no bus, no files),
//! so the targets build without the crates' `app` feature.
//!
//! Properties, for every target:
//! - nothing panics;
//! - a refusal says why: a non-empty message, bounded by the input's size;
//! - what is accepted is finite and within the ranges the decoder checks;
//! - nothing allocates without bound (libFuzzer's `-malloc_limit_mb`).

use std::time::Duration;

use bridge::decode::{self, FULL_LAYOUT, Layout, Sample};
use bridge::{Refusal, Source};
use laser_bus::{
    AimRequest, Command, GainsRequest, MAX_STEP_ONCE, ParamsRequest, RunAction, RunRequest,
    StepRequest, parse_request,
};
use recordings::read::{End, Recording, Stream};
use recordings::validate::{ValidateOptions, validate};
use twin::sim::{Sim, Timing};
use twin::{Axis, Config};

/// A fuzz target: arbitrary bytes in, a panic when a property breaks.
pub(super) type Target = fn(&[u8]);

/// Every target, by the name of its corpus directory.
pub(super) const TARGETS: [(&str, Target); 5] = [
    ("bridge_json", bridge_json),
    ("bridge_binary", bridge_binary),
    ("bridge_csv", bridge_csv),
    ("twin_request", twin_request),
    ("recordings_mcap", recordings_mcap),
];

/// A refusal's message: not empty, and bounded: at most 1 KiB beyond the
/// input's size (an error never echoes a flood; a number in it may be
/// written out in full, some 300 digits).
fn assert_reason(why: &str, input_len: usize) {
    assert!(!why.trim().is_empty(), "a refusal without a reason");
    assert!(
        why.len() <= 1024 + 2 * input_len,
        "a refusal of {} bytes for {input_len} bytes of input",
        why.len()
    );
}

/// A decoded sample is finite, and a camera frame has a position exactly
/// when it found the dot.
fn assert_sample(s: &Sample) {
    assert!(
        s.check().is_ok(),
        "an accepted sample does not check: {s:?}"
    );
    match s {
        Sample::Amp(_, a) => {
            for v in [a.t_s, a.v_cmd, a.v_out, a.current_a, a.omega_rad_s] {
                assert!(v.is_finite(), "{s:?}");
            }
        }
        Sample::Camera(c) => {
            assert!(c.t_s.is_finite(), "{s:?}");
            assert_eq!(c.found, c.x_px.is_some(), "{s:?}");
            assert_eq!(c.found, c.y_px.is_some(), "{s:?}");
            for v in [c.x_px, c.y_px].into_iter().flatten() {
                assert!(v.is_finite(), "{s:?}");
            }
        }
    }
}

/// One message's decoding: at most one sample per stream, each checked;
/// or a reason.
fn assert_decoded(r: &Result<Vec<Sample>, decode::DecodeError>, input_len: usize) {
    match r {
        Ok(samples) => {
            assert!(samples.len() <= 3, "{samples:?}");
            for s in samples {
                assert_sample(s);
            }
            let mut streams: Vec<usize> = samples.iter().map(Sample::stream).collect();
            streams.dedup();
            assert_eq!(
                streams.len(),
                samples.len(),
                "one stream twice: {samples:?}"
            );
        }
        Err(e) => assert_reason(&e.to_string(), input_len),
    }
}

/// Messages fed in order to one source, as the bridge does with each
/// input: an accepted sample is after the last accepted one of its stream
/// unless the source says its clock restarted; a refusal says why.
struct Ordered {
    source: Source,
    last: [Option<f64>; 3],
    k: u64,
}

impl Ordered {
    fn new() -> Self {
        Self {
            // No rate limit to speak of: every message is decoded.
            source: Source::new("fuzz", Duration::from_secs(1), 1e12),
            last: [None; 3],
            k: 0,
        }
    }

    fn take(
        &mut self,
        input_len: usize,
        decode: impl FnOnce() -> Result<Vec<Sample>, decode::DecodeError>,
    ) {
        self.k += 1;
        let now = Duration::from_millis(self.k);
        match self.source.take(now, decode) {
            Ok(a) => {
                if a.restarted {
                    self.last = [None; 3];
                }
                for s in &a.samples {
                    assert_sample(s);
                    if let Some(prev) = self.last[s.stream()] {
                        assert!(s.t_s() > prev, "{} accepted after {prev}", s.t_s());
                    }
                }
                for s in &a.samples {
                    self.last[s.stream()] = Some(s.t_s());
                }
            }
            Err(Refusal::Flood) => panic!("a flood at 1 kHz with a limit of 1e12 Hz"),
            Err(why) => assert_reason(&why.to_string(), input_len),
        }
    }
}

/// Splits off the first line: (the line, the rest).
fn first_line(data: &[u8]) -> (&[u8], &[u8]) {
    match data.iter().position(|b| *b == b'\n') {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[]),
    }
}

/// A UDP JSON datagram, and the same bytes as a `hw/amp/<axis>` or
/// `hw/camera` bus payload; then its lines as datagrams of one source.
pub(super) fn bridge_json(data: &[u8]) {
    assert_decoded(&decode::json_line(data).map(|s| vec![s]), data.len());
    for axis in Axis::ALL {
        let r = decode::bus_amp(axis, data);
        if let Ok(Sample::Amp(a, _)) = &r {
            assert_eq!(*a, axis);
        }
        assert_decoded(&r.map(|s| vec![s]), data.len());
    }
    assert_decoded(&decode::bus_camera(data).map(|s| vec![s]), data.len());
    let mut source = Ordered::new();
    for line in data.split(|b| *b == b'\n') {
        source.take(line.len(), || decode::json_line(line).map(|s| vec![s]));
    }
}

/// A packed little-endian f64 frame: the first line is the layout (field
/// names split on commas, as in the configuration; empty: the full
/// layout), the rest is the frame, then the rest cut into frames of the
/// layout's size as datagrams of one source.
pub(super) fn bridge_binary(data: &[u8]) {
    let (header, frame) = first_line(data);
    let Ok(header) = std::str::from_utf8(header) else {
        return;
    };
    let layout = if header.trim().is_empty() {
        Layout::new(&FULL_LAYOUT)
    } else {
        Layout::new(&header.split(',').collect::<Vec<_>>())
    };
    let layout = match layout {
        Ok(l) => l,
        Err(why) => return assert_reason(&why, header.len()),
    };
    assert_decoded(&layout.binary(frame), frame.len());
    if layout.is_empty() {
        return;
    }
    let mut source = Ordered::new();
    for chunk in frame.chunks(8 * layout.len()) {
        source.take(chunk.len(), || layout.binary(chunk));
    }
}

/// A CSV trace read as the bridge reads one: its header is the layout,
/// every other non-empty line a row, the rows fed in order to one source.
pub(super) fn bridge_csv(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let Some(header) = lines.next() else {
        return;
    };
    let layout = match Layout::new(&header.split(',').collect::<Vec<_>>()) {
        Ok(l) => l,
        Err(why) => return assert_reason(&why, header.len()),
    };
    let mut source = Ordered::new();
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let r = layout.text(&cells);
        assert_decoded(&r, line.len());
        source.take(line.len(), || r);
    }
}

/// The paper's parameters and a twin at rest with them.
fn paper() -> &'static (Config, Sim) {
    static PAPER: std::sync::OnceLock<(Config, Sim)> = std::sync::OnceLock::new();
    PAPER.get_or_init(|| {
        let config = Config::from_toml(twin::params::PAPER_TOML, "paper").expect("paper.toml");
        let sim = Sim::new(&config).expect("the paper's parameters");
        (config, sim)
    })
}

/// The analysis the command server publishes for one axis: the exact
/// sampled loop, or the equivalent delay when that cannot be had. Its
/// numbers may be infinite (no crossover: an infinite margin), but it
/// always encodes as JSON.
fn analyze(axis: Axis, config: &Config, timing: &Timing) -> Result<(), String> {
    let c = config.axis(axis);
    let a = twin::model::analyze_timed(axis, &c.plant, &c.gains, timing).or_else(|_| {
        let delay_ms = timing.equivalent_delay_ms().min(twin::model::MAX_DELAY_MS);
        twin::analyze(axis, &c.plant, &c.gains, delay_ms)
            .map_err(|e| format!("cannot analyse the {axis} axis: {e}"))
    })?;
    assert_eq!(a.axis, axis);
    assert!(
        serde_json::to_string(&a).is_ok(),
        "an analysis that cannot be encoded"
    );
    Ok(())
}

/// The sampling of a twin that was built: finite and positive steps.
fn assert_timing(t: &Timing) {
    assert!(t.plant_dt_s.is_finite() && t.plant_dt_s > 0.0, "{t:?}");
    assert!(t.controller_every >= 1 && t.camera_every >= 1, "{t:?}");
    assert!(t.noise_px.is_finite() && t.noise_px >= 0.0, "{t:?}");
    assert!(t.equivalent_delay_ms().is_finite(), "{t:?}");
}

/// An aim point that was accepted is on the screen.
fn assert_on_screen(sim: &Sim, axis: Axis) {
    let aim = sim.aim_cm(axis);
    let size = sim.config().screen.size_cm;
    assert!(
        aim.is_finite() && (0.0..=size).contains(&aim),
        "{axis} aim {aim}"
    );
}

/// Moves the aim point of a trial twin as the loop does: both coordinates
/// checked before either changes.
fn move_aim(sim: &mut Sim, x_cm: Option<f64>, y_cm: Option<f64>) -> Result<(), String> {
    let before = (sim.aim_cm(Axis::Yaw), sim.aim_cm(Axis::Pitch));
    let mut trial = sim.clone();
    for (axis, v) in [(Axis::Yaw, x_cm), (Axis::Pitch, y_cm)] {
        if let Some(v) = v
            && let Err(e) = trial.set_aim(axis, v)
        {
            assert_eq!(
                before,
                (sim.aim_cm(Axis::Yaw), sim.aim_cm(Axis::Pitch)),
                "a refused aim point moved the aim"
            );
            return Err(e.to_string());
        }
    }
    *sim = trial;
    for axis in Axis::ALL {
        assert_on_screen(sim, axis);
    }
    Ok(())
}

/// One command's handling of its payload: `Err` is the refusal's reason.
type Handler = fn(Option<&[u8]>) -> Result<(), String>;

/// The twin's commands fuzzed, with their handlers. Each does what the
/// command server and the real-time loop do with one request, without
/// the bus: the payload read with `parse_request` (as every handler of
/// `twin_node::commands::Server` does), checked as the server checks it,
/// then applied to a twin as the loop applies it. The server itself needs
/// the `app` feature (Zenoh); these are its parsing and checking, with the
/// same public functions.
const COMMANDS: [(Command, Handler); 5] = [
    (Command::Gains, gains),
    (Command::Aim, aim),
    (Command::Step, step),
    (Command::Run, run),
    (Command::Params, params),
];

fn gains(payload: Option<&[u8]>) -> Result<(), String> {
    let (config, paper_sim) = paper();
    let r: GainsRequest =
        parse_request(payload, r#"{"axis": "yaw", "kp": 0.03}"#).map_err(|e| e.to_string())?;
    let gains = r.apply(config.axis(r.axis).gains);
    gains.validate().map_err(|e| e.to_string())?;
    for v in [gains.kp, gains.ki, gains.kd] {
        assert!(v.is_finite() && v >= 0.0, "{gains:?}");
    }
    assert!(gains.n > 0.0 && gains.n <= twin::params::MAX_N, "{gains:?}");
    let mut next = *config;
    next.axis_mut(r.axis).gains = gains;
    analyze(r.axis, &next, paper_sim.timing())?;
    let mut sim = paper_sim.clone();
    sim.set_gains(r.axis, gains).map_err(|e| e.to_string())?;
    sim.run(8);
    Ok(())
}

fn aim(payload: Option<&[u8]>) -> Result<(), String> {
    let r: AimRequest = parse_request(payload, r#"{"x_cm": 16.0}"#).map_err(|e| e.to_string())?;
    if r.x_cm.is_none() && r.y_cm.is_none() {
        return Err("give x_cm, y_cm or both".into());
    }
    move_aim(&mut paper().1.clone(), r.x_cm, r.y_cm)
}

fn step(payload: Option<&[u8]>) -> Result<(), String> {
    let r: StepRequest =
        parse_request(payload, r#"{"axis": "yaw", "step_cm": 1.0}"#).map_err(|e| e.to_string())?;
    let mut sim = paper().1.clone();
    let to = sim.aim_cm(r.axis) + r.step_cm;
    match r.axis {
        Axis::Yaw => move_aim(&mut sim, Some(to), None),
        Axis::Pitch => move_aim(&mut sim, None, Some(to)),
    }
}

fn run(payload: Option<&[u8]>) -> Result<(), String> {
    let r: RunRequest =
        parse_request(payload, r#"{"action": "pause"}"#).map_err(|e| e.to_string())?;
    let mut sim = paper().1.clone();
    match r.action {
        RunAction::Pause | RunAction::Resume => {}
        RunAction::Reset => sim.reset(),
        RunAction::StepOnce => {
            let n = r.steps.unwrap_or(1);
            let most = (MAX_STEP_ONCE / u64::from(sim.substeps().max(1))).max(1);
            if !(1..=most).contains(&n) {
                return Err(format!("steps = {n}: must be 1 to {most}"));
            }
            // The loop does all of them; a few show they go.
            let t0 = sim.time_s();
            sim.run(n.min(16));
            assert!(sim.time_s() > t0, "step_once did not advance time");
        }
    }
    Ok(())
}

fn params(payload: Option<&[u8]>) -> Result<(), String> {
    if payload.is_none_or(|p| p.iter().all(u8::is_ascii_whitespace)) {
        return Ok(());
    }
    let r: ParamsRequest =
        parse_request(payload, r#"{"toml": "<parameter file>"}"#).map_err(|e| e.to_string())?;
    let next = match (r.toml, r.config) {
        (Some(text), None) => Config::from_toml(&text, "cmd/params").map_err(|e| e.to_string())?,
        (None, Some(c)) => c,
        _ => return Err("give exactly one of `toml` and `config`".into()),
    };
    let built = Sim::new(&next).map_err(|e| e.to_string())?;
    assert!(
        next.validate().is_ok(),
        "a twin built from parameters that do not check"
    );
    assert_timing(built.timing());
    for axis in Axis::ALL {
        analyze(axis, &next, built.timing())?;
    }
    let mut sim = paper().1.clone();
    sim.restart_with(&next).map_err(|e| e.to_string())?;
    assert_eq!(sim.timing(), built.timing());
    sim.run(4);
    Ok(())
}

/// A request to the twin: the first line names the command (`gains`,
/// `aim`, `step`, `run`, `params`), the rest is the payload (none when
/// there is no rest).
pub(super) fn twin_request(data: &[u8]) {
    let (name, payload) = first_line(data);
    let Some((_, handle)) = COMMANDS
        .iter()
        .find(|(c, _)| c.name().as_bytes() == name.trim_ascii())
    else {
        return;
    };
    let payload = (name.len() < data.len()).then_some(payload);
    if let Err(why) = handle(payload) {
        assert_reason(&why, data.len());
    }
}

/// What a stream read: consistent counts and times, and a reason when it
/// is broken; messages no larger than a record may be.
fn read_all(mut stream: Stream<'_>, input_len: usize) -> Recording {
    let most = input_len.saturating_mul(64).clamp(1 << 20, 1 << 30);
    let mut n = 0u64;
    while let Some(m) = stream.next_message() {
        n += 1;
        assert!(m.data.len() <= most, "a message of {} bytes", m.data.len());
    }
    let rec = stream.recording().clone();
    assert_eq!(rec.message_count, n);
    let per_channel: u64 = rec.channels.values().map(|c| c.count).sum();
    assert!(
        per_channel <= n,
        "{per_channel} messages on channels of {n}"
    );
    if let Some((a, b)) = rec.span_ns {
        assert!(a <= b);
    }
    assert!(rec.duration_s().is_finite() && rec.duration_s() >= 0.0);
    for c in rec.channels.values() {
        if let Some((a, b)) = c.span_ns {
            assert!(a <= b);
            assert!(c.max_gap_ns <= b - a);
        }
        if let Some(r) = c.rate_hz() {
            assert!(r.is_finite() && r > 0.0, "{r}");
        }
    }
    if let End::Broken { reason } = &rec.end {
        assert_reason(reason, input_len);
    }
    rec
}

/// Arbitrary bytes as an MCAP recording, streamed from memory and from a
/// source of unknown size; what it holds then validated against the
/// twin (the payloads of the bus, decoded).
pub(super) fn recordings_mcap(data: &[u8]) {
    let whole = match Stream::from_bytes(data) {
        Ok(s) => read_all(s, data.len()),
        Err(e) => {
            assert!(!data.starts_with(b"\x89MCAP0\r\n"), "MCAP refused: {e}");
            assert!(Stream::new(data, None).is_err());
            return assert_reason(&e.to_string(), data.len());
        }
    };
    let piped = Stream::new(std::io::Cursor::new(data), None).expect("the same magic");
    let piped = read_all(piped, data.len());
    if data.len() <= 1 << 14 {
        // Both read with the same record limit: the same recording.
        assert_eq!(
            (&whole.end, whole.message_count, &whole.channels),
            (&piped.end, piped.message_count, &piped.channels)
        );
    }
    let kept = Stream::from_bytes(data)
        .expect("the same magic")
        .finish(true);
    assert_eq!(kept.messages.len() as u64, whole.message_count);
    let options = ValidateOptions {
        unit: None,
        min_step_cm: 0.05,
        model: None,
    };
    match validate(&kept, &options) {
        Ok(v) => {
            assert!(!v.unit.is_empty());
            for t in &v.tests {
                assert!(t.at_s.is_finite(), "a test at {}", t.at_s);
            }
        }
        Err(e) => assert_reason(&e.to_string(), data.len()),
    }
}
