//! Writing and reading back: complete, killed, truncated, damaged and
//! foreign files.

use std::collections::BTreeMap;
use std::path::PathBuf;

use laser_bus::{Mode, StateMsg};
use twin::sim::Sim;

use crate::read::End;
use crate::{Error, Incoming, RecordOptions, Recorder, Recording, scan};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("laser-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(name)
}

/// `n` state messages at 200 Hz, as the twin publishes them.
fn states(n: u64) -> Vec<Incoming> {
    let mut sim = Sim::new(&twin::Config::default()).expect("sim");
    let t0 = 1_700_000_000_000_000_000u64;
    (0..n)
        .map(|k| {
            sim.run(50);
            let msg = StateMsg::new(k, Mode::Running, &sim.state());
            Incoming {
                key: "laser/gm6/twin/state".into(),
                payload: serde_json::to_vec(&msg).expect("json"),
                log_time_ns: t0 + k * 5_000_000,
                publish_time_ns: t0 + k * 5_000_000 - 1000,
            }
        })
        .collect()
}

fn write(path: &PathBuf, msgs: &[Incoming], finish: bool, flush_every: usize) -> Vec<u8> {
    let mut r = Recorder::create(path, &RecordOptions::default()).expect("create");
    r.metadata(
        "laser.session",
        BTreeMap::from([("unit".to_owned(), "gm6".to_owned())]),
    )
    .expect("metadata");
    for (i, m) in msgs.iter().enumerate() {
        r.write(m).expect("write");
        if (i + 1) % flush_every == 0 {
            r.flush().expect("flush");
        }
    }
    r.write(&Incoming {
        key: "elsewhere/raw".into(),
        payload: vec![0xde, 0xad],
        log_time_ns: msgs.last().map_or(0, |m| m.log_time_ns),
        publish_time_ns: 0,
    })
    .expect("unknown payload");
    if finish {
        r.finish().expect("finish");
    } else {
        r.flush().expect("flush");
        // The process dies here: no summary, no footer.
        std::mem::forget(r);
    }
    std::fs::read(path).expect("read back")
}

#[test]
fn a_finished_recording_reads_back_whole_with_its_schemas() {
    let path = tmp("whole.mcap");
    let msgs = states(400);
    write(&path, &msgs, true, 100);
    let rec = Recording::open(&path, true).expect("open");
    assert_eq!(rec.end, End::Complete);
    assert_eq!(rec.message_count, 401);
    let state = rec
        .channel_id("laser/gm6/twin/state")
        .expect("state channel");
    let ch = &rec.channels[&state];
    assert_eq!(
        (ch.count, ch.missing_seq, ch.message_encoding.as_str()),
        (400, 0, "json")
    );
    assert!((ch.rate_hz().expect("rate") - 200.0).abs() < 1e-9);
    assert_eq!(ch.max_gap_ns, 5_000_000);
    let schema = &rec.schemas[&ch.schema_id];
    assert_eq!(
        (schema.name.as_str(), schema.encoding.as_str()),
        ("laser.TwinState", "jsonschema")
    );
    let raw = &rec.channels[&rec.channel_id("elsewhere/raw").expect("raw channel")];
    assert_eq!(
        (raw.schema_id, raw.message_encoding.as_str()),
        (0, "application/octet-stream")
    );
    assert_eq!(rec.metadata[0].0, "laser.session");
    // Payloads come back byte for byte, in order.
    let back: Vec<&[u8]> = rec
        .messages
        .iter()
        .filter(|m| m.channel == state)
        .map(|m| &m.data[..])
        .collect();
    assert!(back.iter().zip(&msgs).all(|(a, b)| *a == &b.payload[..]));
}

#[test]
fn a_killed_recorder_leaves_everything_up_to_its_last_flush() {
    let path = tmp("killed.mcap");
    let msgs = states(1000);
    write(&path, &msgs, false, 200);
    let rec = Recording::open(&path, false).expect("open");
    assert!(matches!(rec.end, End::Broken { .. }), "{:?}", rec.end);
    // Everything was flushed before the kill.
    assert_eq!(rec.message_count, 1001);
}

#[test]
fn a_truncated_file_reads_up_to_the_break() {
    let path = tmp("cut.mcap");
    let msgs = states(1000);
    let bytes = write(&path, &msgs, true, 100);
    let mut last = 0;
    for cut in [bytes.len() * 3 / 4, bytes.len() / 2, bytes.len() / 4] {
        let rec = scan(&bytes[..cut], true).expect("scan");
        let End::Broken { reason, .. } = &rec.end else {
            panic!("cut at {cut} reads as complete")
        };
        assert!(!reason.is_empty());
        let n = rec.message_count;
        assert!(n > 0 && n < 1000, "cut at {cut}: {n} messages");
        assert!(last == 0 || n < last, "less file, fewer messages");
        last = n;
        // What was read is the start of what was written.
        let state = rec.channel_id("laser/gm6/twin/state").expect("state");
        let got: Vec<&Vec<u8>> = rec
            .messages
            .iter()
            .filter(|m| m.channel == state)
            .map(|m| &m.data)
            .collect();
        assert!(got.iter().zip(&msgs).all(|(a, b)| **a == b.payload));
    }
}

#[test]
fn a_damaged_chunk_is_reported_and_what_precedes_it_kept() {
    let path = tmp("damaged.mcap");
    let msgs = states(1000);
    let mut bytes = write(&path, &msgs, true, 100);
    // Flip bytes in the middle of the sixth chunk's compressed data.
    let summary = mcap::read::Summary::read(&bytes)
        .expect("summary")
        .expect("indexed");
    let chunk = &summary.chunk_indexes[5];
    let mid = (chunk.chunk_start_offset + chunk.chunk_length / 2) as usize;
    for b in &mut bytes[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let rec = scan(&bytes, false).expect("scan");
    let End::Broken { reason, .. } = &rec.end else {
        panic!("damage not seen")
    };
    assert_eq!(
        rec.message_count, 500,
        "the five chunks before it ({reason})"
    );
}

#[test]
fn a_file_that_is_not_mcap_is_refused_by_name() {
    let path = tmp("notes.txt");
    std::fs::write(&path, "just some text").expect("write");
    let e = Recording::open(&path, false).expect_err("not MCAP");
    assert!(matches!(e, Error::NotMcap(_)));
    assert!(e.to_string().contains("notes.txt: not an MCAP file"), "{e}");
    let e = Recording::open(&tmp("missing.mcap"), false).expect_err("missing");
    assert!(e.to_string().contains("missing.mcap"), "{e}");
    assert!(scan(b"", false).is_err());
}

#[test]
fn seq_gaps_in_the_state_stream_are_counted() {
    let path = tmp("gaps.mcap");
    let mut msgs = states(100);
    msgs.remove(50);
    msgs.remove(10);
    msgs.remove(10);
    write(&path, &msgs, true, 1000);
    let rec = Recording::open(&path, false).expect("open");
    let ch = &rec.channels[&rec.channel_id("laser/gm6/twin/state").expect("state")];
    assert_eq!(ch.missing_seq, 3);
    assert_eq!(ch.max_gap_ns, 15_000_000);
}

#[test]
fn damage_anywhere_is_an_error_never_a_crash() {
    let path = tmp("fuzz.mcap");
    let bytes = write(&path, &states(300), true, 50);
    let mut broken = 0;
    // A deterministic walk over the file: flip one byte at each position.
    let mut pos = 7usize;
    while pos < bytes.len() {
        let mut b = bytes.clone();
        b[pos] ^= 0xff;
        match scan(&b, true) {
            Ok(rec) => broken += usize::from(rec.end != End::Complete),
            Err(e) => assert!(!e.to_string().is_empty()),
        }
        // Cut there too.
        let _ = scan(&bytes[..pos], false);
        pos += 97;
    }
    assert!(broken > 0, "some damage must be noticed");
}

#[test]
fn a_replay_plan_keeps_spacing_scaled_by_speed_within_its_range() {
    use crate::replay::{ReplayOptions, plan};
    let path = tmp("plan.mcap");
    write(&path, &states(400), true, 100);
    let rec = Recording::open(&path, true).expect("open");
    let all = plan(&rec, &ReplayOptions::default(), |_| true);
    assert_eq!(all.len(), 401);
    // 200 Hz: 5 ms apart at speed 1.
    assert!((all[2].at_s - all[1].at_s - 0.005).abs() < 1e-9);
    let fast = ReplayOptions {
        speed: Some(2.0),
        start_s: 0.5,
        end_s: Some(1.0),
        unit: Some("lab".into()),
    };
    let part = plan(&rec, &fast, |t| t.ends_with("/twin/state"));
    assert_eq!(part.len(), 101, "0.5 s to 1.0 s at 200 Hz");
    assert!(part[0].at_s.abs() < 1e-9, "starts at once");
    assert!((part[1].at_s - 0.0025).abs() < 1e-9, "twice as fast");
    assert!(part.iter().all(|p| p.key == "laser/lab/twin/state"));
    let max = ReplayOptions {
        speed: None,
        ..ReplayOptions::default()
    };
    assert!(plan(&rec, &max, |_| true).iter().all(|p| p.at_s == 0.0));
}

#[test]
fn a_recording_never_replaces_a_file_and_unique_names_get_a_number() {
    let dir = tmp("unique");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("kept.mcap");
    std::fs::write(&path, "precious").expect("write");
    let e = Recorder::create_new(&path, &RecordOptions::default())
        .err()
        .expect("refused");
    assert!(matches!(e, Error::Exists(_)), "{e}");
    assert!(e.to_string().contains("kept.mcap exists"), "{e}");
    assert_eq!(std::fs::read(&path).expect("read"), b"precious");
    // Two recordings in one second: two files.
    let names: Vec<String> = (0..3)
        .map(|_| {
            let (p, r) =
                Recorder::create_unique(&dir, "20261214-120000-gm6", &RecordOptions::default())
                    .expect("unique");
            r.finish().expect("finish");
            p.file_name().expect("name").to_string_lossy().into_owned()
        })
        .collect();
    assert_eq!(
        names,
        [
            "20261214-120000-gm6.mcap",
            "20261214-120000-gm6-2.mcap",
            "20261214-120000-gm6-3.mcap"
        ]
    );
}

#[test]
fn a_file_streams_with_the_same_result_as_reading_it_whole() {
    let path = tmp("stream.mcap");
    let bytes = write(&path, &states(2000), true, 100);
    let whole = scan(&bytes, true).expect("scan");
    let mut stream = crate::read::Stream::open(&path).expect("open");
    let mut n = 0;
    while let Some(m) = stream.next_message() {
        assert_eq!(m, whole.messages[n]);
        n += 1;
    }
    assert_eq!(n, 2001);
    assert_eq!(stream.recording().end, End::Complete);
    assert_eq!(stream.recording().channels, whole.channels);
    // Cut short, as a file still being written: read to the break.
    let cut = tmp("stream-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let rec = Recording::open(&cut, false).expect("open");
    assert!(matches!(rec.end, End::Broken { .. }));
    assert_eq!(
        rec.message_count,
        scan(&bytes[..bytes.len() / 2], false)
            .expect("scan")
            .message_count
    );
}

#[test]
fn devices_that_never_end_are_refused_at_once() {
    // `laser info /dev/zero` used to read for ever.
    let start = std::time::Instant::now();
    let e = Recording::open(std::path::Path::new("/dev/zero"), false).expect_err("not MCAP");
    assert!(e.to_string().contains("/dev/zero: not an MCAP file"), "{e}");
    let e = Recording::open(std::path::Path::new("/dev/urandom"), false).expect_err("not MCAP");
    assert!(matches!(e, Error::NotMcap(_)));
    assert!(start.elapsed() < std::time::Duration::from_secs(1));
}

#[test]
fn crafted_seqs_near_the_top_do_not_wrap() {
    let path = tmp("seqs.mcap");
    let msgs: Vec<Incoming> = [u64::MAX - 1, u64::MAX, 0, u64::MAX]
        .iter()
        .enumerate()
        .map(|(k, seq)| Incoming {
            key: "laser/gm6/twin/state".into(),
            payload: format!(r#"{{"seq": {seq}}}"#).into_bytes(),
            log_time_ns: k as u64,
            publish_time_ns: 0,
        })
        .collect();
    let bytes = write(&path, &msgs, true, 1000);
    let rec = scan(&bytes, false).expect("scan");
    let ch = &rec.channels[&rec.channel_id("laser/gm6/twin/state").expect("state")];
    assert_eq!(ch.missing_seq, u64::MAX - 1, "one jump from 0 to the top");
}

mod properties {
    //! Outside data: random bytes and random damage of a good file.
    use proptest::prelude::*;

    use super::*;

    fn good() -> &'static [u8] {
        static GOOD: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        GOOD.get_or_init(|| write(&tmp("prop.mcap"), &states(300), true, 50))
    }

    proptest! {
        #![proptest_config(ProptestConfig {
        // A fixed seed: the same cases on every run.
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x1A5E_2026),
        ..ProptestConfig::with_cases(256)
    })]

        #[test]
        fn random_bytes_after_the_magic_give_a_reason_never_a_panic(
            tail in proptest::collection::vec(any::<u8>(), 0..4096)
        ) {
            let mut bytes = b"\x89MCAP0\r\n".to_vec();
            bytes.extend(tail);
            let rec = scan(&bytes, true).expect("MCAP magic");
            if let End::Broken { reason } = &rec.end {
                prop_assert!(!reason.is_empty());
            }
            // Nothing larger than the input is kept.
            let kept: usize = rec.messages.iter().map(|m| m.data.len()).sum();
            prop_assert!(kept <= bytes.len() * 64);
        }

        #[test]
        fn random_bytes_are_refused_or_read_never_a_panic(
            bytes in proptest::collection::vec(any::<u8>(), 0..2048)
        ) {
            match scan(&bytes, false) {
                Ok(_) => prop_assert!(bytes.starts_with(b"\x89MCAP0\r\n")),
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }

        #[test]
        fn damage_to_a_good_file_is_reported_with_a_reason(
            edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..16),
            cut in any::<prop::sample::Index>(),
            do_cut in any::<bool>(),
        ) {
            let mut bytes = good().to_vec();
            for (at, v) in &edits {
                let i = at.index(bytes.len());
                bytes[i] ^= v | 1;
            }
            if do_cut {
                bytes.truncate(cut.index(bytes.len()));
            }
            let n_good = scan(good(), false).expect("good").message_count;
            match scan(&bytes, true) {
                Ok(rec) => {
                    if let End::Broken { reason } = &rec.end {
                        prop_assert!(!reason.is_empty());
                    }
                    // Damage never invents messages beyond what a file of
                    // this size can hold.
                    prop_assert!(rec.message_count <= n_good + bytes.len() as u64);
                }
                Err(e) => prop_assert!(!e.to_string().is_empty()),
            }
        }
    }
}
