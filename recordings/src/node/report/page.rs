//! The report as one HTML page: inline CSS and SVG, nothing fetched, no
//! script. Whatever a recording says (unit names, authors, change lines)
//! is escaped; the figures are drawn by [`twin_node::plot`], in the same
//! colours as everywhere (measured black, twin blue, fitted orange).

use std::fmt::Write as _;

use anyhow::Result;
use twin::Axis;
use twin::analysis::StepInfo;
use twin_node::plot::{self, Figure, Mark, Panel, Role, Series};

use super::{Identification, Report, Section, UnitReport};
use crate::frf::FrfResult;
use crate::validate::Validation;

/// Most step tests drawn per unit (all are in the table).
const MAX_STEP_FIGURES: usize = 12;

const STYLE: &str = "
body { font-family: sans-serif; max-width: 1100px; margin: 1em auto; padding: 0 1em; color: #222; }
h1 { font-size: 1.5em; } h2 { border-bottom: 2px solid #1f77b4; padding-bottom: .2em; margin-top: 2em; }
h3 { margin-top: 1.5em; }
table { border-collapse: collapse; margin: .5em 0; font-size: .9em; }
th, td { border: 1px solid #ccc; padding: .2em .5em; text-align: right; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
.missing { color: #8a5a00; background: #fff6e0; padding: .3em .6em; border-left: 4px solid #e0a000; }
.broken { color: #fff; background: #b00; padding: .5em; font-weight: bold; }
.key span { display: inline-block; margin-right: 1.5em; }
.key i { display: inline-block; width: 2em; height: 3px; vertical-align: middle; margin-right: .4em; }
figure { margin: .5em 0; } svg { max-width: 100%; height: auto; }
.small { color: #666; font-size: .85em; }
@media print { h2 { page-break-before: always; } figure { page-break-inside: avoid; } }
";

/// Text from the recording, safe in HTML.
fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c if c.is_control() && c != '\n' && c != '\t' => {
                let _ = write!(out, "\\u{{{:x}}}", c as u32);
            }
            c => out.push(c),
        }
    }
    out
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.filter(|v| v.is_finite())
        .map_or_else(|| "-".to_owned(), |v| format!("{v:.digits$}"))
}

fn ms(v: Option<f64>) -> String {
    num(v.map(|s| s * 1e3), 1)
}

/// A figure as inline SVG, or what stopped it.
fn figure(out: &mut String, f: &Figure, width: u32, height: u32) {
    match plot::svg(f, width, height) {
        Ok(svg) => {
            let body = svg.find("<svg").map_or(svg.as_str(), |i| &svg[i..]);
            let _ = writeln!(out, "<figure>{body}</figure>");
        }
        Err(e) => {
            let _ = writeln!(
                out,
                "<p class=\"missing\">figure not drawn: {}</p>",
                esc(&e.to_string())
            );
        }
    }
}

fn missing(out: &mut String, why: &str) {
    let _ = writeln!(out, "<p class=\"missing\">{}</p>", esc(why));
}

/// The page.
///
/// # Errors
/// None in practice (writing to a string); kept for the figures' sake.
pub(super) fn html(r: &Report) -> Result<String> {
    let mut o = String::new();
    let name = std::path::Path::new(&r.file)
        .file_name()
        .map_or_else(|| r.file.clone(), |n| n.to_string_lossy().into_owned());
    let _ = writeln!(
        o,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <title>Session report: {}</title><style>{STYLE}</style></head><body>",
        esc(&name)
    );
    let _ = writeln!(o, "<h1>Session report: {}</h1>", esc(&name));
    let start = r.start_unix_s.map_or_else(
        || "-".to_owned(),
        |s| twin::utc::readable(s.max(0.0) as u64),
    );
    let _ = writeln!(
        o,
        "<p>{} &middot; started {start} &middot; {:.1} s &middot; {} messages &middot; {} bytes</p>",
        esc(&r.file),
        r.duration_s,
        r.messages,
        r.bytes
    );
    if let Some(p) = &r.problem {
        let _ = writeln!(
            o,
            "<p class=\"broken\">This recording is cut short ({}): everything before the break \
             was read and is reported.</p>",
            esc(p)
        );
    }
    let _ = writeln!(
        o,
        "<p class=\"key\"><span><i style=\"background:#000\"></i>measured</span>\
         <span><i style=\"background:#1f77b4\"></i>twin</span>\
         <span><i style=\"background:#ff7f0e\"></i>fitted model</span></p>"
    );
    if r.units.len() > 1 {
        let _ = writeln!(
            o,
            "<h2>Units</h2><table><tr><th class=\"l\">unit</th><th>channels</th><th>messages</th></tr>"
        );
        for u in &r.units {
            let _ = writeln!(
                o,
                "<tr><td class=\"l\"><a href=\"#unit-{}\">{}</a></td><td>{}</td><td>{}</td></tr>",
                esc(&u.unit),
                esc(&u.unit),
                u.channels,
                u.messages
            );
        }
        o.push_str("</table>\n");
    }
    if r.reports.is_empty() {
        missing(
            &mut o,
            "nothing to report: the recording holds no unit's twin or hardware telemetry \
             (laser/<unit>/twin/... or .../hw/...)",
        );
    }
    for u in &r.reports {
        unit(&mut o, u);
    }
    o.push_str("</body></html>\n");
    Ok(o)
}

fn unit(o: &mut String, u: &UnitReport) {
    let _ = writeln!(
        o,
        "<section id=\"unit-{}\"><h2>Unit {}</h2>",
        esc(&u.unit),
        esc(&u.unit)
    );
    // The model.
    o.push_str("<h3 id=\"model\">Model</h3>\n");
    match &u.model {
        Some(m) => {
            let _ = writeln!(
                o,
                "<p>The twin ran <b>{}</b>{}; loop delay {} ms, {} states at {} Hz over {} s of \
                 twin time.</p>",
                esc(&m.name),
                m.fitted
                    .as_ref()
                    .map_or_else(String::new, |f| format!(" ({})", esc(f))),
                num(u.delay_ms, 2),
                u.states,
                num(u.state_rate_hz, 1),
                num(u.span_s.map(|(a, b)| b - a), 1)
            );
        }
        None => missing(o, "no twin/info: which model the twin ran is not recorded"),
    }
    if let Some(f) = &u.fitted {
        let _ = writeln!(
            o,
            "<p>Fitted model (<code>--config</code>): {}{}</p>",
            esc(&f.file),
            f.identified
                .as_ref()
                .map_or_else(String::new, |l| format!("<br><code>{}</code>", esc(l)))
        );
    }
    gains(o, u);
    steps(o, &u.steps);
    frf(o, u);
    identification(o, u);
    camera(o, u);
    pixel_error(o, u);
    if let Some(b) = &u.base {
        let _ = writeln!(
            o,
            "<h3 id=\"base\">Base motion</h3><p>{} states on a moving base; largest rate \
             roll {:.2}, pitch {:.2}, yaw {:.2} deg/s; the dot's jitter RMS {} cm (x), {} cm (y); \
             feed-forward {}.</p>",
            b.states,
            b.max_rate_dps[0],
            b.max_rate_dps[1],
            b.max_rate_dps[2],
            num(b.jitter_rms_cm[0], 4),
            num(b.jitter_rms_cm[1], 4),
            if b.feedforward { "on" } else { "off" }
        );
    }
    o.push_str("<h3 id=\"missing\">Not in this recording</h3>\n");
    if u.missing.is_empty() {
        o.push_str("<p>Every section has data.</p>\n");
    } else {
        o.push_str("<ul>\n");
        for m in &u.missing {
            let _ = writeln!(o, "<li>{}</li>", esc(m));
        }
        o.push_str("</ul>\n");
    }
    o.push_str("</section>\n");
}

fn gains(o: &mut String, u: &UnitReport) {
    o.push_str("<h3 id=\"gains\">Gains and changes</h3>\n");
    if u.gains.kept.is_empty() {
        missing(o, "no twin/info: the gains in force are not recorded");
    } else {
        o.push_str(
            "<table><tr><th>twin time s</th><th>yaw Kp</th><th>Ki</th><th>Kd</th><th>N</th>\
             <th>pitch Kp</th><th>Ki</th><th>Kd</th><th>N</th></tr>\n",
        );
        for g in &u.gains.kept {
            let _ = writeln!(
                o,
                "<tr><td>{:.2}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td>\
                 <td>{}</td><td>{}</td><td>{}</td></tr>",
                g.t_s,
                g.yaw.kp,
                g.yaw.ki,
                g.yaw.kd,
                g.yaw.n,
                g.pitch.kp,
                g.pitch.ki,
                g.pitch.kd,
                g.pitch.n
            );
        }
        o.push_str("</table>\n");
    }
    if u.changes.total == 0 {
        o.push_str("<p>No change was recorded (twin/changes, hw/changes).</p>\n");
    } else {
        let _ = writeln!(
            o,
            "<p>{} changes{}{}:</p><table><tr><th class=\"l\">when (UTC)</th><th class=\"l\">who</th>\
             <th class=\"l\">from</th><th class=\"l\">command</th><th class=\"l\">what</th></tr>",
            u.changes.total,
            if u.changes.dropped() > 0 {
                format!(" ({} older ones not listed)", u.changes.dropped())
            } else {
                String::new()
            },
            if u.changes.unreadable > 0 {
                format!(", {} unreadable", u.changes.unreadable)
            } else {
                String::new()
            }
        );
        for c in &u.changes.kept {
            let _ = writeln!(
                o,
                "<tr><td class=\"l\">{}</td><td class=\"l\">{} ({})</td><td class=\"l\">{}</td>\
                 <td class=\"l\">{}</td><td class=\"l\">{}</td></tr>",
                twin::utc::readable(c.unix_s.max(0.0) as u64),
                esc(&c.by.name),
                esc(&c.by.id),
                esc(&c.by.from),
                esc(&c.command),
                esc(&c.what)
            );
        }
        o.push_str("</table>\n");
    }
    if u.events.total > 0 {
        let _ = writeln!(
            o,
            "<p>The hardware watch's verdicts on gain changes ({}):</p><table><tr>\
             <th>hw time s</th><th class=\"l\">verdict</th><th class=\"l\">trips</th></tr>",
            u.events.total
        );
        for e in &u.events.kept {
            let trips: Vec<String> = e.trip.iter().map(|t| esc(&t.message)).collect();
            let _ = writeln!(
                o,
                "<tr><td>{:.2}</td><td class=\"l\">{}</td><td class=\"l\">{}</td></tr>",
                e.t_s,
                esc(&format!("{:?}", e.kind)),
                if trips.is_empty() {
                    "-".to_owned()
                } else {
                    trips.join("<br>")
                }
            );
        }
        o.push_str("</table>\n");
    }
}

fn os(i: Option<&StepInfo>) -> String {
    num(i.map(|i| i.overshoot_pct), 1)
}

fn steps(o: &mut String, steps: &Section<Validation>) {
    o.push_str("<h3 id=\"steps\">Step tests</h3>\n");
    let v = match steps {
        Section::Found(v) => v,
        Section::Missing { missing: why } => return missing(o, why),
    };
    let _ = writeln!(
        o,
        "<p>The twin on its simulated time, the hardware on its own (offset {:.6} s, from {}).{}</p>",
        v.hw_clock_offset_s,
        v.aligned_from,
        v.camera_latency_ms.map_or_else(String::new, |l| format!(
            " Camera delivery latency: median {:.1} ms, p99 {:.1} ms.",
            l.median, l.p99
        ))
    );
    if v.tests.is_empty() {
        return missing(o, "no aim steps with both twin and camera data");
    }
    let with_model = v.tests.iter().any(|t| t.model.is_some());
    let _ = writeln!(
        o,
        "<table><tr><th>#</th><th class=\"l\">axis</th><th>at s</th><th>step cm</th>\
         <th>rise ms</th><th>(twin)</th>{}<th>settle ms</th><th>(twin)</th>{}<th>OS %</th><th>(twin)</th>{}\
         <th>NRMSE %</th>{}<th class=\"l\">window ended by</th><th class=\"l\">gains kp ki kd n</th></tr>",
        if with_model { "<th>(fitted)</th>" } else { "" },
        if with_model { "<th>(fitted)</th>" } else { "" },
        if with_model { "<th>(fitted)</th>" } else { "" },
        if with_model { "<th>(fitted)</th>" } else { "" },
    );
    for (k, t) in v.tests.iter().enumerate() {
        let m = |s: String| {
            if with_model {
                format!("<td>{s}</td>")
            } else {
                String::new()
            }
        };
        let _ = writeln!(
            o,
            "<tr><td>{}</td><td class=\"l\">{}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td><td>{}</td>{}\
             <td>{}</td><td>{}</td>{}<td>{}</td><td>{}</td>{}<td>{}</td>{}<td class=\"l\">{}</td>\
             <td class=\"l\">{}</td></tr>",
            k + 1,
            t.axis,
            t.at_s,
            t.step_cm,
            ms(t.real.and_then(|i| i.rise_time_s)),
            ms(t.twin.and_then(|i| i.rise_time_s)),
            m(ms(t.model.and_then(|i| i.rise_time_s))),
            ms(t.real.and_then(|i| i.settling_time_s)),
            ms(t.twin.and_then(|i| i.settling_time_s)),
            m(ms(t.model.and_then(|i| i.settling_time_s))),
            os(t.real.as_ref()),
            os(t.twin.as_ref()),
            m(os(t.model.as_ref())),
            num(t.nrmse_pct, 1),
            m(num(t.model_nrmse_pct, 1)),
            t.ended_by,
            t.gains.map_or_else(
                || "unknown".to_owned(),
                |g| format!("{} {} {} {}", g.kp, g.ki, g.kd, g.n)
            ),
        );
    }
    o.push_str("</table>\n");
    for (k, t) in v.tests.iter().enumerate().take(MAX_STEP_FIGURES) {
        // The transient, not the whole window: three times the models'
        // settling (a noisy camera's may never settle), at least a second.
        let settled = [t.twin, t.model]
            .iter()
            .flatten()
            .filter_map(|i| i.settling_time_s)
            .fold(0.0, f64::max);
        let shown = (3.0 * settled).max(1.0);
        let upto = |c: &[(f64, f64)]| -> Vec<(f64, f64)> {
            c.iter().copied().filter(|p| p.0 <= shown).collect()
        };
        let mut series = vec![
            Series {
                label: "measured (camera)".to_owned(),
                role: Role::Measured,
                points: upto(&t.curves.real),
                dashed: false,
            },
            Series {
                label: "twin".to_owned(),
                role: Role::Model,
                points: upto(&t.curves.twin),
                dashed: false,
            },
        ];
        let mut notes = Vec::new();
        if !t.curves.model.is_empty() {
            // A model that runs away would flatten the measured response
            // to a line: past three steps it leaves the plot, and says so.
            let bound = 3.0 * t.step_cm.abs();
            let mut points = upto(&t.curves.model);
            let away = points.iter().filter(|p| p.1.abs() > bound).count();
            for p in &mut points {
                if p.1.abs() > bound {
                    p.1 = f64::NAN;
                }
            }
            if away > 0 {
                notes.push(format!(
                    "the fitted model leaves the plot (beyond 3 steps; overshoot {} %)",
                    os(t.model.as_ref())
                ));
            }
            series.push(Series {
                label: "fitted model".to_owned(),
                role: Role::Fitted,
                points,
                dashed: true,
            });
        }
        let f = Figure {
            title: format!(
                "Step {}: {} {:+.2} cm at {:.2} s",
                k + 1,
                t.axis,
                t.step_cm,
                t.at_s
            ),
            panels: vec![Panel {
                x_label: "time after the step (s)".to_owned(),
                y_label: "dot displacement (cm)".to_owned(),
                series,
                levels: vec![(t.step_cm, "aim".to_owned())],
                notes,
                ..Panel::default()
            }],
        };
        figure(o, &f, 900, 300);
    }
    if v.tests.len() > MAX_STEP_FIGURES {
        let _ = writeln!(
            o,
            "<p class=\"small\">The first {MAX_STEP_FIGURES} of {} tests drawn; all are in the table.</p>",
            v.tests.len()
        );
    }
}

/// A measured loop over the model's: magnitude, phase, coherence.
fn bode(r: &FrfResult) -> Figure {
    let pts = |f: &dyn Fn(&crate::frf::Line) -> Option<f64>| -> Vec<(f64, f64)> {
        r.lines
            .iter()
            .filter_map(|l| Some((l.freq_hz, f(l)?)))
            .collect()
    };
    let measured_mag = pts(&|l| Some(l.open.mag_db));
    let measured_phase = pts(&|l| Some(l.open.phase_deg));
    let model_mag = pts(&|l| Some(l.model.mag_db));
    let model_phase = pts(&|l| Some(l.model.phase_deg));
    let coherence = pts(&|l| l.open.coherence);
    let s = |label: &str, role, points, dashed| Series {
        label: label.to_owned(),
        role,
        points,
        dashed,
    };
    let mut mag_marks = Vec::new();
    let mut phase_marks = Vec::new();
    if let (Some(pm), Some(wc)) = (r.measured.phase_margin_deg, r.measured.crossover_hz) {
        mag_marks.push(Mark {
            at: (wc, 0.0),
            label: format!("crossover {wc:.2} Hz"),
            role: Role::Measured,
        });
        phase_marks.push(Mark {
            at: (wc, pm - 180.0),
            label: format!("PM {pm:.1} deg"),
            role: Role::Measured,
        });
    }
    if let (Some(gm), Some(w)) = (r.measured.gain_margin_db, r.measured.phase_crossover_hz) {
        mag_marks.push(Mark {
            at: (w, -gm),
            label: format!("GM {gm:.1} dB"),
            role: Role::Measured,
        });
    }
    let mut panels = vec![
        Panel {
            x_label: "frequency (Hz)".to_owned(),
            y_label: "|L| (dB)".to_owned(),
            log_x: true,
            series: vec![
                s("measured", Role::Measured, measured_mag, false),
                s("model", Role::Model, model_mag, true),
            ],
            marks: mag_marks,
            levels: vec![(0.0, "0 dB".to_owned())],
            ..Panel::default()
        },
        Panel {
            x_label: "frequency (Hz)".to_owned(),
            y_label: "phase of L (deg)".to_owned(),
            log_x: true,
            series: vec![
                s("measured", Role::Measured, measured_phase, false),
                s("model", Role::Model, model_phase, true),
            ],
            marks: phase_marks,
            levels: vec![(-180.0, "-180 deg".to_owned())],
            ..Panel::default()
        },
    ];
    if !coherence.is_empty() {
        panels.push(Panel {
            x_label: "frequency (Hz)".to_owned(),
            y_label: "coherence".to_owned(),
            log_x: true,
            series: vec![s("coherence", Role::Measured, coherence, false)],
            levels: vec![(twin::frf::MIN_COHERENCE, "used above".to_owned())],
            ..Panel::default()
        });
    }
    Figure {
        title: format!(
            "{} loop of {}, measured ({} source) over the model",
            r.axis,
            r.unit,
            r.source.name()
        ),
        panels,
    }
}

fn frf(o: &mut String, u: &UnitReport) {
    o.push_str("<h3 id=\"frf\">Frequency response</h3>\n");
    let mut any = false;
    for (axis, section) in &u.frf {
        let Section::Found(twin) = section else {
            continue;
        };
        any = true;
        for r in std::iter::once(twin).chain(u.frf_hw.get(axis).and_then(Section::found)) {
            let _ = writeln!(
                o,
                "<p>{axis}, {} source: {}.</p>",
                r.source.name(),
                esc(&crate::node::frf::measured_what(r))
            );
            let m = &r.measured;
            let d = &r.model;
            let _ = writeln!(
                o,
                "<table><tr><th class=\"l\"></th><th>PM deg</th><th>at Hz</th><th>GM dB</th>\
                 <th>at Hz</th><th class=\"l\">stable</th></tr>\
                 <tr><td class=\"l\">measured</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td></tr>\
                 <tr><td class=\"l\">model</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td></tr></table>",
                num(m.phase_margin_deg, 2),
                num(m.crossover_hz, 3),
                num(m.gain_margin_db, 2),
                num(m.phase_crossover_hz, 3),
                m.stable.map_or("-", |s| if s { "yes" } else { "NO" }),
                num(d.phase_margin_deg, 2),
                num(d.crossover_hz, 3),
                num(d.gain_margin_db, 2),
                num(d.phase_crossover_hz, 3),
                d.stable.map_or("-", |s| if s { "yes" } else { "NO" }),
            );
            for n in &r.notes {
                let _ = writeln!(o, "<p class=\"small\">note: {}</p>", esc(n));
            }
            figure(o, &bode(r), 900, 620);
        }
        if let Some(Section::Missing { missing: why }) = u.frf_hw.get(axis) {
            missing(o, &format!("{axis}, hw source: {why}"));
        }
    }
    if !any {
        missing(
            o,
            "no excitation (twin/excite) in this recording: `laser tui` key x, or cmd/excite, \
             runs one",
        );
    }
}

fn identification(o: &mut String, u: &UnitReport) {
    o.push_str("<h3 id=\"identify\">Identification</h3>\n");
    for (axis, section) in &u.identify {
        let Identification { found, .. } = match section {
            Section::Found(i) => i,
            Section::Missing { missing: why } => {
                missing(o, &format!("{axis}: {why}"));
                continue;
            }
        };
        let _ = writeln!(
            o,
            "<p>{axis}: {} samples, from the paper's plant; {}.</p>",
            found.samples,
            if found.trusted() {
                "the fit is trusted".to_owned()
            } else {
                format!(
                    "FLAGGED: {}",
                    esc(&found
                        .problems
                        .iter()
                        .map(ToString::to_string)
                        .collect::<Vec<_>>()
                        .join("; "))
                )
            }
        );
        o.push_str(
            "<table><tr><th class=\"l\">parameter</th><th>value</th><th>std</th><th>std %</th>\
             <th class=\"l\"></th></tr>\n",
        );
        for (key, e) in &found.params {
            let flag = if e.fixed {
                "fixed"
            } else if e.identifiable {
                ""
            } else {
                "not identifiable"
            };
            let _ = writeln!(
                o,
                "<tr><td class=\"l\">{}</td><td>{:.6e}</td><td>{}</td><td>{}</td><td class=\"l\">{flag}</td></tr>",
                key.key(),
                e.value,
                e.std.map_or_else(|| "-".to_owned(), |s| format!("{s:.3e}")),
                e.std.map_or_else(
                    || "-".to_owned(),
                    |s| format!("{:.2}", 100.0 * s / e.value.abs())
                ),
            );
        }
        if let Some(l) = &found.camera_latency_ms {
            let _ = writeln!(
                o,
                "<tr><td class=\"l\">camera latency</td><td>{:.2} ms</td><td>{}</td><td></td>\
                 <td class=\"l\">{}</td></tr>",
                l.value,
                l.std
                    .map_or_else(|| "-".to_owned(), |s| format!("{s:.2} ms")),
                if l.measured { "" } else { "not measured" }
            );
        }
        o.push_str("</table>\n<p>Fit (normalised RMS error): ");
        let fit: Vec<String> = found
            .fit_pct
            .iter()
            .map(|(k, v)| format!("{k} {v:.2} %"))
            .collect();
        o.push_str(&fit.join(", "));
        o.push_str("</p>\n");
        for w in &found.warnings {
            let _ = writeln!(o, "<p class=\"small\">warning: {}</p>", esc(w));
        }
        let panels: Vec<Panel> = found
            .residuals
            .iter()
            .filter(|(_, r)| !r.is_empty())
            .map(|(k, r)| Panel {
                x_label: "hardware time (s)".to_owned(),
                y_label: format!("{k} residual ({})", unit_of(k)),
                series: vec![Series {
                    label: "measured - fitted model".to_owned(),
                    role: Role::Fitted,
                    points: r.clone(),
                    dashed: false,
                }],
                levels: vec![(0.0, String::new())],
                ..Panel::default()
            })
            .collect();
        if !panels.is_empty() {
            let h = 60 + 200 * panels.len() as u32;
            let f = Figure {
                title: format!("{axis} identification: residuals of the fitted plant"),
                panels,
            };
            figure(o, &f, 900, h);
        }
    }
}

fn unit_of(signal: &str) -> &'static str {
    match signal {
        "v_out" => "V",
        "current_a" => "A",
        "omega_rad_s" => "rad/s",
        _ => "px",
    }
}

fn camera(o: &mut String, u: &UnitReport) {
    o.push_str("<h3 id=\"camera\">Camera</h3>\n");
    let c = match &u.camera {
        Section::Found(c) => c,
        Section::Missing { missing: why } => return missing(o, why),
    };
    let _ = writeln!(
        o,
        "<p>{} frames at {} Hz, the dot found in {}; {} lost (the frame counter skipped them).{}</p>",
        c.frames,
        num(c.rate_hz, 2),
        c.found,
        c.lost,
        c.latency_ms.map_or_else(
            || " No amplifier telemetry to measure the delivery latency against.".to_owned(),
            |l| format!(
                " Delivery latency beyond the amplifiers': median {:.1} ms, p99 {:.1} ms over {} frames.",
                l.median, l.p99, l.frames
            )
        )
    );
    if let Some(h) = &c.histogram {
        // Bars as a stepped line.
        let mut points = Vec::new();
        for (k, n) in h.counts.iter().enumerate() {
            points.push((h.edges[k], *n as f64));
            points.push((h.edges[k + 1], *n as f64));
        }
        let f = Figure {
            title: "Camera delivery latency".to_owned(),
            panels: vec![Panel {
                x_label: "latency (ms)".to_owned(),
                y_label: "frames".to_owned(),
                series: vec![Series {
                    label: "frames per bin".to_owned(),
                    role: Role::Measured,
                    points,
                    dashed: false,
                }],
                levels: vec![(0.0, String::new())],
                ..Panel::default()
            }],
        };
        figure(o, &f, 900, 300);
    }
}

fn pixel_error(o: &mut String, u: &UnitReport) {
    o.push_str("<h3 id=\"pixel-error\">Pixel error</h3>\n");
    let mut panels = Vec::new();
    for axis in Axis::ALL {
        match u.pixel_error.get(&axis) {
            Some(Section::Found(e)) => {
                let _ = writeln!(
                    o,
                    "<p>{axis}: RMS {:.3} px, largest {:.2} px over {} states{}.</p>",
                    e.rms_px,
                    e.max_abs_px,
                    e.samples,
                    e.peak_hz
                        .map_or_else(String::new, |f| format!(", spectrum peak at {f:.2} Hz"))
                );
                if let Some(s) = &e.spectrum {
                    let points: Vec<(f64, f64)> = s
                        .freq_hz
                        .iter()
                        .zip(&s.density)
                        .skip(1)
                        .map(|(f, d)| (*f, 10.0 * d.max(1e-300).log10()))
                        .collect();
                    panels.push(Panel {
                        x_label: "frequency (Hz)".to_owned(),
                        y_label: format!("{axis} error density (dB px²/Hz)"),
                        log_x: true,
                        series: vec![Series {
                            label: format!("{axis}, {} segments", s.segments),
                            role: Role::Model,
                            points,
                            dashed: false,
                        }],
                        ..Panel::default()
                    });
                }
            }
            Some(Section::Missing { missing: why }) => missing(o, &format!("{axis}: {why}")),
            None => {}
        }
    }
    if !panels.is_empty() {
        let h = 60 + 240 * panels.len() as u32;
        let f = Figure {
            title: "Pixel error spectrum (the twin's controller's view)".to_owned(),
            panels,
        };
        figure(o, &f, 900, h);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_a_recording_says_is_escaped() {
        assert_eq!(
            esc("<script>alert('x')</script> & \u{1b}[2J"),
            "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; \\u{1b}[2J"
        );
    }
}
