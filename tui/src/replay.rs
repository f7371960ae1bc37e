//! The dashboard driven from a recording instead of a twin: the
//! recording's messages become bus events, paced by their log times, with
//! play, pause, seek and speed.

use std::time::Duration;

use laser_bus::hw::{HwCamera, HwEvent, HwGains, Residual};
use laser_bus::{StateMsg, TwinInfo};
use tokio::sync::mpsc::error::SendError;
use tokio::sync::mpsc::{Receiver, Sender};
use tokio::time::Instant;
use twin::Analysis;

use crate::app::BusEvent;

pub use crate::app::player::{ReplayCmd, ReplayStatus};

/// Slowest and fastest speeds.
const SPEEDS: (f64, f64) = (1.0 / 16.0, 64.0);

/// The event of one recorded message on `topic`, if the dashboard shows
/// it: the twin's state, info and analyses, the camera's frames, status
/// and previews, a bridge's residuals (the comparison), the real
/// controller's gains and the bridge's roll-backs, excitations and
/// measured responses.
fn event_of(topic: &str, data: &[u8]) -> Option<BusEvent> {
    Some(if topic.ends_with("/twin/state") {
        BusEvent::State(Box::new(serde_json::from_slice::<StateMsg>(data).ok()?))
    } else if topic.ends_with("/twin/info") {
        BusEvent::Info(Box::new(serde_json::from_slice::<TwinInfo>(data).ok()?))
    } else if topic.contains("/twin/analysis/") {
        BusEvent::Analysis(Box::new(serde_json::from_slice::<Analysis>(data).ok()?))
    } else if topic.ends_with("/hw/camera") {
        BusEvent::Camera(serde_json::from_slice::<HwCamera>(data).ok()?)
    } else if topic.ends_with("/hw/camera/status") {
        BusEvent::CameraStatus(Box::new(serde_json::from_slice(data).ok()?))
    } else if topic.ends_with("/hw/camera/preview") {
        let p = serde_json::from_slice(data).ok()?;
        BusEvent::Preview(Box::new(crate::app::Picture::new(p).ok()?))
    } else if topic.ends_with("/bridge/residual") {
        BusEvent::Residual(serde_json::from_slice::<Residual>(data).ok()?)
    } else if topic.ends_with("/hw/gains") {
        BusEvent::HwGains(serde_json::from_slice::<HwGains>(data).ok()?)
    } else if topic.ends_with("/hw/events") {
        BusEvent::HwEvent(Box::new(serde_json::from_slice::<HwEvent>(data).ok()?))
    } else if topic.ends_with("/twin/excite") {
        BusEvent::Excite(Box::new(serde_json::from_slice(data).ok()?))
    } else if topic.contains("/twin/frf/") {
        BusEvent::Frf(Box::new(serde_json::from_slice(data).ok()?))
    } else {
        return None;
    })
}

/// Collects the events of a recording, message by message.
#[derive(Default)]
struct Collect {
    t0: Option<u64>,
    out: Vec<(f64, BusEvent)>,
    /// The bridge's presence, told once (liveliness is not recorded; its
    /// data is).
    bridge: bool,
}

impl Collect {
    fn push(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) {
        let Some(event) = event_of(topic, data) else {
            return;
        };
        let t0 = *self.t0.get_or_insert(log_time_ns);
        let t = log_time_ns.saturating_sub(t0) as f64 * 1e-9;
        if !self.bridge && matches!(event, BusEvent::Camera(_) | BusEvent::Residual(_)) {
            self.bridge = true;
            let prefix = topic.split('/').take(2).collect::<Vec<_>>().join("/");
            self.out
                .push((t, BusEvent::Token(format!("{prefix}/alive/bridge"), true)));
        }
        self.out.push((t, event));
    }

    fn done(mut self) -> Vec<(f64, BusEvent)> {
        // Stable: a bridge's token stays before its first frame.
        self.out.sort_by(|a, b| a.0.total_cmp(&b.0));
        self.out
    }
}

/// A recording's messages as events, with their times from its start, s.
#[must_use]
pub fn events(rec: &recordings::Recording) -> Vec<(f64, BusEvent)> {
    let mut c = Collect {
        t0: rec.span_ns.map(|s| s.0),
        ..Collect::default()
    };
    for m in &rec.messages {
        if let Some(ch) = rec.channels.get(&m.channel) {
            c.push(&ch.topic, m.log_time_ns, &m.data);
        }
    }
    c.done()
}

/// The events of a recording read as a stream (the payloads are not kept,
/// only what the dashboard shows), and what the file held.
#[must_use]
pub fn events_of_stream(
    stream: recordings::read::Stream<'_>,
) -> (Vec<(f64, BusEvent)>, recordings::Recording) {
    events_of_unit(stream, None)
}

/// The same, of one unit's topics only (`laser/<unit>/...`) when `unit`
/// is given: a fleet's recording holds several.
#[must_use]
pub fn events_of_unit(
    mut stream: recordings::read::Stream<'_>,
    unit: Option<&str>,
) -> (Vec<(f64, BusEvent)>, recordings::Recording) {
    let prefix = unit.map(|u| format!("laser/{u}/"));
    let mut c = Collect::default();
    while let Some(m) = stream.next_message() {
        if let Some(ch) = stream.channel(m.channel)
            && prefix
                .as_ref()
                .is_none_or(|p| ch.topic.starts_with(p.as_str()))
        {
            let topic = ch.topic.clone();
            c.push(&topic, m.log_time_ns, &m.data);
        }
    }
    (c.done(), stream.finish(false))
}

/// The units a recording's topics name (`laser/<unit>/...`), sorted.
#[must_use]
pub fn units(rec: &recordings::Recording) -> Vec<String> {
    let set: std::collections::BTreeSet<String> = rec
        .channels
        .values()
        .filter_map(|c| {
            c.topic
                .strip_prefix("laser/")?
                .split('/')
                .next()
                .filter(|u| !u.is_empty())
                .map(str::to_owned)
        })
        .collect();
    set.into_iter().collect()
}

/// Plays `events` into `tx` until the commands channel closes.
pub async fn play(
    name: String,
    events: Vec<(f64, BusEvent)>,
    window_s: f64,
    tx: Sender<BusEvent>,
    mut cmds: Receiver<ReplayCmd>,
) {
    let mut player = Player::new(name, events, window_s, tx);
    let mut status_tick = tokio::time::interval(Duration::from_millis(250));
    loop {
        let pos = player.position();
        let due = player.due();
        let sent = tokio::select! {
            () = sleep_until(due) => player.send_next().await,
            _ = status_tick.tick() => player.send_status(pos).await,
            cmd = cmds.recv() => {
                let Some(cmd) = cmd else { return };
                player.command(cmd, pos).await;
                player.send_status(player.position()).await
            }
        };
        if sent.is_err() {
            return;
        }
    }
}

/// Waits until `due`, or for ever without it.
async fn sleep_until(due: Option<Instant>) {
    match due {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// The player of a recording: its events, where it is and how fast it
/// goes.
struct Player {
    name: String,
    events: Vec<(f64, BusEvent)>,
    /// How much history a seek sends at once, s.
    window_s: f64,
    tx: Sender<BusEvent>,
    /// The time of the last event, s.
    duration_s: f64,
    /// The index of the next event to send.
    next: usize,
    playing: bool,
    speed: f64,
    /// Recording time `anchor.1` was at wall instant `anchor.0`.
    anchor: (Instant, f64),
}

impl Player {
    fn new(
        name: String,
        events: Vec<(f64, BusEvent)>,
        window_s: f64,
        tx: Sender<BusEvent>,
    ) -> Self {
        Self {
            name,
            duration_s: events.last().map_or(0.0, |e| e.0),
            events,
            window_s,
            tx,
            next: 0,
            playing: true,
            speed: 1.0,
            anchor: (Instant::now(), 0.0),
        }
    }

    /// The position in the recording now, s.
    fn position(&self) -> f64 {
        if self.playing {
            (self.anchor.1 + self.anchor.0.elapsed().as_secs_f64() * self.speed)
                .min(self.duration_s)
        } else {
            self.anchor.1
        }
    }

    /// When the next event is due, unless paused or at the end.
    fn due(&self) -> Option<Instant> {
        let (anchor, speed) = (self.anchor, self.speed);
        self.events
            .get(self.next)
            .filter(|_| self.playing)
            .map(|(t, _)| anchor.0 + Duration::from_secs_f64(((t - anchor.1) / speed).max(0.0)))
    }

    /// Sends the next event.
    async fn send_next(&mut self) -> Result<(), SendError<BusEvent>> {
        if let Some((_, e)) = self.events.get(self.next) {
            self.tx.send(e.clone()).await?;
            self.next += 1;
        }
        Ok(())
    }

    /// Sends where the player is, at `position_s`.
    async fn send_status(&self, position_s: f64) -> Result<(), SendError<BusEvent>> {
        let status = ReplayStatus {
            name: self.name.clone(),
            position_s,
            duration_s: self.duration_s,
            playing: self.playing && self.next < self.events.len(),
            speed: self.speed,
        };
        self.tx.send(BusEvent::Replay(status)).await
    }

    /// Does what the user asked, the player being at `pos` s.
    async fn command(&mut self, cmd: ReplayCmd, pos: f64) {
        match cmd {
            ReplayCmd::Toggle => {
                self.anchor = (Instant::now(), pos);
                self.playing = !self.playing;
                if self.playing && self.next >= self.events.len() {
                    // At the end: play again from the start.
                    self.anchor = (Instant::now(), 0.0);
                    self.next = replay_from(&self.events, 0.0, self.window_s, &self.tx).await;
                }
            }
            ReplayCmd::Speed(f) => {
                self.anchor = (Instant::now(), pos);
                self.speed = (self.speed * f).clamp(SPEEDS.0, SPEEDS.1);
            }
            ReplayCmd::Seek(ds) => {
                let to = (pos + ds).clamp(0.0, self.duration_s);
                self.anchor = (Instant::now(), to);
                self.next = replay_from(&self.events, to, self.window_s, &self.tx).await;
            }
        }
    }
}

/// After a seek to `to_s`: the last info and analyses before it and the
/// states of the window before it go out at once; returns the index of
/// the next event to play.
async fn replay_from(
    events: &[(f64, BusEvent)],
    to_s: f64,
    window_s: f64,
    tx: &Sender<BusEvent>,
) -> usize {
    let next = events.partition_point(|(t, _)| *t < to_s);
    let mut latest: Vec<&BusEvent> = Vec::new();
    for (_, e) in &events[..next] {
        if !streamed(e) {
            latest.retain(|x| !same_kind(x, e));
            latest.push(e);
        }
    }
    for e in latest {
        let _ = tx.send(e.clone()).await;
    }
    let from = events.partition_point(|(t, _)| *t < to_s - window_s);
    for (_, e) in &events[from..next] {
        if streamed(e) {
            let _ = tx.send(e.clone()).await;
        }
    }
    next
}

/// Events that come as a stream (a seek sends those of the window before
/// it), not as the newest of their kind.
fn streamed(e: &BusEvent) -> bool {
    matches!(
        e,
        BusEvent::State(_) | BusEvent::Camera(_) | BusEvent::Residual(_)
    )
}

fn same_kind(a: &BusEvent, b: &BusEvent) -> bool {
    match (a, b) {
        (BusEvent::Info(_), BusEvent::Info(_)) => true,
        (BusEvent::Token(x, _), BusEvent::Token(y, _)) => x == y,
        (BusEvent::Analysis(x), BusEvent::Analysis(y)) => x.axis == y.axis,
        (BusEvent::Preview(_), BusEvent::Preview(_))
        | (BusEvent::CameraStatus(_), BusEvent::CameraStatus(_)) => true,
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixture;

    fn recording() -> recordings::Recording {
        // One file per call: the tests run in parallel.
        static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("tui-replay-{}-{n}.mcap", std::process::id()));
        let mut w = recordings::Recorder::create(&path, &recordings::RecordOptions::default())
            .expect("create");
        let config = fixture::paper();
        let info = serde_json::to_vec(&fixture::info(&config, 0.0)).expect("json");
        let t0 = 1_000_000_000_000u64;
        w.write(&recordings::Incoming {
            key: "laser/gm6/twin/info".into(),
            payload: info,
            log_time_ns: t0,
            publish_time_ns: t0,
        })
        .expect("write");
        for (k, s) in fixture::states(&config, 2.0).iter().enumerate() {
            let t = t0 + k as u64 * 5_000_000;
            w.write(&recordings::Incoming {
                key: "laser/gm6/twin/state".into(),
                payload: serde_json::to_vec(s).expect("json"),
                log_time_ns: t,
                publish_time_ns: t,
            })
            .expect("write");
        }
        w.finish().expect("finish");
        recordings::Recording::open(&path, true).expect("open")
    }

    #[test]
    fn recorded_excitations_and_measured_responses_are_replayed() {
        let frf = br#"{"axis": "pitch", "source": "twin", "excite": {"seq": 2},
            "lines": [{"freq_hz": 2.5, "open": {"mag_db": 15.4, "phase_deg": -107.6, "coherence": 1.0}}],
            "measured": {"phase_margin_deg": 60.2, "crossover_hz": 14.7}}"#;
        match event_of("laser/gm6/twin/frf/pitch", frf) {
            Some(BusEvent::Frf(m)) => {
                assert_eq!(
                    (m.axis, m.excite, m.points.len()),
                    (twin::Axis::Pitch, 2, 1)
                );
            }
            other => panic!("{other:?}"),
        }
        assert!(
            event_of("laser/gm6/twin/excite", b"{}").is_none(),
            "unreadable: left out"
        );
    }

    #[test]
    fn a_recording_becomes_events_in_time_order() {
        let rec = recording();
        let ev = events(&rec);
        assert_eq!(ev.len(), 401);
        assert!(matches!(ev[0].1, BusEvent::Info(_)));
        assert!(ev.windows(2).all(|w| w[0].0 <= w[1].0));
        assert!((ev.last().map_or(0.0, |e| e.0) - 2.0).abs() < 0.01);
    }

    #[test]
    fn a_bridge_recording_replays_the_real_dot_and_the_residual() {
        let sample =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/sample.mcap");
        let stream = recordings::read::Stream::open(&sample).expect("sample");
        let (ev, rec) = events_of_stream(stream);
        assert_eq!(rec.end, recordings::read::End::Complete);
        let count = |f: fn(&BusEvent) -> bool| ev.iter().filter(|(_, e)| f(e)).count();
        assert!(count(|e| matches!(e, BusEvent::Camera(_))) > 250);
        assert!(count(|e| matches!(e, BusEvent::Residual(_))) > 0);
        assert!(count(|e| matches!(e, BusEvent::State(_))) > 1900);
        // The bridge is shown present before its first frame.
        let token = ev
            .iter()
            .position(
                |(_, e)| matches!(e, BusEvent::Token(k, true) if k == "laser/gm6/alive/bridge"),
            )
            .expect("a bridge token");
        let first = ev
            .iter()
            .position(|(_, e)| matches!(e, BusEvent::Camera(_) | BusEvent::Residual(_)))
            .expect("hardware data");
        assert!(token < first);
        // Played into the dashboard, the real dot shows.
        let mut app = crate::App::new("gm6", 5.0);
        for (_, e) in ev {
            app.on_bus(e, std::time::Instant::now());
        }
        assert!(app.presence.bridge && app.real_dot.is_some() && app.residual.is_some());
        assert!(app.history.real().count() > 0);
    }

    #[tokio::test(start_paused = true)]
    async fn the_player_plays_pauses_and_seeks() {
        let rec = recording();
        let ev = events(&rec);
        let (tx, mut rx) = tokio::sync::mpsc::channel(8192);
        let (cmd, cmds) = tokio::sync::mpsc::channel(8);
        let player = tokio::spawn(play("t.mcap".into(), ev, 5.0, tx, cmds));
        // One second of (paused, virtual) time plays about 200 states.
        tokio::time::sleep(Duration::from_millis(1000)).await;
        let mut states = 0;
        let mut last_t = 0.0;
        while let Ok(e) = rx.try_recv() {
            if let BusEvent::State(s) = e {
                states += 1;
                last_t = s.t_s;
            }
        }
        assert!((195..=205).contains(&states), "{states}");
        cmd.send(ReplayCmd::Toggle).await.expect("pause");
        tokio::time::sleep(Duration::from_millis(500)).await;
        let mut paused_states = 0;
        let mut status = None;
        while let Ok(e) = rx.try_recv() {
            match e {
                BusEvent::State(_) => paused_states += 1,
                BusEvent::Replay(s) => status = Some(s),
                _ => {}
            }
        }
        assert!(paused_states <= 1, "{paused_states} states while paused");
        let status = status.expect("status");
        assert!(
            !status.playing && (status.position_s - 1.0).abs() < 0.02,
            "{status:?}"
        );
        // Back 0.5 s: the window before the new position comes at once.
        cmd.send(ReplayCmd::Seek(-0.5)).await.expect("seek");
        tokio::time::sleep(Duration::from_millis(10)).await;
        let mut newest = 0.0;
        while let Ok(e) = rx.try_recv() {
            if let BusEvent::State(s) = e {
                newest = s.t_s;
            }
        }
        assert!(
            newest < last_t && (newest - 0.5).abs() < 0.02,
            "{newest} after seeking back from {last_t}"
        );
        player.abort();
    }
}
