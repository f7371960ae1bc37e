//! A small plotting widget: line series on linear or log-x axes, drawn
//! with Braille dots (2x4 per cell) or, in ASCII mode, one character per
//! cell. Ratatui's Chart has no log axis and no ASCII marker.

use ratatui::buffer::Buffer;
use ratatui::layout::Rect;
use ratatui::style::Style;
use ratatui::widgets::Widget;

/// One curve.
#[derive(Debug, Clone)]
pub struct Series<'a> {
    /// Points in data coordinates (x before any log).
    pub points: &'a [(f64, f64)],
    /// Its style.
    pub style: Style,
    /// The character used in ASCII mode.
    pub ascii: char,
}

/// A straight line across the plot at a data value, with a label.
#[derive(Debug, Clone)]
pub struct Rule {
    /// Vertical (at an x value) or horizontal (at a y value).
    pub vertical: bool,
    /// Where, in data coordinates (x before any log).
    pub at: f64,
    /// Style of the line.
    pub style: Style,
}

/// The plot.
#[derive(Debug, Clone)]
pub struct Plot<'a> {
    /// The curves, drawn in order.
    pub series: Vec<Series<'a>>,
    /// Lines across the plot, drawn first.
    pub rules: Vec<Rule>,
    /// X range (data coordinates).
    pub x: (f64, f64),
    /// Y range.
    pub y: (f64, f64),
    /// X axis is logarithmic (base 10).
    pub log_x: bool,
    /// Draw with ASCII characters instead of Braille.
    pub ascii: bool,
}

/// Braille dot bits for (column 0..2, row 0..4) within a cell.
const BRAILLE: [[u8; 4]; 2] = [[0x01, 0x02, 0x04, 0x40], [0x08, 0x10, 0x20, 0x80]];

impl Plot<'_> {
    fn fx(&self, x: f64) -> Option<f64> {
        if self.log_x {
            (x > 0.0).then(|| x.log10())
        } else {
            Some(x)
        }
    }

    /// Maps a data point to sub-cell coordinates (`sx`, `sy` from the top
    /// left), `None` when outside.
    fn map(&self, area: Rect, sub: (u16, u16), x: f64, y: f64) -> Option<(u16, u16)> {
        let (x0, x1) = (self.fx(self.x.0)?, self.fx(self.x.1)?);
        let xv = self.fx(x)?;
        let (y0, y1) = self.y;
        if !(xv.is_finite() && y.is_finite()) || x1 <= x0 || y1 <= y0 {
            return None;
        }
        let w = f64::from(area.width * sub.0);
        let h = f64::from(area.height * sub.1);
        let u = (xv - x0) / (x1 - x0);
        let v = (y1 - y) / (y1 - y0);
        if !(0.0..=1.0).contains(&u) || !(0.0..=1.0).contains(&v) {
            return None;
        }
        let sx = ((u * (w - 1.0)).round() as u16).min(area.width * sub.0 - 1);
        let sy = ((v * (h - 1.0)).round() as u16).min(area.height * sub.1 - 1);
        Some((sx, sy))
    }

    /// The cell of `area` where a data point falls, `None` outside.
    #[must_use]
    pub fn cell_of(&self, area: Rect, x: f64, y: f64) -> Option<(u16, u16)> {
        let sub = if self.ascii { (1, 1) } else { (2, 4) };
        let (sx, sy) = self.map(area, sub, x, y)?;
        Some((area.x + sx / sub.0, area.y + sy / sub.1))
    }

    /// Draws `rule` across the whole plot.
    fn draw_rule(&self, rule: &Rule, area: Rect, sub: (u16, u16), buf: &mut Buffer) {
        let (ch, cells): (&str, Vec<(u16, u16)>) = if rule.vertical {
            let Some((sx, _)) = self.map(area, sub, rule.at, self.y.0) else {
                return;
            };
            let col = sx / sub.0;
            (
                if self.ascii { "|" } else { "│" },
                (0..area.height).map(|r| (col, r)).collect(),
            )
        } else {
            let xmid = if self.log_x {
                self.x.0
            } else {
                0.5 * (self.x.0 + self.x.1)
            };
            let Some((_, sy)) = self.map(area, sub, xmid, rule.at) else {
                return;
            };
            let row = sy / sub.1;
            (
                if self.ascii { "-" } else { "┈" },
                (0..area.width).map(|c| (c, row)).collect(),
            )
        };
        for (c, r) in cells {
            buf[(area.x + c, area.y + r)]
                .set_symbol(ch)
                .set_style(rule.style);
        }
    }

    /// The dots of `series`, per cell row by row: Braille bits, or 1 for a
    /// cell hit in ASCII mode.
    fn dots(&self, series: &Series, area: Rect, sub: (u16, u16)) -> Vec<u8> {
        let mut dots = vec![0u8; usize::from(area.width) * usize::from(area.height)];
        let mut plot = |sx: u16, sy: u16| {
            let (c, r) = (sx / sub.0, sy / sub.1);
            let i = usize::from(r) * usize::from(area.width) + usize::from(c);
            dots[i] |= if self.ascii {
                1
            } else {
                BRAILLE[usize::from(sx % 2)][usize::from(sy % 4)]
            };
        };
        // Join consecutive points so that steep parts stay connected.
        let mut prev: Option<(u16, u16)> = None;
        for &(x, y) in series.points {
            let Some(p) = self.map(area, sub, x, y) else {
                prev = None;
                continue;
            };
            match prev {
                Some(q) => {
                    let (dx, dy) = (
                        i32::from(p.0) - i32::from(q.0),
                        i32::from(p.1) - i32::from(q.1),
                    );
                    let n = dx.abs().max(dy.abs()).max(1);
                    for k in 1..=n {
                        let sx = i32::from(q.0) + dx * k / n;
                        let sy = i32::from(q.1) + dy * k / n;
                        plot(sx as u16, sy as u16);
                    }
                }
                None => plot(p.0, p.1),
            }
            prev = Some(p);
        }
        dots
    }

    /// Sets the cells that `dots` hit in the style of `series`.
    fn paint(&self, series: &Series, dots: &[u8], area: Rect, buf: &mut Buffer) {
        for (i, &bits) in dots.iter().enumerate() {
            if bits == 0 {
                continue;
            }
            let c = (i % usize::from(area.width)) as u16;
            let r = (i / usize::from(area.width)) as u16;
            let cell = &mut buf[(area.x + c, area.y + r)];
            if self.ascii {
                cell.set_char(series.ascii);
            } else {
                // Merge with dots of earlier series in the same cell.
                let old = cell.symbol().chars().next().map_or(0, |ch| {
                    let v = u32::from(ch);
                    if (0x2800..=0x28ff).contains(&v) {
                        (v - 0x2800) as u8
                    } else {
                        0
                    }
                });
                let ch = char::from_u32(0x2800 + u32::from(bits | old)).unwrap_or('⣿');
                cell.set_char(ch);
            }
            cell.set_style(series.style);
        }
    }
}

impl Widget for &Plot<'_> {
    fn render(self, area: Rect, buf: &mut Buffer) {
        if area.width == 0 || area.height == 0 {
            return;
        }
        let sub = if self.ascii { (1, 1) } else { (2, 4) };
        for rule in &self.rules {
            self.draw_rule(rule, area, sub, buf);
        }
        for series in &self.series {
            let dots = self.dots(series, area, sub);
            self.paint(series, &dots, area, buf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(buf: &Buffer) -> Vec<String> {
        (0..buf.area.height)
            .map(|y| (0..buf.area.width).map(|x| buf[(x, y)].symbol()).collect())
            .collect()
    }

    #[test]
    fn ascii_diagonal_goes_corner_to_corner() {
        let pts = [(0.0, 0.0), (1.0, 1.0)];
        let plot = Plot {
            series: vec![Series {
                points: &pts,
                style: Style::default(),
                ascii: '*',
            }],
            rules: vec![],
            x: (0.0, 1.0),
            y: (0.0, 1.0),
            log_x: false,
            ascii: true,
        };
        let mut buf = Buffer::empty(Rect::new(0, 0, 4, 4));
        (&plot).render(buf.area, &mut buf);
        assert_eq!(text(&buf), ["   *", "  * ", " *  ", "*   "]);
    }

    #[test]
    fn log_axis_puts_decades_evenly_and_rules_mark_values() {
        let pts = [(1.0, 0.0), (10.0, 0.0), (100.0, 0.0)];
        let plot = Plot {
            series: vec![Series {
                points: &pts,
                style: Style::default(),
                ascii: 'o',
            }],
            rules: vec![Rule {
                vertical: true,
                at: 10.0,
                style: Style::default(),
            }],
            x: (1.0, 100.0),
            y: (-1.0, 1.0),
            log_x: true,
            ascii: true,
        };
        let mut buf = Buffer::empty(Rect::new(0, 0, 5, 3));
        (&plot).render(buf.area, &mut buf);
        assert_eq!(text(&buf), ["  |  ", "ooooo", "  |  "]);
    }

    #[test]
    fn braille_packs_two_by_four_dots_per_cell() {
        let pts = [(0.0, 1.0), (1.0, 1.0)];
        let plot = Plot {
            series: vec![Series {
                points: &pts,
                style: Style::default(),
                ascii: '*',
            }],
            rules: vec![],
            x: (0.0, 1.0),
            y: (0.0, 1.0),
            log_x: false,
            ascii: false,
        };
        let mut buf = Buffer::empty(Rect::new(0, 0, 1, 1));
        (&plot).render(buf.area, &mut buf);
        // Top row of both dot columns: bits 0x01 and 0x08.
        assert_eq!(text(&buf), ["\u{2809}"]);
    }
}
