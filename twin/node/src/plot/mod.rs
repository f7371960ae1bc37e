//! Pictures of the loop: a figure is panels stacked one above the other,
//! each with its curves, bands (the spread over the units the data
//! allows), marked points and level lines, drawn to SVG with `plotters`.
//! The same thing has the same colour in every figure ([`Role`]); every
//! axis says its quantity and unit.

pub mod kinds;

use anyhow::{Result, anyhow};
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

/// What a curve is: its colour everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The model (the twin's own loop, first gain set).
    Model,
    /// Another gain set drawn over it (`--compare`), by its place.
    Compare(usize),
    /// What was measured.
    Measured,
    /// A model fitted to a unit.
    Fitted,
    /// The paper's printed figures.
    Paper,
}

impl Role {
    /// The curve's colour.
    #[must_use]
    pub fn colour(self) -> RGBColor {
        match self {
            Role::Model => RGBColor(31, 119, 180),
            Role::Compare(i) => [
                RGBColor(214, 39, 40),
                RGBColor(44, 160, 44),
                RGBColor(148, 103, 189),
                RGBColor(140, 86, 75),
            ][i % 4],
            Role::Measured => RGBColor(0, 0, 0),
            Role::Fitted => RGBColor(255, 127, 14),
            Role::Paper => RGBColor(127, 127, 127),
        }
    }
}

/// One curve.
#[derive(Debug, Clone)]
pub struct Series {
    /// Its name in the legend.
    pub label: String,
    /// What it is.
    pub role: Role,
    /// Its points, in the panel's units (non-finite ones break the line).
    pub points: Vec<(f64, f64)>,
    /// Drawn dashed.
    pub dashed: bool,
}

/// A band between two curves at the same abscissae: the spread over the
/// units the data allows.
#[derive(Debug, Clone)]
pub struct Band {
    /// Its name in the legend.
    pub label: String,
    /// Whose spread (its colour, light).
    pub role: Role,
    /// The abscissae and the lower and upper ends there.
    pub points: Vec<(f64, f64, f64)>,
}

/// A marked point with its words (a margin, a crossover).
#[derive(Debug, Clone)]
pub struct Mark {
    /// Where, in the panel's units.
    pub at: (f64, f64),
    /// What it says.
    pub label: String,
    /// Whose it is.
    pub role: Role,
}

/// One panel of a figure.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// The abscissa's quantity and unit, `frequency (Hz)`.
    pub x_label: String,
    /// The ordinate's, `|L| (dB)`.
    pub y_label: String,
    /// A logarithmic abscissa.
    pub log_x: bool,
    /// The curves.
    pub series: Vec<Series>,
    /// The bands, drawn under the curves.
    pub bands: Vec<Band>,
    /// The marked points.
    pub marks: Vec<Mark>,
    /// Level lines (`0 dB`, `-180 deg`), with their words.
    pub levels: Vec<(f64, String)>,
    /// Lines of words in the panel's lower left corner (what the paper
    /// printed beside what was computed).
    pub notes: Vec<String>,
}

/// A figure: a title and its panels, top to bottom.
#[derive(Debug, Clone, Default)]
pub struct Figure {
    /// The title.
    pub title: String,
    /// The panels.
    pub panels: Vec<Panel>,
}

/// The figures of several gain sets drawn over each other: the first as
/// it is, each other's curves and marks in its own colour
/// ([`Role::Compare`]) and named `name: ..` in the legend; the levels,
/// bands and notes are the first's.
#[must_use]
pub fn overlay(mut figures: Vec<(String, Figure)>) -> Figure {
    if figures.is_empty() {
        return Figure::default();
    }
    let (_, mut first) = figures.remove(0);
    for (k, (name, other)) in figures.into_iter().enumerate() {
        let role = Role::Compare(k);
        for (panel, theirs) in first.panels.iter_mut().zip(other.panels) {
            panel
                .series
                .extend(theirs.series.into_iter().map(|s| Series {
                    label: format!("{name}: {}", s.label),
                    role,
                    ..s
                }));
            panel
                .marks
                .extend(theirs.marks.into_iter().map(|m| Mark { role, ..m }));
        }
    }
    first
}

/// The smallest and largest of `values` (finite ones), widened a little
/// (and made a span when they are equal).
fn span(values: impl Iterator<Item = f64>, log: bool) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return None;
    }
    if log {
        return Some((lo, if hi > lo { hi } else { lo * 10.0 }));
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        lo.abs().max(1.0) * 0.1
    };
    Some((lo - pad, hi + pad))
}

impl Panel {
    fn x_span(&self) -> Option<(f64, f64)> {
        let xs: Vec<f64> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .chain(self.bands.iter().flat_map(|b| b.points.iter().map(|p| p.0)))
            .chain(self.marks.iter().map(|m| m.at.0))
            .filter(|v| v.is_finite())
            .collect();
        let (lo, hi) = span(xs.iter().copied(), self.log_x)?;
        // An abscissa that starts at 0 (time) starts there.
        let first = xs.iter().copied().fold(f64::INFINITY, f64::min);
        Some(if !self.log_x && first >= 0.0 {
            (lo.max(first), hi)
        } else {
            (lo, hi)
        })
    }

    fn y_span(&self) -> Option<(f64, f64)> {
        let ys = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.1))
            .chain(
                self.bands
                    .iter()
                    .flat_map(|b| b.points.iter().flat_map(|p| [p.1, p.2])),
            )
            .chain(self.marks.iter().map(|m| m.at.1))
            .chain(self.levels.iter().map(|l| l.0));
        span(ys, false)
    }
}

/// Drawing units per pixel: the figure is drawn this many times larger
/// and shown at its size (plotters places points on whole units: at one
/// unit a pixel a slow slope would show steps).
const S: u32 = 4;

/// `n` pixels in drawing units.
const fn px(n: u32) -> u32 {
    n * S
}

/// `n` pixels in drawing units, signed.
#[allow(clippy::cast_possible_wrap)]
const fn ipx(n: i32) -> i32 {
    n * S as i32
}

/// The figure as an SVG document of `width` x `height` px.
///
/// # Errors
/// A panel with nothing to draw, or a size below 100 x 100 px.
pub fn svg(figure: &Figure, width: u32, height: u32) -> Result<String> {
    if width < 100 || height < 100 || width > 20_000 || height > 20_000 {
        anyhow::bail!("a picture of {width} x {height} px: each side must be from 100 to 20000");
    }
    if figure.panels.is_empty() {
        anyhow::bail!("the figure has no panel");
    }
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (px(width), px(height))).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let root = root
            .titled(&figure.title, ("sans-serif", px(18)))
            .map_err(draw_error)?;
        let areas = root.split_evenly((figure.panels.len(), 1));
        let mut named: Vec<&str> = Vec::new();
        for (area, panel) in areas.iter().zip(&figure.panels) {
            // A legend where the panel has a curve no panel above named.
            let labels: Vec<&str> = panel
                .series
                .iter()
                .map(|s| s.label.as_str())
                .chain(panel.bands.iter().map(|b| b.label.as_str()))
                .collect();
            let legend = labels.iter().any(|l| !named.contains(l));
            named.extend(labels);
            let (x0, x1) = panel
                .x_span()
                .ok_or_else(|| anyhow!("{}: nothing to draw", panel.y_label))?;
            let (y0, y1) = panel
                .y_span()
                .ok_or_else(|| anyhow!("{}: nothing to draw", panel.y_label))?;
            let mut builder = ChartBuilder::on(area);
            builder
                .margin(px(12))
                .x_label_area_size(px(40))
                .y_label_area_size(px(64));
            if panel.log_x {
                let chart = builder
                    .build_cartesian_2d((x0..x1).log_scale(), y0..y1)
                    .map_err(draw_error)?;
                draw_panel(chart, panel, legend)?;
            } else {
                let chart = builder
                    .build_cartesian_2d(x0..x1, y0..y1)
                    .map_err(draw_error)?;
                draw_panel(chart, panel, legend)?;
            }
        }
        root.present().map_err(draw_error)?;
    }
    // Shown at the size asked, the drawing's units in its view box.
    let drawn = format!("width=\"{}\" height=\"{}\"", px(width), px(height));
    let shown = format!("width=\"{width}\" height=\"{height}\"");
    Ok(out.replacen(&drawn, &shown, 1))
}

/// The figure as a PNG image of `width` x `height` px: its SVG rendered
/// with the machine's fonts.
///
/// # Errors
/// What [`svg`] refuses, or a machine without a font for the words.
pub fn png(figure: &Figure, width: u32, height: u32) -> Result<Vec<u8>> {
    png_of_svg(&svg(figure, width, height)?, width, height)
}

/// An SVG document rendered to PNG at `width` x `height` px.
///
/// # Errors
/// No font on the machine, an SVG that does not parse, or a size too
/// large to render.
pub fn png_of_svg(svg: &str, width: u32, height: u32) -> Result<Vec<u8>> {
    use resvg::{tiny_skia, usvg};
    let mut db = usvg::fontdb::Database::new();
    db.load_system_fonts();
    // The pictures ask for `sans-serif`: the first of the usual ones the
    // machine has, or any.
    let families: Vec<String> = db
        .faces()
        .filter_map(|f| f.families.first().map(|(name, _)| name.clone()))
        .collect();
    let Some(sans) = ["DejaVu Sans", "Liberation Sans", "Noto Sans", "Arial"]
        .iter()
        .map(|f| (*f).to_owned())
        .find(|f| families.contains(f))
        .or_else(|| families.first().cloned())
    else {
        anyhow::bail!(
            "no font on this machine for the picture's words: install one (Debian: \
             fonts-dejavu-core) or write SVG"
        );
    };
    db.set_sans_serif_family(sans);
    let fonts = usvg::FontdbResolver::new(move || db);
    let resolvers = usvg::Resolvers {
        font: &fonts,
        ..usvg::Resolvers::default()
    };
    let tree = usvg::Tree::from_str(svg, &usvg::Options::default(), &resolvers)
        .map_err(|e| anyhow!("the SVG: {e}"))?;
    let mut pixmap = tiny_skia::Pixmap::new(width, height)
        .ok_or_else(|| anyhow!("cannot make a {width} x {height} px image"))?;
    pixmap.fill(tiny_skia::Color::WHITE);
    let size = tree.size();
    let transform = tiny_skia::Transform::from_scale(
        width as f32 / size.width(),
        height as f32 / size.height(),
    );
    resvg::render(&tree, transform, &mut pixmap.as_mut());
    pixmap
        .encode_png()
        .map_err(|e| anyhow!("cannot encode the PNG: {e}"))
}

fn draw_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("cannot draw the picture: {e:?}")
}

/// The finite stretches of `points` (a NaN breaks the line).
fn stretches(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut out = vec![Vec::new()];
    for &p in points {
        if p.0.is_finite() && p.1.is_finite() {
            if let Some(last) = out.last_mut() {
                last.push(p);
            }
        } else if out.last().is_some_and(|l| !l.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

/// How the ticks of an axis spanning `span` read: enough decimals for
/// ticks about a tenth of the span apart, in powers of ten when that
/// takes more than four.
fn tick_format(span: f64) -> impl Fn(f64) -> String {
    let step = (span / 10.0).abs();
    let digits = if step > 0.0 && step.is_finite() {
        (-step.log10().floor()).max(0.0) as usize
    } else {
        1
    };
    move |v: f64| {
        let s = if digits > 4 {
            format!("{v:.1e}")
        } else {
            format!("{v:.digits$}")
        };
        // No "-0.0" at zero.
        match s.strip_prefix('-') {
            Some(rest) if rest.chars().all(|c| c == '0' || c == '.') => rest.to_owned(),
            _ => s,
        }
    }
}

/// One panel, with its legend when asked.
fn draw_panel<'a, X>(
    mut chart: ChartContext<'a, SVGBackend<'a>, Cartesian2d<X, RangedCoordf64>>,
    panel: &Panel,
    legend: bool,
) -> Result<()>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let y_tick = {
        let r = chart.y_range();
        tick_format(r.end - r.start)
    };
    let y_fmt = |v: &f64| y_tick(*v);
    chart
        .configure_mesh()
        .y_label_formatter(&y_fmt)
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style(("sans-serif", px(13)))
        .axis_desc_style(("sans-serif", px(14)))
        .x_label_offset(0)
        .set_all_tick_mark_size(px(4))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()
        .map_err(draw_error)?;
    let (xa, xb) = {
        let r = chart.x_range();
        (r.start, r.end)
    };
    for (level, words) in &panel.levels {
        let style = ShapeStyle::from(&RGBColor(90, 90, 90)).stroke_width(px(1));
        chart
            .draw_series(DashedLineSeries::new(
                [(xa, *level), (xb, *level)],
                ipx(6),
                ipx(4),
                style,
            ))
            .map_err(draw_error)?;
        chart
            .draw_series(std::iter::once(Text::new(
                words.clone(),
                (xa, *level),
                ("sans-serif", px(12))
                    .into_font()
                    .color(&RGBColor(90, 90, 90)),
            )))
            .map_err(draw_error)?;
    }
    for band in &panel.bands {
        let c = band.role.colour();
        let mut outline: Vec<(f64, f64)> = band.points.iter().map(|p| (p.0, p.2)).collect();
        outline.extend(band.points.iter().rev().map(|p| (p.0, p.1)));
        outline.retain(|p| p.0.is_finite() && p.1.is_finite());
        chart
            .draw_series(std::iter::once(Polygon::new(outline, c.mix(0.2).filled())))
            .map_err(draw_error)?
            .label(band.label.clone())
            .legend(move |(x, y)| {
                Rectangle::new(
                    [(x, y - ipx(5)), (x + ipx(18), y + ipx(5))],
                    c.mix(0.2).filled(),
                )
            });
    }
    for s in &panel.series {
        let c = s.role.colour();
        let style = ShapeStyle::from(&c).stroke_width(px(2));
        let mut first = true;
        for part in stretches(&s.points) {
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(part, ipx(8), ipx(5), style))
            } else {
                chart.draw_series(LineSeries::new(part, style))
            }
            .map_err(draw_error)?;
            if first {
                drawn
                    .label(s.label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + ipx(18), y)], style));
                first = false;
            }
        }
    }
    for m in &panel.marks {
        let c = m.role.colour();
        chart
            .draw_series([EmptyElement::at(m.at) + Circle::new((0, 0), px(4), c.filled())])
            .map_err(draw_error)?;
        chart
            .draw_series(std::iter::once(Text::new(
                m.label.clone(),
                m.at,
                ("sans-serif", px(12)).into_font().color(&c),
            )))
            .map_err(draw_error)?;
    }
    // The notes, from the lower left corner up, in the area's pixels.
    let plain = chart.plotting_area().strip_coord_spec();
    let (_, h) = plain.dim_in_pixel();
    let n = panel.notes.len();
    for (k, line) in panel.notes.iter().enumerate() {
        let up = ipx(18) * i32::try_from(n - k).unwrap_or(0);
        let y = i32::try_from(h).unwrap_or(0) - up;
        plain
            .draw(&Text::new(
                line.clone(),
                (ipx(8), y),
                ("sans-serif", px(12))
                    .into_font()
                    .color(&RGBColor(80, 80, 80)),
            ))
            .map_err(draw_error)?;
    }
    if !legend {
        return Ok(());
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font(("sans-serif", px(12)))
        .legend_area_size(ipx(24))
        .margin(ipx(8))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(150, 150, 150))
        .draw()
        .map_err(draw_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure() -> Figure {
        let points: Vec<(f64, f64)> = (1..100)
            .map(|k| (f64::from(k), f64::from(k).ln()))
            .collect();
        Figure {
            title: "a test".into(),
            panels: vec![
                Panel {
                    x_label: "frequency (Hz)".into(),
                    y_label: "|L| (dB)".into(),
                    log_x: true,
                    series: vec![Series {
                        label: "model".into(),
                        role: Role::Model,
                        points: points.clone(),
                        dashed: false,
                    }],
                    marks: vec![Mark {
                        at: (10.0, 2.3),
                        label: "GM here".into(),
                        role: Role::Model,
                    }],
                    levels: vec![(0.0, "0 dB".into())],
                    ..Panel::default()
                },
                Panel {
                    x_label: "time (s)".into(),
                    y_label: "angle (rad)".into(),
                    series: vec![Series {
                        label: "paper".into(),
                        role: Role::Paper,
                        points: vec![(0.0, 0.0), (1.0, f64::NAN), (2.0, 1.0), (3.0, 1.5)],
                        dashed: true,
                    }],
                    bands: vec![Band {
                        label: "spread".into(),
                        role: Role::Model,
                        points: vec![(0.0, -0.1, 0.1), (3.0, 1.0, 2.0)],
                    }],
                    ..Panel::default()
                },
            ],
        }
    }

    #[test]
    fn a_figure_is_an_svg_of_the_size_asked_with_its_words() {
        let text = svg(&figure(), 640, 480).expect("svg");
        assert!(
            text.starts_with(r#"<svg width="640" height="480" viewBox="0 0 2560 1920""#),
            "{}",
            &text[..100]
        );
        for words in [
            "a test",
            "frequency (Hz)",
            "|L| (dB)",
            "time (s)",
            "GM here",
            "0 dB",
            "spread",
            "model",
        ] {
            assert!(text.contains(words), "{words}");
        }
        // The model's colour, and the paper's, are theirs.
        assert!(text.contains("#1F77B4"), "the model's blue");
        assert!(text.contains("#7F7F7F"), "the paper's grey");
        assert!(text.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn a_silly_size_or_nothing_to_draw_is_refused() {
        assert!(svg(&figure(), 10, 480).is_err());
        assert!(svg(&Figure::default(), 640, 480).is_err());
        let empty = Figure {
            title: "x".into(),
            panels: vec![Panel::default()],
        };
        let e = svg(&empty, 640, 480).expect_err("nothing");
        assert!(e.to_string().contains("nothing to draw"), "{e}");
        // NaN breaks a line into its finite stretches.
        assert_eq!(
            stretches(&[(0.0, 1.0), (1.0, f64::NAN), (2.0, 1.0), (3.0, 2.0)]).len(),
            2
        );
    }
}
