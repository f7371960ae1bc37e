//! Numbers as the dashboard writes them, for the panels and the notes the
//! state composes.

/// A number with a unit, or a dash.
pub fn num(v: Option<f64>, digits: usize, unit: &str) -> String {
    match v {
        Some(v) if v.is_finite() => {
            let text = format!("{v:.digits$}");
            // No "-0.000": a value that rounds to zero is shown as zero.
            let text = match text.strip_prefix('-') {
                Some(rest) if rest.bytes().all(|b| b == b'0' || b == b'.') => rest.to_owned(),
                _ => text,
            };
            format!("{text}{unit}")
        }
        _ => "-".to_owned(),
    }
}

/// A gain in a short, exact-enough form.
pub fn gain(v: f64) -> String {
    if v == 0.0 {
        "0".to_owned()
    } else if (1e-3..1e4).contains(&v.abs()) {
        let digits = (3 - v.abs().log10().floor() as i32).clamp(0, 6) as usize;
        format!("{v:.digits$}")
    } else {
        format!("{v:.3e}")
    }
}
