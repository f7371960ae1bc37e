//! `laser bench --only soak`: a lab left running, to show that nothing
//! grows without bound and nothing is lost. A router; a twin at 1 kHz; a
//! bridge and its emulated gimbal; a recorder; three dashboards with no
//! terminal (`laser tui --headless`); a fleet view (`laser fleet
//! --watch`): each a process of its own, a client of the router. For the
//! time asked: every process's resident memory (`VmRSS` of
//! `/proc/<pid>/status`) at the start and the end and how fast it grows
//! over the second half; the states lost by `seq` (in the recording and
//! at each dashboard); the dashboards' frame ticks skipped; the
//! recording's size and whether it reads back complete (in files of a
//! third of the soak each: `laser record --split-s`).

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;
use twin::bench::Figure;

/// The twin's state rate, Hz.
const RATE_HZ: &str = "1000";

/// The longest wait for the lab to come up.
const UP_WITHIN: Duration = Duration::from_secs(120);

/// A process of the lab, with the names of its figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Router,
    Twin,
    Bridge,
    Emulator,
    Recorder,
    Dashboard(usize),
    Fleet,
}

impl Part {
    const ALL: [Part; 9] = [
        Part::Router,
        Part::Twin,
        Part::Bridge,
        Part::Emulator,
        Part::Recorder,
        Part::Dashboard(0),
        Part::Dashboard(1),
        Part::Dashboard(2),
        Part::Fleet,
    ];

    fn name(self) -> &'static str {
        match self {
            Part::Router => "laser router",
            Part::Twin => "laser twin (1 kHz)",
            Part::Bridge => "laser bridge",
            Part::Emulator => "laser bridge --emulate",
            Part::Recorder => "laser record",
            Part::Dashboard(0) => "laser tui --headless (1)",
            Part::Dashboard(1) => "laser tui --headless (2)",
            Part::Dashboard(_) => "laser tui --headless (3)",
            Part::Fleet => "laser fleet --watch",
        }
    }

    /// The figure of its memory at the end.
    fn rss_figure(self) -> &'static str {
        match self {
            Part::Router => "soak: router RSS at the end",
            Part::Twin => "soak: twin (1 kHz) RSS at the end",
            Part::Bridge => "soak: bridge RSS at the end",
            Part::Emulator => "soak: emulated gimbal RSS at the end",
            Part::Recorder => "soak: recorder RSS at the end",
            Part::Dashboard(0) => "soak: dashboard 1 RSS at the end",
            Part::Dashboard(1) => "soak: dashboard 2 RSS at the end",
            Part::Dashboard(_) => "soak: dashboard 3 RSS at the end",
            Part::Fleet => "soak: fleet view RSS at the end",
        }
    }

    /// The figure of its memory's growth.
    fn growth_figure(self) -> &'static str {
        match self {
            Part::Router => "soak: router RSS growth over the second half",
            Part::Twin => "soak: twin RSS growth over the second half",
            Part::Bridge => "soak: bridge RSS growth over the second half",
            Part::Emulator => "soak: emulated gimbal RSS growth over the second half",
            Part::Recorder => "soak: recorder RSS growth over the second half",
            Part::Dashboard(0) => "soak: dashboard 1 RSS growth over the second half",
            Part::Dashboard(1) => "soak: dashboard 2 RSS growth over the second half",
            Part::Dashboard(_) => "soak: dashboard 3 RSS growth over the second half",
            Part::Fleet => "soak: fleet view RSS growth over the second half",
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A running process of the lab: its stdout lines and stderr kept, its
/// memory sampled; killed when dropped.
struct Proc {
    part: Part,
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    /// Lines it wrote on stdout.
    count: Arc<AtomicU64>,
    said: Arc<Mutex<String>>,
    /// (s since the soak's start, resident memory in kB).
    rss: Vec<(f64, u64)>,
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Proc {
    fn start(exe: &Path, part: Part, args: &[String]) -> Result<Self> {
        let mut child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", part.name()))?;
        let lines = Arc::new(Mutex::new(Vec::new()));
        let said = Arc::new(Mutex::new(String::new()));
        let count = Arc::new(AtomicU64::new(0));
        if let Some(out) = child.stdout.take() {
            let (l, n) = (lines.clone(), count.clone());
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines().map_while(Result::ok) {
                    n.fetch_add(1, Ordering::Relaxed);
                    let mut l = lock(&l);
                    // The newest lines only: the soak is about memory.
                    if l.len() >= 64 {
                        l.remove(0);
                    }
                    l.push(line);
                }
            });
        }
        if let Some(mut err) = child.stderr.take() {
            let s = said.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while let Ok(n) = err.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    let mut s = lock(&s);
                    if s.len() < 1 << 20 {
                        s.push_str(&String::from_utf8_lossy(&buf[..n]));
                    }
                }
            });
        }
        Ok(Self {
            part,
            child,
            lines,
            count,
            said,
            rss: Vec::new(),
        })
    }

    /// The newest JSON line on stdout.
    fn last_json(&self) -> Option<Value> {
        lock(&self.lines)
            .iter()
            .rev()
            .find_map(|l| serde_json::from_str(l).ok())
    }

    fn said(&self) -> String {
        lock(&self.said).clone()
    }

    /// Samples its resident memory at `t_s`.
    fn sample(&mut self, t_s: f64) -> Result<()> {
        if let Some(status) = self.child.try_wait()? {
            bail!(
                "{} stopped during the soak ({status}): {}",
                self.part.name(),
                self.said()
            );
        }
        let kb = rss_kb(self.child.id())?;
        self.rss.push((t_s, kb));
        Ok(())
    }

    /// Sends `signal` (TERM, INT) and waits for the exit.
    fn stop(&mut self, signal: &str) -> Result<std::process::ExitStatus> {
        let pid = self.child.id().to_string();
        Command::new("kill")
            .args([&format!("-{signal}"), &pid])
            .status()
            .context("cannot run kill")?;
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(s) = self.child.try_wait()? {
                return Ok(s);
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                bail!("{} did not stop on SIG{signal}", self.part.name());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// `VmRSS` of `/proc/<pid>/status`, kB.
fn rss_kb(pid: u32) -> Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .with_context(|| format!("cannot read /proc/{pid}/status"))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .context("no VmRSS in /proc/<pid>/status")
}

/// Least-squares slope of `(t_s, kB)`, MB per hour.
fn growth_mb_per_h(samples: &[(f64, u64)]) -> f64 {
    let n = samples.len() as f64;
    if samples.len() < 2 {
        return 0.0;
    }
    let mean_t = samples.iter().map(|s| s.0).sum::<f64>() / n;
    let mean_y = samples.iter().map(|s| s.1 as f64).sum::<f64>() / n;
    let (mut num, mut den) = (0.0, 0.0);
    for (t, y) in samples {
        num += (t - mean_t) * (*y as f64 - mean_y);
        den += (t - mean_t) * (t - mean_t);
    }
    if den == 0.0 {
        0.0
    } else {
        num / den * 3600.0 / 1024.0
    }
}

/// What one process's memory did.
#[derive(Debug, Clone, Copy)]
struct Memory {
    start_mb: f64,
    half_mb: f64,
    end_mb: f64,
    max_mb: f64,
    growth_mb_per_h: f64,
}

fn memory(rss: &[(f64, u64)], half_s: f64) -> Memory {
    let mb = |kb: u64| kb as f64 / 1024.0;
    let after: Vec<(f64, u64)> = rss.iter().copied().filter(|s| s.0 >= half_s).collect();
    Memory {
        start_mb: rss.first().map_or(0.0, |s| mb(s.1)),
        half_mb: after.first().map_or(0.0, |s| mb(s.1)),
        end_mb: rss.last().map_or(0.0, |s| mb(s.1)),
        max_mb: rss.iter().map(|s| mb(s.1)).fold(0.0, f64::max),
        growth_mb_per_h: growth_mb_per_h(&after),
    }
}

/// The lab: its processes, in [`Part::ALL`]'s order.
struct Lab {
    procs: Vec<Proc>,
    dir: PathBuf,
    file: PathBuf,
}

fn strings(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| (*s).to_owned()).collect()
}

impl Lab {
    fn start(exe: &Path, soak_s: f64) -> Result<Self> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let unit = format!("soak{}", std::process::id());
        let dir = std::env::temp_dir().join(format!("laser-soak-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)?;
        let file = dir.join("soak.mcap");
        let client = strings(&[
            "--unit",
            &unit,
            "-m",
            "client",
            "-e",
            &endpoint,
            "--no-multicast-scouting",
        ]);
        let mut procs = Vec::new();
        for part in Part::ALL {
            let mut args = match part {
                Part::Router => strings(&[
                    "router",
                    "-l",
                    &endpoint,
                    "--cfg",
                    "scouting/multicast/enabled:false",
                ]),
                Part::Twin => strings(&["twin", "--rate-hz", RATE_HZ]),
                Part::Bridge => strings(&["bridge"]),
                Part::Emulator => strings(&["bridge", "--emulate"]),
                // Files of a third of the soak: the recorder's memory
                // holds one file's index.
                Part::Recorder => strings(&[
                    "record",
                    "-o",
                    &file.to_string_lossy(),
                    "--split-s",
                    &format!("{:.0}", (soak_s / 3.0).max(20.0)),
                ]),
                Part::Dashboard(i) => {
                    let log = dir.join(format!("dashboard{i}.log"));
                    strings(&["tui", "--headless", "--log-file", &log.to_string_lossy()])
                }
                Part::Fleet => strings(&["fleet", "--watch", "--json"]),
            };
            if part != Part::Router {
                // `laser fleet` lists every unit: --unit is not its flag.
                let bus = if part == Part::Fleet {
                    &client[2..]
                } else {
                    &client[..]
                };
                args.extend(bus.iter().cloned());
            }
            procs.push(Proc::start(exe, part, &args)?);
        }
        Ok(Self { procs, dir, file })
    }

    fn get(&self, part: Part) -> &Proc {
        &self.procs[Part::ALL.iter().position(|p| *p == part).unwrap_or(0)]
    }

    fn get_mut(&mut self, part: Part) -> &mut Proc {
        &mut self.procs[Part::ALL.iter().position(|p| *p == part).unwrap_or(0)]
    }

    /// Whether every dashboard shows the twin, the bridge and the
    /// recorder, and the fleet view lists the unit.
    fn up(&self) -> bool {
        let dashboards = (0..3).all(|i| {
            self.get(Part::Dashboard(i)).last_json().is_some_and(|v| {
                v["twin"] == true
                    && v["bridge"] == true
                    && v["recorders"] == 1
                    && v["states"].as_u64().is_some_and(|n| n > 1000)
            })
        });
        let fleet = self.get(Part::Fleet).last_json().is_some_and(|rows| {
            rows.as_array()
                .is_some_and(|r| r.iter().any(|r| r["alive"] == true))
        });
        dashboards && fleet
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        self.procs.clear();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// How the lab came out of the soak.
#[derive(Debug)]
struct Outcome {
    soak_s: f64,
    memory: Vec<(Part, Memory)>,
    lost_recording: u64,
    recorded_states: u64,
    dropped_by_recorder: u64,
    missed_dashboards: u64,
    ticks_skipped_pct: f64,
    frames_per_s: f64,
    twin_dropped: u64,
    twin_slips: u64,
    file_mb: f64,
    files: usize,
    complete: bool,
    fleet_lines: u64,
}

/// The recording's files read back, in order.
#[derive(Debug, Default)]
struct ReadBack {
    files: usize,
    bytes: u64,
    /// Every file complete.
    complete: bool,
    /// The twin's states in them all.
    states: u64,
    /// States missing by `seq`, across the files too.
    missing: u64,
}

/// Reads every file of the recording that starts at `first`, streamed.
fn read_back(first: &Path) -> Result<ReadBack> {
    let mut back = ReadBack {
        complete: true,
        ..ReadBack::default()
    };
    let mut last_seq: Option<u64> = None;
    for n in 1.. {
        let path = recordings::node::record::part_path(first, n);
        if !path.exists() {
            break;
        }
        let mut stream = recordings::read::Stream::open(&path)
            .with_context(|| format!("cannot read the recording {}", path.display()))?;
        while let Some(m) = stream.next_message() {
            let is_state = stream
                .channel(m.channel)
                .is_some_and(|c| c.topic.ends_with("/twin/state"));
            if !is_state {
                continue;
            }
            let Some(seq) = serde_json::from_slice::<Value>(&m.data)
                .ok()
                .and_then(|v| v["seq"].as_u64())
            else {
                continue;
            };
            back.states += 1;
            if let Some(prev) = last_seq
                && seq > prev.saturating_add(1)
            {
                back.missing += seq - prev - 1;
            }
            last_seq = Some(seq);
        }
        let rec = stream.finish(false);
        back.files += 1;
        back.bytes += rec.bytes;
        back.complete &= rec.end == recordings::read::End::Complete;
    }
    if back.files == 0 {
        bail!("no recording at {}", first.display());
    }
    Ok(back)
}

/// The numbers before `what` in `text` (`12 state messages dropped`).
fn number_before(text: &str, what: &str) -> u64 {
    text.lines()
        .rev()
        .find_map(|l| {
            let at = l.find(what)?;
            l[..at].split_whitespace().last()?.parse().ok()
        })
        .unwrap_or(0)
}

fn soak(exe: &Path, soak_s: f64) -> Result<Outcome> {
    let mut lab = Lab::start(exe, soak_s)?;
    let deadline = Instant::now() + UP_WITHIN;
    while !lab.up() {
        if Instant::now() > deadline {
            let said: Vec<String> = lab
                .procs
                .iter()
                .map(|p| format!("{}: {}", p.part.name(), p.said()))
                .collect();
            bail!(
                "the lab did not come up in {UP_WITHIN:?}:\n{}",
                said.join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    tracing::info!(
        "soak: the lab is up ({} processes); running {soak_s:.0} s",
        lab.procs.len()
    );
    let started = Instant::now();
    let every = (soak_s / 60.0).clamp(1.0, 10.0);
    let before: Vec<Value> = (0..3)
        .map(|i| lab.get(Part::Dashboard(i)).last_json().unwrap_or_default())
        .collect();
    let fleet_before = lab.get(Part::Fleet).count.load(Ordering::Relaxed);
    let mut next = 0.0;
    let mut told = 0.0;
    loop {
        let t = started.elapsed().as_secs_f64();
        for p in &mut lab.procs {
            p.sample(t)?;
        }
        if t >= soak_s {
            break;
        }
        if t - told >= 60.0 {
            told = t;
            let rss: Vec<String> = lab
                .procs
                .iter()
                .map(|p| {
                    format!(
                        "{} {:.1}",
                        p.part.name(),
                        p.rss.last().map_or(0.0, |s| s.1 as f64 / 1024.0)
                    )
                })
                .collect();
            tracing::info!("soak: {t:.0} s, RSS MB: {}", rss.join(", "));
        }
        next += every;
        let wait = (next.min(soak_s) - started.elapsed().as_secs_f64()).max(0.0);
        std::thread::sleep(Duration::from_secs_f64(wait));
    }
    let soak_s = started.elapsed().as_secs_f64();
    let fleet = lab.get(Part::Fleet);
    let fleet_lines = fleet.count.load(Ordering::Relaxed) - fleet_before;
    // Stop: the viewers first, then the recorder (its file), then the rest.
    let mut after = Vec::new();
    for i in 0..3 {
        let d = lab.get_mut(Part::Dashboard(i));
        d.stop("TERM")?;
        after.push(d.last_json().unwrap_or_default());
    }
    lab.get_mut(Part::Fleet).stop("INT")?;
    let recorder = lab.get_mut(Part::Recorder);
    let status = recorder.stop("TERM")?;
    if !status.success() {
        bail!("laser record failed: {}", recorder.said());
    }
    let dropped_by_recorder = number_before(&recorder.said(), "dropped");
    let files = read_back(&lab.file)?;
    for part in [Part::Bridge, Part::Emulator, Part::Twin] {
        lab.get_mut(part).stop("TERM")?;
    }
    let twin_said = lab.get(Part::Twin).said();
    lab.get_mut(Part::Router).stop("TERM")?;
    // What a process needs to fill its caches and queues is taken in
    // the first half; growth after that does not stop by itself.
    let half_s = soak_s / 2.0;
    let delta = |v: &[Value], f: &str| -> Vec<u64> {
        v.iter()
            .zip(&before)
            .map(|(a, b)| {
                a[f].as_u64()
                    .unwrap_or(0)
                    .saturating_sub(b[f].as_u64().unwrap_or(0))
            })
            .collect()
    };
    let ticks = delta(&after, "ticks");
    let skipped = delta(&after, "ticks_skipped");
    let frames = delta(&after, "frames");
    Ok(Outcome {
        soak_s,
        memory: lab
            .procs
            .iter()
            .map(|p| (p.part, memory(&p.rss, half_s)))
            .collect(),
        lost_recording: files.missing,
        recorded_states: files.states,
        dropped_by_recorder,
        missed_dashboards: delta(&after, "missed").into_iter().max().unwrap_or(0),
        ticks_skipped_pct: ticks
            .iter()
            .zip(&skipped)
            .map(|(t, s)| 100.0 * *s as f64 / (*t + *s).max(1) as f64)
            .fold(0.0, f64::max),
        frames_per_s: frames.iter().copied().min().unwrap_or(0) as f64 / soak_s,
        twin_dropped: number_before(&twin_said, "state messages dropped"),
        twin_slips: number_before(&twin_said, "times fell behind"),
        file_mb: files.bytes as f64 / 1e6,
        files: files.files,
        complete: files.complete,
        fleet_lines,
    })
}

/// The soak's figures, after `soak_s` seconds of the lab; every
/// process's memory is logged as well.
pub(super) fn figures(soak_s: f64) -> Result<Vec<Figure>> {
    let exe = std::env::current_exe().context("cannot find the laser binary")?;
    let o = soak(&exe, soak_s)?;
    tracing::info!(
        "soak: {:.0} s; memory (MB): start, at half time, end, max; growth over the second half, MB/h",
        o.soak_s
    );
    for (part, m) in &o.memory {
        tracing::info!(
            "soak: {:<26} {:>6.1} {:>6.1} {:>6.1} {:>6.1} {:>+7.2}",
            part.name(),
            m.start_mb,
            m.half_mb,
            m.end_mb,
            m.max_mb,
            m.growth_mb_per_h
        );
    }
    tracing::info!(
        "soak: {} states recorded, {} missing by seq, {} dropped by the recorder; dashboards: {} \
         missed at worst, {:.2} % of frame ticks skipped at worst, {:.1} frames/s at least; twin: \
         {} dropped, {} slips; {} files, {:.1} MB, {}; {} fleet refreshes",
        o.recorded_states,
        o.lost_recording,
        o.dropped_by_recorder,
        o.missed_dashboards,
        o.ticks_skipped_pct,
        o.frames_per_s,
        o.twin_dropped,
        o.twin_slips,
        o.files,
        o.file_mb,
        if o.complete { "complete" } else { "INCOMPLETE" },
        o.fleet_lines
    );
    let mut out = Vec::new();
    for (part, m) in &o.memory {
        out.push(Figure::at_most(part.rss_figure(), m.end_mb, "MB", 200.0));
        out.push(Figure::at_most(
            part.growth_figure(),
            m.growth_mb_per_h,
            "MB/h",
            5.0,
        ));
    }
    out.extend([
        Figure::at_most(
            "soak: states missing in the recording (by seq)",
            o.lost_recording as f64,
            "msg",
            0.0,
        ),
        Figure::at_most(
            "soak: states missed at a dashboard (the worst of three)",
            o.missed_dashboards as f64,
            "msg",
            0.0,
        ),
        Figure::at_most(
            "soak: dashboard frame ticks skipped (the worst of three)",
            o.ticks_skipped_pct,
            "%",
            1.0,
        ),
        Figure::at_most(
            "soak: states the twin's publisher dropped",
            o.twin_dropped as f64,
            "msg",
            0.0,
        ),
        Figure::at_most(
            "soak: recording size (all its files)",
            o.file_mb,
            "MB",
            f64::INFINITY,
        ),
        Figure::at_least(
            "soak: recording's files complete when read back (1 = yes)",
            f64::from(u8::from(o.complete)),
            "x",
            1.0,
        ),
    ]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growth_is_the_slope_in_mb_per_hour() {
        // 1 MB (1024 kB) more every hour, sampled each minute.
        let samples: Vec<(f64, u64)> = (0..=60u32)
            .map(|m| (f64::from(m) * 60.0, 10_000 + u64::from(m) * 1024 / 60))
            .collect();
        let g = growth_mb_per_h(&samples);
        assert!((g - 1.0).abs() < 0.02, "{g}");
        assert_eq!(growth_mb_per_h(&samples[..1]), 0.0);
    }

    #[test]
    fn the_counts_are_read_off_the_summary_lines() {
        let said = "laser twin: 12 state messages dropped (publisher behind), 3 times fell \
                    behind the clock and skipped ahead\n";
        assert_eq!(number_before(said, "state messages dropped"), 12);
        assert_eq!(number_before(said, "times fell behind"), 3);
        assert_eq!(number_before("", "dropped"), 0);
    }
}
