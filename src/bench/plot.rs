//! `--plot FILE.svg`: the latency distribution of every stage and the end-to-end latency over
//! time, written as SVG by hand.
//!
//! Two panels. **Distribution**: for each stage (and the null relay's end to end) latency
//! against percentile on a "nines" axis (50, 90, 99, 99.9, 99.99 … evenly spaced, as
//! HdrHistogram's own plots do), so the tail is as visible as the median. **Over time**: every
//! frame's end-to-end latency against its arrival time, bridge and relay, with the deadline as a
//! line: a spike shows as a column of dots. Both latency axes are logarithmic.
//!
//! Hand-written rather than with `plotters`: the two charts need a few hundred lines of SVG
//! text, and plotters with its SVG backend still pulls in a font and layout stack the crate has
//! no other use for.

use std::fmt::Write as _;

/// One line of the distribution panel: `(percentile, µs)` points, percentile in (0, 100].
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// Points, ascending percentile.
    pub points: Vec<(f64, f64)>,
}

/// One series of the time panel: `(seconds since phase start, µs)`.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
}

/// Everything the plot shows.
#[derive(Debug, Clone)]
pub struct PlotData {
    /// Title line (rig, rate, mode, machine).
    pub title: String,
    /// Distribution curves.
    pub curves: Vec<Curve>,
    /// Time series.
    pub series: Vec<Series>,
    /// Deadline, µs (drawn on the time panel when finite and > 0).
    pub deadline_us: f64,
}

const W: f64 = 960.0;
const PANEL_H: f64 = 360.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 220.0;
const TOP: f64 = 50.0;
const GAP: f64 = 80.0;
const COLORS: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

/// The "nines" of a percentile: 50 → 0.30, 90 → 1, 99 → 2, 99.9 → 3 (−log10(1 − p/100)).
pub fn nines(percentile: f64) -> f64 {
    let q = (1.0 - percentile / 100.0).max(1e-7);
    -q.log10()
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

struct LogAxis {
    lo: f64,
    hi: f64,
}

impl LogAxis {
    fn new(values: impl Iterator<Item = f64>) -> LogAxis {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values.filter(|v| v.is_finite() && *v > 0.0) {
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if !lo.is_finite() {
            return LogAxis {
                lo: 1.0,
                hi: 1000.0,
            };
        }
        let lo = 10f64.powf(lo.log10().floor());
        let hi = 10f64.powf(hi.log10().ceil().max(lo.log10() + 1.0));
        LogAxis { lo, hi }
    }

    /// 0 at `lo`, 1 at `hi`.
    fn frac(&self, v: f64) -> f64 {
        let v = v.clamp(self.lo, self.hi);
        (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
    }

    fn decades(&self) -> impl Iterator<Item = f64> + '_ {
        let a = self.lo.log10().round() as i32;
        let b = self.hi.log10().round() as i32;
        (a..=b).map(|e| 10f64.powi(e))
    }
}

fn fmt_us(v: f64) -> String {
    if v >= 1000.0 {
        format!("{} ms", v / 1000.0)
    } else {
        format!("{v} µs")
    }
}

/// Renders the SVG document.
pub fn render(data: &PlotData) -> String {
    let h = TOP + 2.0 * PANEL_H + GAP + 60.0;
    let pw = W - LEFT - RIGHT;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<?xml version="1.0" encoding="UTF-8"?>
<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{h}" viewBox="0 0 {W} {h}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="white"/>
<text x="{LEFT}" y="24" font-size="15">{}</text>"#,
        esc(&data.title)
    );

    // Panel 1: distribution.
    let y0 = TOP;
    let axis = LogAxis::new(
        data.curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.1)),
    );
    let max_nines = data
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| nines(p.0)))
        .fold(3.0f64, f64::max)
        .ceil();
    let px = |p: f64| LEFT + nines(p) / max_nines * pw;
    let py = |v: f64, top: f64, ax: &LogAxis| top + PANEL_H - ax.frac(v) * PANEL_H;
    panel_frame(&mut s, y0, "latency by percentile (log)", &axis, py);
    for k in 0..=(max_nines as i32) {
        let p = 100.0 * (1.0 - 10f64.powi(-k));
        let x = LEFT + f64::from(k) / max_nines * pw;
        let label = match k {
            0 => "0".to_owned(),
            _ => format!("{}", (p * 1e4).round() / 1e4),
        };
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{y0}" x2="{x:.1}" y2="{:.1}" stroke="#ddd"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{label}</text>"##,
            y0 + PANEL_H,
            y0 + PANEL_H + 16.0
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">percentile</text>"#,
        LEFT + pw / 2.0,
        y0 + PANEL_H + 34.0
    );
    for (i, c) in data.curves.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let mut d = String::new();
        for (j, &(p, v)) in c.points.iter().enumerate() {
            let _ = write!(
                d,
                "{}{:.1},{:.1} ",
                if j == 0 { "M" } else { "L" },
                px(p),
                py(v, y0, &axis)
            );
        }
        let _ = writeln!(
            s,
            r#"<path d="{d}" fill="none" stroke="{color}" stroke-width="1.8"/>"#
        );
        legend(&mut s, y0, i, color, &c.label);
    }

    // Panel 2: over time.
    let y1 = TOP + PANEL_H + GAP;
    let axis2 = LogAxis::new(
        data.series
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.1))
            .chain((data.deadline_us > 0.0).then_some(data.deadline_us)),
    );
    let t_max = data
        .series
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0))
        .fold(1e-9f64, f64::max);
    let tx = |t: f64| LEFT + (t / t_max).clamp(0.0, 1.0) * pw;
    panel_frame(&mut s, y1, "end-to-end latency over time (log)", &axis2, py);
    let step = nice_step(t_max);
    let mut t = 0.0;
    while t <= t_max + 1e-9 {
        let x = tx(t);
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{y1}" x2="{x:.1}" y2="{:.1}" stroke="#ddd"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            y1 + PANEL_H,
            y1 + PANEL_H + 16.0,
            (t * 100.0).round() / 100.0
        );
        t += step;
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">seconds since the phase started</text>"#,
        LEFT + pw / 2.0,
        y1 + PANEL_H + 34.0
    );
    for (i, c) in data.series.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let mut d = String::new();
        for &(t, v) in &c.points {
            // A 1-pixel square per frame: thousands of dots stay a small file.
            let _ = write!(d, "M{:.1},{:.1}h1.5v1.5h-1.5z", tx(t), py(v, y1, &axis2));
        }
        let _ = writeln!(s, r#"<path d="{d}" fill="{color}" stroke="none"/>"#);
        legend(&mut s, y1, i, color, &c.label);
    }
    if data.deadline_us.is_finite() && data.deadline_us > 0.0 {
        let y = py(data.deadline_us, y1, &axis2);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#d62728" stroke-dasharray="6 4"/><text x="{:.1}" y="{:.1}" fill="#d62728">deadline</text>"##,
            LEFT + pw,
            LEFT + 4.0,
            y - 4.0
        );
    }
    s.push_str("</svg>\n");
    s
}

fn nice_step(span: f64) -> f64 {
    let raw = span / 8.0;
    let mag = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(raw)
}

fn panel_frame(
    s: &mut String,
    top: f64,
    title: &str,
    axis: &LogAxis,
    py: impl Fn(f64, f64, &LogAxis) -> f64,
) {
    let pw = W - LEFT - RIGHT;
    let _ = writeln!(
        s,
        r##"<rect x="{LEFT}" y="{top}" width="{pw}" height="{PANEL_H}" fill="none" stroke="#333"/><text x="{LEFT}" y="{:.1}" font-weight="bold">{}</text>"##,
        top - 8.0,
        esc(title)
    );
    for v in axis.decades() {
        let y = py(v, top, axis);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            LEFT + pw,
            LEFT - 6.0,
            y + 4.0,
            esc(&fmt_us(v))
        );
    }
}

fn legend(s: &mut String, top: f64, i: usize, color: &str, label: &str) {
    let x = W - RIGHT + 16.0;
    let y = top + 14.0 + 18.0 * i as f64;
    let _ = writeln!(
        s,
        r#"<rect x="{x:.1}" y="{:.1}" width="14" height="4" fill="{color}"/><text x="{:.1}" y="{y:.1}">{}</text>"#,
        y - 5.0,
        x + 20.0,
        esc(label)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nines_axis() {
        assert!((nines(90.0) - 1.0).abs() < 1e-12);
        assert!((nines(99.9) - 3.0).abs() < 1e-9);
        assert!(nines(100.0).is_finite());
    }

    #[test]
    fn renders_balanced_svg_with_every_label() {
        let data = PlotData {
            title: "ICT <mesh> & 360 Hz".into(),
            curves: vec![Curve {
                label: "decode".into(),
                points: vec![(50.0, 3.0), (99.0, 12.0), (100.0, 80.0)],
            }],
            series: vec![Series {
                label: "bridge".into(),
                points: (0..100)
                    .map(|i| (f64::from(i) / 10.0, 100.0 + f64::from(i)))
                    .collect(),
            }],
            deadline_us: 2777.0,
        };
        let svg = render(&data);
        assert!(svg.starts_with("<?xml"));
        assert!(svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("ICT &lt;mesh&gt; &amp; 360 Hz"));
        assert!(svg.contains(">decode<") && svg.contains(">bridge<") && svg.contains("deadline"));
        assert_eq!(svg.matches("<svg").count(), 1);
        // Empty input still renders.
        let empty = render(&PlotData {
            title: String::new(),
            curves: vec![],
            series: vec![],
            deadline_us: f64::NAN,
        });
        assert!(empty.contains("</svg>"));
    }
}
