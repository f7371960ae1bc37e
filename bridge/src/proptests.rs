//! Property tests of every decoder of outside data (JSON lines, binary
//! frames with their layouts, CSV rows, bus payloads) and of the clock
//! handling: nothing panics, nothing grows beyond what came in, and every
//! message is decoded or refused with a reason.

use std::time::Duration;

use proptest::prelude::*;
use twin::Axis;

use crate::decode::{self, DecodeError, FULL_LAYOUT, Layout, Sample, json_line, to_bytes};
use crate::{Follower, Refusal, Source};

/// Layout field names, the valid and a few that are not.
const NAMES: [&str; 17] = [
    "t_s",
    "yaw.v_cmd",
    "yaw.v_out",
    "yaw.current_a",
    "yaw.omega_rad_s",
    "pitch.v_cmd",
    "pitch.v_out",
    "pitch.current_a",
    "pitch.omega_rad_s",
    "camera.frame",
    "camera.x_px",
    "camera.y_px",
    "camera.found",
    "ignore",
    "_",
    "roll.v_cmd",
    "",
];

/// Any f64, NaN, infinities and huge values included.
fn any_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        -1e3..1e3f64,
        Just(0.0),
        Just(1.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(1e300),
    ]
}

/// A decoded message is a few samples, each of which checks; a refusal
/// says why in a bounded message.
fn well_formed(
    input_len: usize,
    r: &Result<Vec<Sample>, DecodeError>,
) -> Result<(), TestCaseError> {
    match r {
        Ok(samples) => {
            prop_assert!(samples.len() <= 3);
            for s in samples {
                prop_assert!(s.check().is_ok(), "{s:?}");
            }
        }
        Err(e) => {
            let why = e.to_string();
            prop_assert!(!why.is_empty());
            prop_assert!(why.len() <= 512 + input_len, "{}", why.len());
        }
    }
    Ok(())
}

/// A JSON line from random field values (some missing, some mistyped).
fn json_fields() -> impl Strategy<Value = String> {
    let value = prop_oneof![
        any_value().prop_map(|v| format!("{v:e}")),
        Just("null".to_owned()),
        Just("true".to_owned()),
        Just("\"yaw\"".to_owned()),
        Just("-1".to_owned()),
        Just("1e999".to_owned()),
        Just("18446744073709551616".to_owned()),
    ];
    let key = prop::sample::select(vec![
        "t_s",
        "axis",
        "v_cmd",
        "v_out",
        "current_a",
        "omega_rad_s",
        "frame",
        "x_px",
        "y_px",
        "found",
        "extra",
    ]);
    (
        prop::sample::select(vec!["amp", "camera", "gyro"]),
        prop::collection::vec((key, value), 0..12),
    )
        .prop_map(|(kind, fields)| {
            let body: Vec<String> = fields
                .into_iter()
                .map(|(k, v)| format!("\"{k}\": {v}"))
                .collect();
            format!("{{\"type\": \"{kind}\", {}}}", body.join(", "))
        })
}

proptest! {
    #![proptest_config(ProptestConfig {
        // A fixed seed: the same cases on every run.
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x1A5E_2026),
        ..ProptestConfig::with_cases(512)
    })]

    #[test]
    fn random_bytes_never_panic_any_decoder(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        well_formed(bytes.len(), &json_line(&bytes).map(|s| vec![s]))?;
        well_formed(bytes.len(), &decode::bus_amp(Axis::Pitch, &bytes).map(|s| vec![s]))?;
        well_formed(bytes.len(), &decode::bus_camera(&bytes).map(|s| vec![s]))?;
        let layout = Layout::new(&FULL_LAYOUT).expect("layout");
        well_formed(bytes.len(), &layout.binary(&bytes))?;
    }

    #[test]
    fn json_lines_of_random_fields_are_decoded_or_refused(line in json_fields()) {
        let r = json_line(line.as_bytes()).map(|s| vec![s]);
        well_formed(line.len(), &r)?;
    }

    #[test]
    fn binary_frames_of_any_layout_and_values_are_decoded_or_refused(
        names in prop::collection::vec(prop::sample::select(NAMES.to_vec()), 0..20),
        values in prop::collection::vec(any_value(), 0..24),
        bytes in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let Ok(layout) = Layout::new(&names) else { return Ok(()) };
        let frame = to_bytes(&values);
        well_formed(frame.len(), &layout.binary(&frame))?;
        well_formed(bytes.len(), &layout.binary(&bytes))?;
        // A frame of the layout's own size always decodes or says why.
        let mut sized = values.clone();
        sized.resize(layout.len(), 1.0);
        let r = layout.values(&sized);
        well_formed(0, &r)?;
    }

    #[test]
    fn csv_rows_of_random_cells_are_decoded_or_refused(
        cells in prop::collection::vec(
            prop_oneof![
                any_value().prop_map(|v| v.to_string()),
                "[ -~]{0,12}",
                Just("true".to_owned()),
                Just("1e20".to_owned()),
                Just("".to_owned()),
            ],
            0..16,
        ),
    ) {
        let layout = Layout::new(&FULL_LAYOUT).expect("layout");
        let cells: Vec<&str> = cells.iter().map(String::as_str).collect();
        let len = cells.iter().map(|c| c.len()).sum();
        well_formed(len, &layout.text(&cells))?;
        let yaw = Layout::new(&FULL_LAYOUT[..5]).expect("layout");
        well_formed(len, &yaw.text(&cells))?;
    }

}

proptest! {
    #![proptest_config(ProptestConfig {
        // A fixed seed: the same cases on every run.
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x1A5E_2026),
        ..ProptestConfig::with_cases(64)
    })]

    /// Any sequence of times: the source never passes on a time that is
    /// not after the last one of its stream, unless it counts a restart,
    /// and the model never simulates more than its bound per sample.
    #[test]
    fn any_clock_is_ordered_or_restarted_and_bounded(
        times in prop::collection::vec(
            prop_oneof![
                -1e300..1e300f64,
                -10.0..10.0f64,
                Just(0.0),
                Just(1e20),
            ],
            1..60,
        ),
    ) {
        let config = twin::Config::from_toml(twin::params::PAPER_TOML, "paper").expect("paper");
        let mut src = Source::new("prop", Duration::from_secs(1), 1e9);
        let mut follower = Follower::new(&config).expect("follower");
        let mut last: Option<f64> = None;
        let mut restarts = 0;
        for (k, t) in times.into_iter().enumerate() {
            let now = Duration::from_millis(k as u64);
            let s = Sample::Amp(Axis::Yaw, laser_bus::hw::HwAmp {
                t_s: t, v_cmd: 0.01, v_out: 0.0, current_a: 0.0, omega_rad_s: 0.1,
            });
            match src.take(now, || Ok(vec![s])) {
                Ok(a) => {
                    if a.restarted {
                        restarts += 1;
                    } else if let Some(l) = last {
                        prop_assert!(t > l, "{t} after {l}");
                    }
                    last = Some(t);
                    let before = follower.model_time_s();
                    let r = follower.take(&a.samples[0]);
                    prop_assert!(r.yaw.omega_residual.is_some_and(f64::is_finite));
                    let after = follower.model_time_s();
                    prop_assert!(
                        after == 0.0 || after - before <= crate::follow::MAX_GAP_S + 1e-3,
                        "{before} -> {after}"
                    );
                }
                Err(Refusal::OutOfOrder { .. }) => {}
                Err(e) => prop_assert!(false, "{e}"),
            }
        }
        prop_assert_eq!(src.status(Duration::ZERO).restarts, restarts);
    }
}
