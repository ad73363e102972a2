//! The report's drawing: inline SVG charts with "nice" ticks, an
//! equal-aspect world frame, time marks and a grouped bar chart.
//!
//! Everything is written as text into `String`s; every piece of text that
//! comes from a run (agent labels, fault targets, the scenario name) goes
//! through [`esc`], so the SVG stays well-formed XML whatever a scenario is
//! called.

use std::fmt::Write;

/// Series colours; a chart draws at most this many series.
pub const PALETTE: [&str; 12] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf", "#393b79", "#637939",
];

/// Escape text for XML content and attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Control characters are not allowed in XML 1.0 at all.
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// Ticks at 1, 2 or 5 × 10^k covering `[lo, hi]`, about `target` of them,
/// and their step.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let span = (hi - lo).abs();
    if !span.is_finite() || span <= 0.0 {
        return (vec![lo], 1.0);
    }
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    let ticks = (first..=last).map(|k| k as f64 * step).collect();
    (ticks, step)
}

/// A tick label with as many decimals as the step needs.
pub fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10()).ceil().clamp(0.0, 6.0) as usize
    };
    let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
    format!("{v:.decimals$}")
}

/// At most `max_points` of a time series, keeping its envelope: per bucket
/// of consecutive points the smallest and the largest, in time order, so a
/// one-tick dip (a near collision) survives decimation. Non-finite points
/// are dropped.
pub fn decimate(points: &[(f64, f64)], max_points: usize) -> Vec<(f64, f64)> {
    let finite: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect();
    if finite.len() <= max_points || max_points < 2 {
        return finite;
    }
    let buckets = max_points / 2;
    let size = finite.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(max_points);
    for chunk in finite.chunks(size) {
        let (mut lo, mut hi) = (0, 0);
        for (k, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = k;
            }
            if p.1 > chunk[hi].1 {
                hi = k;
            }
        }
        let (a, b) = (lo.min(hi), lo.max(hi));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

/// Data ranges mapped onto a pixel rectangle.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub x: [f64; 2],
    pub y: [f64; 2],
    pub left: f64,
    pub top: f64,
    pub width: f64,
    pub height: f64,
}

impl Frame {
    pub fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x[0]) / (self.x[1] - self.x[0]) * self.width
    }

    pub fn py(&self, y: f64) -> f64 {
        self.top + self.height - (y - self.y[0]) / (self.y[1] - self.y[0]) * self.height
    }

    /// Pixels per data unit along x (the same along y in an equal frame).
    pub fn scale_x(&self) -> f64 {
        self.width / (self.x[1] - self.x[0])
    }

    /// An equal-aspect frame of the box `[lo, hi]` that fits `max_w × max_h`
    /// pixels at `(left, top)`.
    pub fn equal(lo: [f64; 2], hi: [f64; 2], left: f64, top: f64, max_w: f64, max_h: f64) -> Self {
        let dx = (hi[0] - lo[0]).max(1e-6);
        let dy = (hi[1] - lo[1]).max(1e-6);
        let scale = (max_w / dx).min(max_h / dy);
        Self {
            x: [lo[0], lo[0] + dx],
            y: [lo[1], lo[1] + dy],
            left,
            top,
            width: dx * scale,
            height: dy * scale,
        }
    }
}

/// Grid, ticks, tick labels and axis labels of a frame, ticks at round values.
pub fn axes(out: &mut String, f: &Frame, x_label: &str, y_label: &str) {
    let labelled = |(ticks, step): (Vec<f64>, f64)| -> Vec<(f64, String)> {
        ticks.into_iter().map(|v| (v, fmt_tick(v, step))).collect()
    };
    let x = labelled(nice_ticks(f.x[0], f.x[1], 8));
    let y = labelled(nice_ticks(f.y[0], f.y[1], 6));
    axes_at(out, f, &x, &y, x_label, y_label);
}

/// Grid, ticks and axis labels of a frame, ticks where given (data units)
/// with their labels.
pub fn axes_at(
    out: &mut String,
    f: &Frame,
    x_ticks: &[(f64, String)],
    y_ticks: &[(f64, String)],
    x_label: &str,
    y_label: &str,
) {
    let bottom = f.top + f.height;
    let _ = write!(
        out,
        r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#fff" stroke="#444"/>"##,
        f.left, f.top, f.width, f.height
    );
    for (x, label) in x_ticks {
        let px = f.px(*x);
        let _ = write!(
            out,
            r##"<line x1="{px:.1}" y1="{:.1}" x2="{px:.1}" y2="{bottom:.1}" stroke="#e4e4e4"/><line x1="{px:.1}" y1="{bottom:.1}" x2="{px:.1}" y2="{:.1}" stroke="#444"/><text x="{px:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            f.top,
            bottom + 4.0,
            bottom + 16.0,
            esc(label)
        );
    }
    for (y, label) in y_ticks {
        let py = f.py(*y);
        let _ = write!(
            out,
            r##"<line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#e4e4e4"/><line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#444"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            f.left,
            f.left + f.width,
            f.left - 4.0,
            f.left,
            f.left - 6.0,
            py + 4.0,
            esc(label)
        );
    }
    let _ = write!(
        out,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        f.left + f.width / 2.0,
        bottom + 34.0,
        esc(x_label)
    );
    let (lx, ly) = (f.left - 46.0, f.top + f.height / 2.0);
    let _ = write!(
        out,
        r#"<text x="{lx:.1}" y="{ly:.1}" text-anchor="middle" transform="rotate(-90 {lx:.1} {ly:.1})">{}</text>"#,
        esc(y_label)
    );
}

/// A polyline through data points.
pub fn polyline(out: &mut String, f: &Frame, pts: &[(f64, f64)], color: &str, extra: &str) {
    if pts.is_empty() {
        return;
    }
    out.push_str(r#"<polyline fill="none" stroke=""#);
    out.push_str(&esc(color));
    out.push_str(r#"" stroke-width="1.3" "#);
    out.push_str(extra);
    out.push_str(r#" points=""#);
    for (k, (x, y)) in pts.iter().enumerate() {
        if k > 0 {
            out.push(' ');
        }
        let _ = write!(out, "{:.1},{:.1}", f.px(*x), f.py(*y));
    }
    out.push_str(r#""/>"#);
}

/// A legend column to the right of a frame.
pub fn legend(out: &mut String, x: f64, y: f64, entries: &[(String, String, bool)]) {
    for (k, (label, color, dashed)) in entries.iter().enumerate() {
        let yy = y + 16.0 * k as f64;
        let dash = if *dashed {
            r#" stroke-dasharray="5 3""#
        } else {
            ""
        };
        let _ = write!(
            out,
            r#"<line x1="{x:.1}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="{}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}">{}</text>"#,
            x + 18.0,
            esc(color),
            x + 24.0,
            yy + 4.0,
            esc(label)
        );
    }
}

/// One time series of a line chart.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub color: String,
    pub points: Vec<(f64, f64)>,
}

/// A vertical mark on a time axis (a fault, a restart, a mode change).
#[derive(Debug, Clone)]
pub struct Mark {
    pub t_s: f64,
    pub label: String,
    pub color: &'static str,
}

/// Marks beyond this many are drawn as lines without labels (the labels
/// would only overlap).
const MAX_MARK_LABELS: usize = 40;

/// A line chart of time series with horizontal reference lines and time marks.
#[derive(Debug, Clone, Default)]
pub struct LineChart<'a> {
    pub title: &'a str,
    pub y_label: &'a str,
    pub series: Vec<Series>,
    /// Horizontal lines: value, label, colour.
    pub hlines: Vec<(f64, String, &'static str)>,
    pub marks: &'a [Mark],
    /// The time axis spans at least this.
    pub t_range: [f64; 2],
}

pub fn line_chart(c: &LineChart<'_>) -> String {
    let (w, h) = (860.0, 320.0);
    let (left, top, right, bottom) = (70.0, 30.0, 170.0, 46.0);
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    let mut t0 = c.t_range[0];
    let mut t1 = c.t_range[1];
    for s in &c.series {
        for (t, v) in &s.points {
            lo = lo.min(*v);
            hi = hi.max(*v);
            t0 = t0.min(*t);
            t1 = t1.max(*t);
        }
    }
    for (v, _, _) in &c.hlines {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        (lo, hi) = (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    if t1 <= t0 {
        t1 = t0 + 1.0;
    }
    let f = Frame {
        x: [t0, t1],
        y: [lo - pad, hi + pad],
        left,
        top,
        width: w - left - right,
        height: h - top - bottom,
    };
    let mut out = String::new();
    let _ = write!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="11"><text x="{left}" y="16" font-size="13" font-weight="bold">{}</text>"#,
        esc(c.title)
    );
    axes(&mut out, &f, "time (s)", c.y_label);
    for (k, (v, label, color)) in c.hlines.iter().enumerate() {
        let py = f.py(*v);
        // Alternate ends, so that two close lines' labels do not overlap.
        let (lx, anchor) = if k % 2 == 0 {
            (f.left + f.width - 4.0, "end")
        } else {
            (f.left + 4.0, "start")
        };
        let _ = write!(
            out,
            r#"<line x1="{:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="{color}" stroke-dasharray="6 4"/><text x="{lx:.1}" y="{:.1}" text-anchor="{anchor}" fill="{color}">{}</text>"#,
            f.left,
            f.left + f.width,
            py - 4.0,
            esc(label)
        );
    }
    for s in &c.series {
        polyline(&mut out, &f, &s.points, &s.color, "");
    }
    marks(&mut out, &f, c.marks);
    let entries: Vec<(String, String, bool)> = c
        .series
        .iter()
        .map(|s| (s.label.clone(), s.color.clone(), false))
        .collect();
    legend(&mut out, f.left + f.width + 14.0, f.top + 8.0, &entries);
    out.push_str("</svg>");
    out
}

/// Vertical lines at each mark inside the frame, labels above it.
fn marks(out: &mut String, f: &Frame, marks: &[Mark]) {
    for (k, m) in marks.iter().enumerate() {
        if !(m.t_s >= f.x[0] && m.t_s <= f.x[1]) {
            continue;
        }
        let px = f.px(m.t_s);
        let _ = write!(
            out,
            r#"<line x1="{px:.1}" y1="{:.1}" x2="{px:.1}" y2="{:.1}" stroke="{}" stroke-width="1" stroke-dasharray="2 2" opacity="0.8"/>"#,
            f.top,
            f.top + f.height,
            m.color
        );
        if k < MAX_MARK_LABELS {
            // Vertical, inside the frame beside its line, on a white halo.
            let (lx, ly) = (px + 3.0, f.top + 4.0);
            let _ = write!(
                out,
                r##"<text x="{lx:.1}" y="{ly:.1}" font-size="9" fill="{}" stroke="#fff" stroke-width="3" paint-order="stroke" transform="rotate(90 {lx:.1} {ly:.1})">{}</text>"##,
                m.color,
                esc(&m.label)
            );
        }
    }
}

/// A grouped bar chart: per group, one bar per name.
pub fn bar_chart(
    title: &str,
    y_label: &str,
    names: &[&str],
    groups: &[(String, Vec<f64>)],
) -> String {
    let (w, h) = (860.0, 300.0);
    let (left, top, right, bottom) = (70.0, 30.0, 170.0, 46.0);
    let hi = groups
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let hi = if hi > 0.0 { hi * 1.1 } else { 1.0 };
    let n = groups.len().max(1) as f64;
    let f = Frame {
        x: [0.0, n],
        y: [0.0, hi],
        left,
        top,
        width: w - left - right,
        height: h - top - bottom,
    };
    let mut out = String::new();
    let _ = write!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="11"><text x="{left}" y="16" font-size="13" font-weight="bold">{}</text>"#,
        esc(title)
    );
    // The x axis names groups, not numbers: draw the frame and y ticks only.
    let (yt, ys) = nice_ticks(0.0, hi, 6);
    let _ = write!(
        out,
        r##"<rect x="{left:.1}" y="{top:.1}" width="{:.1}" height="{:.1}" fill="#fff" stroke="#444"/>"##,
        f.width, f.height
    );
    for y in yt {
        let py = f.py(y);
        let _ = write!(
            out,
            r##"<line x1="{left:.1}" y1="{py:.1}" x2="{:.1}" y2="{py:.1}" stroke="#e4e4e4"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            left + f.width,
            left - 6.0,
            py + 4.0,
            esc(&fmt_tick(y, ys))
        );
    }
    let (lx, ly) = (left - 50.0, top + f.height / 2.0);
    let _ = write!(
        out,
        r#"<text x="{lx:.1}" y="{ly:.1}" text-anchor="middle" transform="rotate(-90 {lx:.1} {ly:.1})">{}</text>"#,
        esc(y_label)
    );
    let bar_w = f.scale_x() * 0.8 / names.len().max(1) as f64;
    for (g, (label, values)) in groups.iter().enumerate() {
        let x0 = f.px(g as f64 + 0.1);
        for (k, v) in values.iter().enumerate() {
            let v = if v.is_finite() { v.max(0.0) } else { 0.0 };
            let x = x0 + bar_w * k as f64;
            let y = f.py(v);
            let _ = write!(
                out,
                r#"<rect x="{x:.1}" y="{y:.1}" width="{:.1}" height="{:.1}" fill="{}"><title>{}</title></rect><text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="9">{}</text>"#,
                bar_w * 0.95,
                f.py(0.0) - y,
                PALETTE[k % PALETTE.len()],
                esc(&format!("{label} {}: {v:.1}", names.get(k).unwrap_or(&""))),
                x + bar_w / 2.0,
                y - 3.0,
                esc(&format!("{v:.0}"))
            );
        }
        let _ = write!(
            out,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            f.px(g as f64 + 0.5),
            f.top + f.height + 16.0,
            esc(label)
        );
    }
    let entries: Vec<(String, String, bool)> = names
        .iter()
        .enumerate()
        .map(|(k, n)| (n.to_string(), PALETTE[k % PALETTE.len()].to_string(), false))
        .collect();
    legend(&mut out, f.left + f.width + 14.0, f.top + 8.0, &entries);
    out.push_str("</svg>");
    out
}

/// Cumulative distributions on a log axis: per series, points of (value >
/// 0, fraction ≤ value) in rising order. Decade ticks label the axis in
/// `unit`.
pub fn cdf_chart(title: &str, unit: &str, series: &[Series]) -> String {
    let (w, h) = (860.0, 320.0);
    let (left, top, right, bottom) = (70.0, 30.0, 170.0, 46.0);
    let vals = series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let lo = vals.clone().fold(f64::INFINITY, f64::min).max(1e-3);
    let hi = vals.fold(f64::NEG_INFINITY, f64::max).max(lo * 10.0);
    let (d0, d1) = (lo.log10().floor(), hi.log10().ceil());
    let f = Frame {
        x: [d0, d1],
        y: [0.0, 1.0],
        left,
        top,
        width: w - left - right,
        height: h - top - bottom,
    };
    let mut out = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" class="cdf" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-size="11"><text x="{left}" y="18" font-weight="bold">{}</text>"#,
        esc(title)
    );
    let decades: Vec<(f64, String)> = ((d0 as i32)..=(d1 as i32))
        .map(|d| (f64::from(d), fmt_tick(10f64.powi(d), 10f64.powi(d.min(0)))))
        .collect();
    let fractions: Vec<(f64, String)> = [0.0, 0.25, 0.5, 0.75, 0.9, 1.0]
        .iter()
        .map(|q| (*q, q.to_string()))
        .collect();
    axes_at(
        &mut out,
        &f,
        &decades,
        &fractions,
        &format!("latency ({unit}, log scale)"),
        "fraction ≤ latency",
    );
    let mut entries = Vec::new();
    for Series {
        label,
        color,
        points: pts,
    } in series
    {
        // A step function: the fraction jumps at each bucket.
        let mut steps = Vec::with_capacity(2 * pts.len() + 1);
        let mut prev = 0.0;
        for &(v, q) in pts {
            let x = v.max(lo).log10();
            steps.push((x, prev));
            steps.push((x, q));
            prev = q;
        }
        polyline(&mut out, &f, &steps, color, "");
        entries.push((label.clone(), color.clone(), false));
    }
    legend(&mut out, f.left + f.width + 14.0, f.top + 8.0, &entries);
    out.push_str("</svg>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let (t, step) = nice_ticks(0.0, 10.0, 5);
        assert_eq!(step, 2.0);
        assert_eq!(t, vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        let (t, step) = nice_ticks(-0.13, 0.42, 6);
        assert_eq!(step, 0.1);
        assert_eq!(t.len(), 6, "{t:?}");
        assert_eq!(fmt_tick(0.30000000000000004, step), "0.3");
        assert_eq!(nice_ticks(3.0, 3.0, 5).0, vec![3.0]);
    }

    #[test]
    fn decimation_bounds_points_and_keeps_a_one_sample_dip() {
        let mut pts: Vec<(f64, f64)> = (0..100_000).map(|k| (k as f64, 1.0)).collect();
        pts[54_321].1 = -3.0;
        pts[7].1 = f64::INFINITY;
        let d = decimate(&pts, 1500);
        assert!(d.len() <= 1500, "{} points", d.len());
        assert!(d.iter().any(|p| p.1 == -3.0), "the dip was lost");
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0), "out of time order");
        assert!(d.iter().all(|p| p.1.is_finite()));
    }

    #[test]
    fn escaping_covers_markup_and_quotes() {
        assert_eq!(esc(r#"a<b>&"c'"#), "a&lt;b&gt;&amp;&quot;c&apos;");
    }
}
