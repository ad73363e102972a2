//! The report's Nyquist plots: one figure per distinct loop of the
//! scenario, the loops being exactly those `formica check SCENARIO`
//! certifies ([`certify::scenario_loops`]).
//!
//! Each figure draws the loop transfer function `L(jω) = K·P(jω)` of the
//! positive-feedback loop `u = K·y` over `10⁻³ … 10⁴` rad/s. The closed loop
//! is `1 − L = 0`, so the critical point is `+1`, not the `−1` of the
//! negative-feedback textbook picture (the paper uses `1 + j0` as well).
//!
//! Two panels share one SVG, because one linear picture cannot show these
//! plants: for the paper's `ugv-x` at `K = −0.0028` the curve starts at
//! `L(0) ≈ −0.10` while its second and third real-axis crossings are at
//! `|L| ≈ 5·10⁻⁷`, so in a linear view every crossing sits on the origin.
//! The left panel is the ordinary linear plot (clipped when a pole on the
//! imaginary axis sends `|L|` to infinity); the right panel keeps the angle
//! `arg L` and puts `|L|` on a log scale, one ring per decade, so the
//! crossings and the critical point stay on the real axis and apart. The
//! map `|L| ↦ log |L|` is monotonic, so the right panel encircles `+1`
//! exactly as often as the left.
//!
//! The crossings are the exact sign changes of `Im P(jω)`
//! ([`ni::im_zero_crossings_w`], the frequencies `formica check --plant`
//! prints), never read off the frequency grid; the grid only draws the
//! curve. Identical loops (same model, same gain) draw the same picture,
//! so they share one figure that names every agent and axis it stands for.

use std::collections::HashMap;
use std::fmt::Write;

use plant_sim::models;
use plant_sim::ni;
use plant_sim::poly::Complex64;
use plant_sim::report::sig;
use plant_sim::tf::TransferFunction;
use protocol::scenario::Scenario;

use super::svg::{self, Frame, esc};
use crate::certify::{self, ScenarioLoop};

/// The frequency band drawn, rad/s.
const BAND_W: (f64, f64) = (1e-3, 1e4);
/// Grid density: enough that the lightly damped resonance near 233 rad/s
/// (ζ ≈ 0.18) is a smooth arc, not a polygon.
const POINTS_PER_DECADE: usize = 200;
/// Distinct loops drawn at most (a swarm with per-agent gains would
/// otherwise make the page enormous).
const MAX_PLOTS: usize = 24;
/// With a pole on the imaginary axis the linear view shows `|L|` up to this
/// many times the largest of `1` and the crossings' `|L|`.
const CLIP_FACTOR: f64 = 2.0;
/// The log panel spans at most this many decades of `|L|` (more only when
/// the crossings themselves need it).
const MAX_DECADES: i32 = 12;
/// Points of a drawn curve closer than this to the previous one are
/// dropped, px.
const THIN_PX: f64 = 0.75;
/// Side of each square panel, px.
const PANEL_PX: f64 = 200.0;

const CURVE: &str = "#1f77b4";
const MIRROR: &str = "#9ecae1";
const CRITICAL: &str = "#c00000";
const CROSSING: &str = "#2ca02c";

/// The `<h2 id="nyquist">` section: a note on the convention, then one
/// figure per distinct loop in a wrapping grid.
pub(super) fn section(s: &Scenario) -> String {
    let groups = distinct_loops(certify::scenario_loops(s));
    let mut out = String::from("\n<h2 id=\"nyquist\">Nyquist plots</h2>\n");
    out.push_str(
        "<p class=\"note\">One plot per plant × constant-gain loop that <code>formica check</code> certifies \
         (identical loops share one). Loop transfer function L(jω) = K·P(jω) of the positive-feedback \
         loop u = K·y: the closed loop is 1 − L = 0, so the critical point is <b>+1</b> (red ×). \
         Solid ω = 10⁻³ … 10⁴ rad/s with an arrow towards higher ω, dashed its mirror ω &lt; 0. \
         Green dots: the real-axis crossings, where Im P(jω) changes sign (exact, as \
         <code>formica check --plant</code> prints them). Left: linear axes. Right: the same curve with \
         |L| on a log scale (angle arg L, a ring per decade, the unit circle darker), where crossings \
         far smaller than L(0) stay apart.</p>\n",
    );
    if groups.len() > MAX_PLOTS {
        let _ = writeln!(
            out,
            "<p class=\"note\">Showing {MAX_PLOTS} of {} distinct loops (in check's order).</p>",
            groups.len()
        );
    }
    out.push_str("<div class=\"nyquist\" style=\"display:flex;flex-wrap:wrap;gap:0 16px\">\n");
    for g in groups.iter().take(MAX_PLOTS) {
        out.push_str("<figure style=\"margin:0 0 1em 0;max-width:500px\">");
        match models::resolve(&g.first.model) {
            Ok(tf) => {
                let plot = Plot::new(&tf, g.first.gain);
                out.push_str(&plot.svg(&g.first.model.to_string()));
                out.push_str(&caption(s, g, &tf, &plot));
            }
            Err(e) => {
                let _ = write!(
                    out,
                    "<figcaption>{}: {} (no plot; <code>formica check</code> rejects it too)</figcaption>",
                    esc(&g.loops_text()),
                    esc(&e.to_string())
                );
            }
        }
        out.push_str("</figure>\n");
    }
    out.push_str("</div>\n");
    out
}

/// Loops with the same model and gain, in check's order of first use.
#[derive(Debug, Clone)]
struct LoopGroup {
    first: ScenarioLoop,
    /// `(agent, axis)` of every loop in the group, in check's order.
    members: Vec<(usize, &'static str)>,
}

fn distinct_loops(loops: Vec<ScenarioLoop>) -> Vec<LoopGroup> {
    let mut groups: Vec<LoopGroup> = Vec::new();
    let mut index: HashMap<(String, u64), usize> = HashMap::new();
    for l in loops {
        // Bit-identical gains only: a gain that differs in the last digit
        // is a different loop, and check lists it as one.
        let key = (l.model.to_string(), l.gain.to_bits());
        match index.get(&key) {
            Some(&k) => groups[k].members.push((l.agent, l.axis)),
            None => {
                index.insert(key, groups.len());
                groups.push(LoopGroup {
                    members: vec![(l.agent, l.axis)],
                    first: l,
                });
            }
        }
    }
    groups
}

impl LoopGroup {
    /// "agent 0 x/y; agents 1–63 x/y": agents with the same axes in this
    /// group are listed together, consecutive ids as ranges.
    fn loops_text(&self) -> String {
        let mut axes_of: Vec<(usize, Vec<&str>)> = Vec::new();
        for &(agent, axis) in &self.members {
            match axes_of.iter_mut().find(|(a, _)| *a == agent) {
                Some((_, axes)) => axes.push(axis),
                None => axes_of.push((agent, vec![axis])),
            }
        }
        let mut by_axes: Vec<(String, Vec<usize>)> = Vec::new();
        for (agent, axes) in axes_of {
            let axes = axes.join("/");
            match by_axes.iter_mut().find(|(a, _)| *a == axes) {
                Some((_, agents)) => agents.push(agent),
                None => by_axes.push((axes, vec![agent])),
            }
        }
        by_axes
            .iter()
            .map(|(axes, agents)| {
                let word = if agents.len() == 1 { "agent" } else { "agents" };
                format!("{word} {} {axes}", ranges(agents))
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Sorted ids as "0, 2–5, 9".
fn ranges(ids: &[usize]) -> String {
    let mut ids = ids.to_vec();
    ids.sort_unstable();
    let mut parts = Vec::new();
    let mut k = 0;
    while k < ids.len() {
        let start = ids[k];
        while k + 1 < ids.len() && ids[k + 1] == ids[k] + 1 {
            k += 1;
        }
        parts.push(if ids[k] == start {
            start.to_string()
        } else {
            format!("{start}–{}", ids[k])
        });
        k += 1;
    }
    parts.join(", ")
}

/// The verdict `formica check SCENARIO` prints for this loop, in words,
/// under the plot.
fn caption(s: &Scenario, g: &LoopGroup, tf: &TransferFunction, plot: &Plot) -> String {
    let v = certify::loop_verdict(&g.first, tf, s.dt_s);
    let stable = |b: bool| if b { "stable" } else { "UNSTABLE" };
    let discrete = match v.discrete_spectral_radius() {
        Some(r) => format!("spectral radius {r:.6}, {}", stable(v.discrete_stable())),
        None => "no discretisation, UNSTABLE".to_string(),
    };
    let mut out = format!(
        "<figcaption style=\"font-size:.85em\"><b>{}</b>. Continuous loop {}; stable K interval {}. ZOH at dt = {} s: {}. Plant {}.",
        esc(&g.loops_text()),
        stable(v.continuous_stable()),
        esc(&certify::interval_text(v.stable_gain_interval())),
        s.dt_s,
        esc(&discrete),
        certify::ni_class(&v),
    );
    if let Some(r) = plot.linear_clip {
        let _ = write!(
            out,
            " Linear view clipped (fitted to |L| ≤ {}): a pole on the imaginary axis sends |L| to ∞ {}; the log view shows the whole band.",
            sig(r),
            if tf.dc_gain().is_none() {
                "as ω → 0"
            } else {
                "at that pole"
            }
        );
    }
    out.push_str("</figcaption>");
    out
}

/// A real-axis crossing of `L(jω)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Crossing {
    w: f64,
    /// `L(jω)` there (real up to rounding); `None` when infinite.
    value: Option<f64>,
}

/// Everything one figure needs, computed once: the curve, its crossings,
/// the two panels' windows.
#[derive(Debug, Clone)]
struct Plot {
    gain: f64,
    /// `(ω, L(jω))` on the grid and at the crossings, finite values only,
    /// in increasing ω.
    curve: Vec<(f64, Complex64)>,
    crossings: Vec<Crossing>,
    /// The linear panel's window, `[x0, x1] × [y0, y1]`, square.
    linear: ([f64; 2], [f64; 2]),
    /// `Some(R)` when part of the curve is beyond the linear window.
    linear_clip: Option<f64>,
    /// The log panel's decades of `|L|`: `[lo, hi]`, `None` when `L ≡ 0`.
    decades: Option<[i32; 2]>,
}

impl Plot {
    fn new(tf: &TransferFunction, gain: f64) -> Self {
        let at = |w: f64| tf.eval(Complex64::new(0.0, w)) * gain;
        let crossings: Vec<Crossing> = ni::im_zero_crossings_w(tf)
            .into_iter()
            .map(|w| {
                let v = at(w).re;
                Crossing {
                    w,
                    value: v.is_finite().then_some(v),
                }
            })
            .collect();
        let (lo, hi) = (BAND_W.0.log10(), BAND_W.1.log10());
        let n = ((hi - lo) * POINTS_PER_DECADE as f64).round() as usize;
        let mut ws: Vec<f64> = (0..=n)
            .map(|i| 10f64.powf(lo + (hi - lo) * i as f64 / n as f64))
            .collect();
        // The curve passes through its crossing markers exactly.
        ws.extend(
            crossings
                .iter()
                .map(|c| c.w)
                .filter(|w| (BAND_W.0..=BAND_W.1).contains(w)),
        );
        ws.sort_by(f64::total_cmp);
        let curve: Vec<(f64, Complex64)> = ws
            .into_iter()
            .map(|w| (w, at(w)))
            .filter(|(_, l)| l.re.is_finite() && l.im.is_finite())
            .collect();

        // The points the linear view must show: the origin, the critical
        // point and every crossing.
        let mut must: Vec<Complex64> = vec![Complex64::new(0.0, 0.0), Complex64::new(1.0, 0.0)];
        must.extend(
            crossings
                .iter()
                .filter_map(|c| c.value)
                .map(|v| Complex64::new(v, 0.0)),
        );
        let poles = tf.poles();
        let scale = poles.iter().map(|p| p.norm()).fold(1.0, f64::max);
        let unbounded = poles.iter().any(|p| p.re.abs() <= 1e-9 * scale);
        let reach = if unbounded {
            CLIP_FACTOR * must.iter().map(|p| p.norm()).fold(1.0, f64::max)
        } else {
            f64::INFINITY
        };
        let (mut x0, mut x1, mut ymax) = (0.0f64, 0.0f64, 0.0f64);
        for p in must
            .iter()
            .chain(curve.iter().map(|(_, l)| l).filter(|l| l.norm() <= reach))
        {
            x0 = x0.min(p.re);
            x1 = x1.max(p.re);
            ymax = ymax.max(p.im.abs());
        }
        // Square, equal-aspect, centred on the real axis (the mirror makes
        // the picture symmetric), with a margin so markers are not cut.
        let side = (x1 - x0).max(2.0 * ymax) * 1.12;
        let cx = (x0 + x1) / 2.0;
        let linear = (
            [cx - side / 2.0, cx + side / 2.0],
            [-side / 2.0, side / 2.0],
        );
        let inside = |l: &Complex64| {
            (linear.0[0]..=linear.0[1]).contains(&l.re)
                && (linear.1[0]..=linear.1[1]).contains(&l.im)
        };
        let linear_clip = curve
            .iter()
            .any(|(_, l)| !inside(l))
            .then_some(reach)
            .filter(|r| r.is_finite());

        let decades = decades(&curve, &crossings);
        Plot {
            gain,
            curve,
            crossings,
            linear,
            linear_clip,
            decades,
        }
    }

    /// The figure: title, the linear and the log panel, the crossing list.
    fn svg(&self, model: &str) -> String {
        // 58 px on the left: tick labels and the rotated "Im L" at left − 46.
        let (left, top, gap) = (58.0, 40.0, 30.0);
        let log_left = left + PANEL_PX + gap;
        let list_top = top + PANEL_PX + 46.0;
        let w = log_left + PANEL_PX + 12.0;
        let h = list_top + 14.0 * self.crossings.len().max(1) as f64 + 6.0;
        let title = format!("{model}, K = {}", self.gain);
        let mut out = String::new();
        let _ = write!(
            out,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}" font-family="sans-serif" font-size="10" class="nyquist"><title>Nyquist plot of L = K·P for {}</title><text x="{left}" y="15" font-size="12" font-weight="bold">{}</text><text x="{left}" y="{:.0}">linear</text><text x="{log_left}" y="{:.0}">log |L|, angle arg L</text>"#,
            esc(&title),
            esc(&title),
            top - 6.0,
            top - 6.0
        );
        self.linear_panel(&mut out, left, top);
        self.log_panel(&mut out, log_left, top);
        self.crossing_list(&mut out, left, list_top);
        out.push_str("</svg>");
        out
    }

    fn linear_panel(&self, out: &mut String, left: f64, top: f64) {
        let (xr, yr) = self.linear;
        let f = Frame::equal(
            [xr[0], yr[0]],
            [xr[1], yr[1]],
            left,
            top,
            PANEL_PX,
            PANEL_PX,
        );
        svg::axes(out, &f, "Re L", "Im L");
        axis_lines(out, &f, [f.px(0.0), f.py(0.0)]);
        let curve: Vec<(f64, f64)> = self.curve.iter().map(|(_, l)| (l.re, l.im)).collect();
        let mirror: Vec<(f64, f64)> = curve.iter().map(|&(x, y)| (x, -y)).collect();
        let window = [xr[0], xr[1], yr[0], yr[1]];
        draw_curve(
            out,
            &f,
            &clip_polyline(&mirror, window),
            &clip_polyline(&curve, window),
        );
        critical_point(out, [f.px(1.0), f.py(0.0)]);
        let marks: Vec<(usize, [f64; 2])> = self
            .crossings
            .iter()
            .enumerate()
            .filter_map(|(k, c)| Some((k, [f.px(c.value?), f.py(0.0)])))
            .collect();
        crossing_marks(out, &marks, self);
    }

    fn log_panel(&self, out: &mut String, left: f64, top: f64) {
        let Some([lo, hi]) = self.decades else {
            let _ = write!(
                out,
                r##"<rect x="{left:.1}" y="{top:.1}" width="{PANEL_PX:.1}" height="{PANEL_PX:.1}" fill="#fff" stroke="#444"/><text x="{:.1}" y="{:.1}" text-anchor="middle">L ≡ 0</text>"##,
                left + PANEL_PX / 2.0,
                top + PANEL_PX / 2.0
            );
            return;
        };
        let span = f64::from(hi - lo);
        let f = Frame::equal([-span, -span], [span, span], left, top, PANEL_PX, PANEL_PX);
        let (cx, cy) = (f.px(0.0), f.py(0.0));
        let _ = write!(
            out,
            r##"<rect x="{left:.1}" y="{top:.1}" width="{:.1}" height="{:.1}" fill="#fff" stroke="#444"/>"##,
            f.width, f.height
        );
        // Label every ring while they are far apart, every other beyond.
        let label_every = if hi - lo > 6 { 2 } else { 1 };
        for d in lo + 1..=hi {
            let r = f64::from(d - lo) * f.scale_x();
            let unit = d == 0;
            let _ = write!(
                out,
                r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="none" stroke="{}" stroke-width="{}"/>"##,
                if unit { "#888" } else { "#e4e4e4" },
                if unit { 1.2 } else { 1.0 }
            );
            // Counted from |L| = 1, so the unit ring's label never sits
            // next to another one.
            if d.rem_euclid(label_every) == 0 {
                // Up and to the left, away from the real axis markers.
                let a = 0.75 * std::f64::consts::PI;
                let _ = write!(
                    out,
                    r##"<text x="{:.1}" y="{:.1}" font-size="8" fill="#777" text-anchor="middle">{}</text>"##,
                    cx + r * a.cos(),
                    cy - r * a.sin(),
                    if unit {
                        "|L|=1".to_string()
                    } else {
                        format!("1e{d}")
                    }
                );
            }
        }
        axis_lines(out, &f, [cx, cy]);
        let map = |l: Complex64| log_point(l, lo, hi);
        let runs = |mirror: bool| -> Vec<Vec<(f64, f64)>> {
            let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
            let mut open = false;
            for (_, l) in &self.curve {
                let l = if mirror { l.conj() } else { *l };
                match map(l) {
                    Some(p) if open => runs.last_mut().expect("open run").push(p),
                    Some(p) => {
                        runs.push(vec![p]);
                        open = true;
                    }
                    None => open = false,
                }
            }
            runs
        };
        draw_curve(out, &f, &runs(true), &runs(false));
        let _ = write!(
            out,
            r##"<text x="{:.1}" y="{:.1}" font-size="8" fill="#777">centre 1e{lo}</text>"##,
            left + 3.0,
            top + PANEL_PX - 4.0
        );
        critical_point(out, [f.px(f64::from(-lo)), cy]);
        let marks: Vec<(usize, [f64; 2])> = self
            .crossings
            .iter()
            .enumerate()
            .filter_map(|(k, c)| {
                let (x, _) = map(Complex64::new(c.value?, 0.0))?;
                Some((k, [f.px(x), cy]))
            })
            .collect();
        crossing_marks(out, &marks, self);
    }

    /// One line per crossing: number, frequency, value of `L`.
    fn crossing_list(&self, out: &mut String, left: f64, top: f64) {
        if self.crossings.is_empty() {
            let _ = write!(
                out,
                r#"<text x="{left:.1}" y="{top:.1}">no real-axis crossing for ω &gt; 0: Im L(jω) never changes sign</text>"#
            );
            return;
        }
        for (k, c) in self.crossings.iter().enumerate() {
            let value = c.value.map_or("∞ (a pole on the axis)".to_string(), sig);
            let _ = write!(
                out,
                r##"<text x="{left:.1}" y="{:.1}" class="crossing" data-w="{}"><tspan fill="{CROSSING}" font-weight="bold">{}</tspan>  ω = {} rad/s, L = {}</text>"##,
                top + 14.0 * k as f64,
                c.w,
                k + 1,
                sig(c.w),
                esc(&value)
            );
        }
    }
}

/// `[lo, hi]` decades of `|L|` for the log panel: the whole band when it
/// fits in [`MAX_DECADES`], always the crossings and `|L| = 1` with a
/// decade to spare outside; `None` when `L ≡ 0`.
fn decades(curve: &[(f64, Complex64)], crossings: &[Crossing]) -> Option<[i32; 2]> {
    let log = |v: f64| v.log10();
    let (mut band_lo, mut band_hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, l) in curve {
        let m = l.norm();
        if m > 0.0 && m.is_finite() {
            band_lo = band_lo.min(log(m));
            band_hi = band_hi.max(log(m));
        }
    }
    if !band_lo.is_finite() {
        return None;
    }
    let (mut need_lo, mut need_hi) = (0.0f64, 0.0f64);
    for v in crossings.iter().filter_map(|c| c.value) {
        if v != 0.0 {
            need_lo = need_lo.min(log(v.abs()));
            need_hi = need_hi.max(log(v.abs()));
        }
    }
    let need_lo = need_lo.floor() as i32 - 1;
    let need_hi = need_hi.ceil() as i32 + 1;
    let hi = (band_hi.ceil() as i32)
        .min(need_lo + MAX_DECADES)
        .max(need_hi);
    let lo = (band_lo.floor() as i32).max(hi - MAX_DECADES).min(need_lo);
    Some([lo, hi])
}

/// `L` in the log panel's plane: angle `arg L`, radius `log10 |L| − lo`
/// decades; `None` outside `[10^lo, 10^hi]`.
fn log_point(l: Complex64, lo: i32, hi: i32) -> Option<(f64, f64)> {
    let m = l.norm();
    if !(m > 0.0 && m.is_finite()) {
        return None;
    }
    let r = m.log10() - f64::from(lo);
    if !(0.0..=f64::from(hi - lo)).contains(&r) {
        return None;
    }
    Some((r * l.re / m, r * l.im / m))
}

/// The real and imaginary axes through `origin` (pixels), inside a frame.
fn axis_lines(out: &mut String, f: &Frame, origin: [f64; 2]) {
    let [ox, oy] = origin;
    let (x0, x1, y0, y1) = (f.left, f.left + f.width, f.top, f.top + f.height);
    if (x0..=x1).contains(&ox) {
        let _ = write!(
            out,
            r##"<line x1="{ox:.1}" y1="{y0:.1}" x2="{ox:.1}" y2="{y1:.1}" stroke="#999"/>"##
        );
    }
    if (y0..=y1).contains(&oy) {
        let _ = write!(
            out,
            r##"<line x1="{x0:.1}" y1="{oy:.1}" x2="{x1:.1}" y2="{oy:.1}" stroke="#999"/>"##
        );
    }
}

/// The critical point `+1`: a red cross labelled "+1".
/// The mirror (ω < 0, dashed) and the curve (ω > 0) as runs of data points,
/// with the arrow towards higher ω on the longest run.
fn draw_curve(
    out: &mut String,
    f: &Frame,
    mirror: &[Vec<(f64, f64)>],
    forward: &[Vec<(f64, f64)>],
) {
    for run in mirror {
        svg::polyline(out, f, &thin(f, run), MIRROR, r#"stroke-dasharray="4 3""#);
    }
    for run in forward {
        svg::polyline(out, f, &thin(f, run), CURVE, "");
    }
    if let Some(run) = forward.iter().max_by_key(|r| r.len()) {
        let px: Vec<(f64, f64)> = run.iter().map(|&(x, y)| (f.px(x), f.py(y))).collect();
        arrow(out, &px);
    }
}

fn critical_point(out: &mut String, at: [f64; 2]) {
    let [x, y] = at;
    let d = 4.5;
    let _ = write!(
        out,
        r#"<path d="M{:.1} {:.1}L{:.1} {:.1}M{:.1} {:.1}L{:.1} {:.1}" stroke="{CRITICAL}" stroke-width="2"><title>critical point +1 (1 − L = 0)</title></path><text x="{:.1}" y="{:.1}" fill="{CRITICAL}" font-weight="bold" text-anchor="middle">+1</text>"#,
        x - d,
        y - d,
        x + d,
        y + d,
        x - d,
        y + d,
        x + d,
        y - d,
        x,
        y - 7.0
    );
}

/// Crossing dots, numbered as in the list below the panels; markers that
/// land within a few pixels of an earlier one share its label ("2,3")
/// instead of printing over it.
fn crossing_marks(out: &mut String, marks: &[(usize, [f64; 2])], plot: &Plot) {
    let mut labels: Vec<([f64; 2], Vec<usize>)> = Vec::new();
    for &(k, [x, y]) in marks {
        let c = plot.crossings[k];
        let _ = write!(
            out,
            r##"<circle cx="{x:.1}" cy="{y:.1}" r="3" fill="{CROSSING}" stroke="#fff" stroke-width="0.8"><title>ω = {} rad/s, L = {}</title></circle>"##,
            sig(c.w),
            c.value.map_or("∞".to_string(), sig)
        );
        match labels
            .iter_mut()
            .find(|(p, _)| (p[0] - x).hypot(p[1] - y) < 9.0)
        {
            Some((_, ks)) => ks.push(k + 1),
            None => labels.push(([x, y], vec![k + 1])),
        }
    }
    for ([x, y], ks) in labels {
        let text: Vec<String> = ks.iter().map(usize::to_string).collect();
        let _ = write!(
            out,
            r##"<text x="{:.1}" y="{:.1}" fill="{CROSSING}" font-weight="bold" font-size="9" stroke="#fff" stroke-width="2.5" paint-order="stroke">{}</text>"##,
            x + 2.0,
            y + 12.0,
            text.join(",")
        );
    }
}

/// A small arrowhead halfway along a pixel polyline, pointing the way it
/// runs (towards higher ω).
fn arrow(out: &mut String, px: &[(f64, f64)]) {
    let seg = |k: usize| (px[k + 1].0 - px[k].0).hypot(px[k + 1].1 - px[k].1);
    let total: f64 = (0..px.len().saturating_sub(1)).map(seg).sum();
    if total < 20.0 {
        return;
    }
    let mut walked = 0.0;
    for k in 0..px.len() - 1 {
        let len = seg(k);
        if walked + len >= total / 2.0 && len > 0.0 {
            let t = (total / 2.0 - walked) / len;
            let (ux, uy) = ((px[k + 1].0 - px[k].0) / len, (px[k + 1].1 - px[k].1) / len);
            let (x, y) = (px[k].0 + t * len * ux, px[k].1 + t * len * uy);
            let (l, w) = (7.0, 3.5);
            let _ = write!(
                out,
                // A path, not a polygon: the report's polygons are obstacles.
                r#"<path d="M{:.1} {:.1}L{:.1} {:.1}L{:.1} {:.1}Z" fill="{CURVE}"/>"#,
                x + ux * l / 2.0,
                y + uy * l / 2.0,
                x - ux * l / 2.0 - uy * w,
                y - uy * l / 2.0 + ux * w,
                x - ux * l / 2.0 + uy * w,
                y - uy * l / 2.0 - ux * w,
            );
            return;
        }
        walked += len;
    }
}

/// A run without the points that land within [`THIN_PX`] of the last one
/// kept: the dense grid is for smoothness where the curve moves fast, and
/// elsewhere would only make each figure tens of kilobytes of repeated
/// coordinates.
fn thin(f: &Frame, run: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::with_capacity(run.len());
    for (k, &p) in run.iter().enumerate() {
        let far = out
            .last()
            .is_none_or(|&q| (f.px(p.0) - f.px(q.0)).hypot(f.py(p.1) - f.py(q.1)) >= THIN_PX);
        if far || k + 1 == run.len() {
            out.push(p);
        }
    }
    out
}

/// The parts of a polyline inside `[x0, x1, y0, y1]`, each segment clipped
/// (Liang–Barsky), so that a curve running off to infinity ends at the
/// window's edge instead of at a coordinate no renderer can draw.
fn clip_polyline(pts: &[(f64, f64)], window: [f64; 4]) -> Vec<Vec<(f64, f64)>> {
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    // Whether the last pushed point is the unclipped end of the previous
    // segment, so the next segment continues the same run.
    let mut open = false;
    for seg in pts.windows(2) {
        match clip_segment(seg[0], seg[1], window) {
            Some(c) => {
                if !open || c.start_moved {
                    runs.push(vec![c.start]);
                }
                runs.last_mut().expect("a run was pushed").push(c.end);
                open = !c.end_moved;
            }
            None => open = false,
        }
    }
    runs
}

/// The part of a segment inside the window.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ClippedSegment {
    start: (f64, f64),
    end: (f64, f64),
    /// The start was outside and moved to the window's edge.
    start_moved: bool,
    end_moved: bool,
}

/// The part of segment `p → q` inside `[x0, x1, y0, y1]`; `None` when it
/// misses the window.
fn clip_segment(
    p: (f64, f64),
    q: (f64, f64),
    [x0, x1, y0, y1]: [f64; 4],
) -> Option<ClippedSegment> {
    let (dx, dy) = (q.0 - p.0, q.1 - p.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (den, num) in [
        (-dx, p.0 - x0),
        (dx, x1 - p.0),
        (-dy, p.1 - y0),
        (dy, y1 - p.1),
    ] {
        if den == 0.0 {
            if num < 0.0 {
                return None;
            }
        } else {
            let t = num / den;
            if den < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    if t0 > t1 || !t0.is_finite() || !t1.is_finite() {
        return None;
    }
    let at = |t: f64| (p.0 + t * dx, p.1 + t * dy);
    Some(ClippedSegment {
        start: at(t0),
        end: at(t1),
        start_moved: t0 > 0.0,
        end_moved: t1 < 1.0,
    })
}

#[cfg(test)]
mod tests {
    use super::super::tests::{check_xml, svg_blocks};
    use super::*;

    const BASE: &str = r#"
name = "nyquist"
dt_s = 0.01
duration_s = 5.0
edges = [[0, 1]]
[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]
model = { x = "ugv-x", y = "ugv-x-int" }
[[agents]]
id = 1
kind = "ugv"
start_m = [-1.0, 0.0]
offset_m = [-1.0, 0.0]
model = { x = "ugv-x", y = "ugv-x-int" }
[path]
waypoints_m = [[0.0, 0.0], [1.0, 0.0]]
[gains]
k_r = [-0.0028, -0.0028]
k_c = [-0.0069, -0.0069]
"#;

    fn scenario(extra: &str) -> Scenario {
        Scenario::parse("nyquist.toml", &format!("{BASE}{extra}")).expect("test scenario parses")
    }

    /// The crossing list of a figure: (exact ω from `data-w`, the label's
    /// ω text, the label's L text).
    fn listed_crossings(svg: &str) -> Vec<(f64, String, String)> {
        svg.split(r#"class="crossing" data-w=""#)
            .skip(1)
            .map(|rest| {
                let w: f64 = rest[..rest.find('"').unwrap()].parse().unwrap();
                let text = &rest[rest.find("</tspan>").unwrap() + "</tspan>".len()..];
                let text = &text[..text.find("</text>").unwrap()];
                let (w_text, l_text) = text
                    .trim()
                    .strip_prefix("ω = ")
                    .and_then(|t| t.split_once(" rad/s, L = "))
                    .unwrap_or_else(|| panic!("bad crossing label {text:?}"));
                (w, w_text.to_string(), l_text.to_string())
            })
            .collect()
    }

    #[test]
    fn the_ugv_x_loop_labels_the_exact_crossings() {
        let tf = models::named("ugv-x").unwrap();
        let svg = Plot::new(&tf, -0.0028).svg("ugv-x");
        check_xml(&svg).unwrap_or_else(|e| panic!("malformed: {e}"));
        let listed = listed_crossings(&svg);
        let exact = ni::im_zero_crossings_w(&tf);
        assert_eq!(listed.len(), 3, "{listed:?}");
        assert_eq!(exact.len(), 3);
        // The project's known answers (3.8957, 181.0633, 274.3873 rad/s);
        // the label has five significant digits, as `formica check` prints.
        let known = [
            (3.8957, "3.8957"),
            (181.0633, "181.06"),
            (274.3873, "274.39"),
        ];
        for ((w, w_text, l_text), (want, (known_w, known_text))) in
            listed.iter().zip(exact.iter().zip(known))
        {
            assert_eq!(w, want, "data-w is the exact crossing");
            assert!((w - known_w).abs() < 5e-5, "{w} vs {known_w}");
            assert_eq!(w_text, known_text);
            let l = tf.eval(Complex64::new(0.0, *want)) * -0.0028;
            assert_eq!(*l_text, sig(l.re), "L at {w_text} rad/s");
            assert!(l.im.abs() <= 1e-12 * l.norm(), "L is real there: {l}");
        }
        // L(3.8957) ≈ 1.8e-4 is positive, the other two are tiny: the
        // values are printed, not rounded away.
        assert_eq!(listed[0].2, "0.00018461");
        assert!(listed[1].2.starts_with('-'), "{:?}", listed[1]);
    }

    #[test]
    fn crossings_and_the_critical_point_lie_on_the_real_axis_of_both_panels() {
        let plot = Plot::new(&models::named("ugv-x").unwrap(), -0.0028);
        let svg = plot.svg("ugv-x");
        // Each panel draws its real axis as a horizontal line; every dot
        // and the critical cross must sit on one of them.
        let axis_ys: Vec<String> = svg
            .split("<line")
            .skip(1)
            .filter_map(|l| {
                let y1 = attr(l, "y1")?;
                (Some(y1.clone()) == attr(l, "y2") && l.contains(r##"stroke="#999""##))
                    .then_some(y1)
            })
            .collect();
        assert_eq!(axis_ys.len(), 2, "one real axis per panel: {axis_ys:?}");
        let dots: Vec<String> = svg
            .split("<circle")
            .skip(1)
            .filter(|c| c.contains(CROSSING))
            .filter_map(|c| attr(c, "cy"))
            .collect();
        assert_eq!(dots.len(), 6, "three crossings in each panel");
        assert!(
            dots.iter().all(|y| axis_ys.contains(y)),
            "{dots:?} vs {axis_ys:?}"
        );
        // In the log panel the three are apart (in the linear one they are
        // all within a pixel of the origin, which is why it exists).
        let xs: Vec<f64> = svg
            .split("<circle")
            .skip(1)
            .filter(|c| c.contains(CROSSING))
            .map(|c| attr(c, "cx").unwrap().parse().unwrap())
            .collect();
        let (linear, log) = xs.split_at(3);
        assert!(
            linear.iter().all(|x| (x - linear[0]).abs() < 1.0),
            "{linear:?}"
        );
        for (k, a) in log.iter().enumerate() {
            for b in &log[k + 1..] {
                assert!((a - b).abs() > 10.0, "log panel dots overlap: {log:?}");
            }
        }
        assert_eq!(svg.matches("critical point +1").count(), 2);
    }

    /// The value of attribute `name` in the text of one tag.
    fn attr(tag: &str, name: &str) -> Option<String> {
        let key = format!(" {name}=\"");
        let rest = &tag[tag.find(&key)? + key.len()..];
        Some(rest[..rest.find('"')?].to_string())
    }

    /// Every number a renderer would place: coordinates, sizes, points.
    fn coordinates(svg: &str) -> Vec<f64> {
        let mut out = Vec::new();
        for name in [
            "x", "y", "x1", "y1", "x2", "y2", "cx", "cy", "r", "width", "height",
        ] {
            let key = format!(" {name}=\"");
            for rest in svg.split(&key).skip(1) {
                out.push(rest[..rest.find('"').unwrap()].parse().unwrap());
            }
        }
        for rest in svg.split(" d=\"").skip(1) {
            let d = rest[..rest.find('"').unwrap()].replace(['M', 'L', 'Z'], " ");
            out.extend(d.split_whitespace().map(|v| v.parse::<f64>().unwrap()));
        }
        for rest in svg.split(" points=\"").skip(1) {
            for p in rest[..rest.find('"').unwrap()].split(' ') {
                let (x, y) = p.split_once(',').unwrap();
                out.push(x.parse().unwrap());
                out.push(y.parse().unwrap());
            }
        }
        out
    }

    #[test]
    fn an_integrating_plant_draws_only_finite_numbers_and_says_it_clipped() {
        for (model, k) in [
            ("ugv-x-int", -0.28),
            ("uav-y-int", -0.7),
            ("ugv-yaw", -1.07),
        ] {
            let tf = models::named(model).unwrap();
            let plot = Plot::new(&tf, k);
            // |L| ≈ |K|/ω reaches hundreds at 10⁻³ rad/s: the window must not.
            assert!(plot.curve.iter().any(|(_, l)| l.norm() > 100.0), "{model}");
            assert_eq!(plot.linear_clip, Some(2.0), "{model}");
            let side = plot.linear.0[1] - plot.linear.0[0];
            assert!(side < 5.0, "{model}: window {:?}", plot.linear);
            let svg = plot.svg(model);
            check_xml(&svg).unwrap_or_else(|e| panic!("{model}: {e}"));
            assert!(!svg.contains("NaN") && !svg.contains("inf"), "{model}");
            // Every coordinate is a plain number inside the picture: the
            // curve was clipped, not drawn out to |L| = 700.
            let w: f64 = attr(&svg, "width").unwrap().parse().unwrap();
            let h: f64 = attr(&svg, "height").unwrap().parse().unwrap();
            let numbers = coordinates(&svg);
            assert!(numbers.len() > 100, "{model}: {} numbers", numbers.len());
            for v in numbers {
                assert!(
                    (0.0..=w.max(h)).contains(&v),
                    "{model}: {v} outside {w}×{h}"
                );
            }
        }
    }

    #[test]
    fn the_section_has_one_well_formed_figure_per_distinct_loop_with_checks_verdict() {
        let s = scenario("");
        let html = section(&s);
        assert!(html.starts_with("\n<h2 id=\"nyquist\">Nyquist plots</h2>\n"));
        // master: ugv-x @ -0.0028, ugv-x-int @ -0.0028, yaw @ k_r; slave:
        // ugv-x @ -0.0069, ugv-x-int @ -0.0069, yaw @ k_c.
        let blocks = svg_blocks(&html);
        assert_eq!(blocks.len(), 6);
        assert_eq!(html.matches("<figure").count(), 6);
        for b in &blocks {
            check_xml(b).unwrap_or_else(|e| panic!("malformed: {e}"));
            // Thinned to what the pixels show: ~17 kB, not the ~65 kB of
            // every grid point.
            assert!(b.len() < 30_000, "{} bytes", b.len());
        }
        assert!(html.contains("ugv-x, K = -0.0028"));
        assert!(html.contains("ugv-x-int, K = -0.0069"));
        // The verdict is check's: the interval as check prints it.
        let v = certify::loop_verdict(
            &certify::scenario_loops(&s)[0],
            &models::named("ugv-x").unwrap(),
            s.dt_s,
        );
        assert_eq!(
            certify::interval_text(v.stable_gain_interval()),
            "(-15.16738, 0.02719)"
        );
        assert!(html.contains("<b>agent 0 x</b>. Continuous loop stable; stable K interval (-15.16738, 0.02719). ZOH at dt = 0.01 s: spectral radius"), "{html}");
        assert!(html.contains("Plant not NI."));
        assert!(html.contains(
            "Linear view clipped (fitted to |L| ≤ 2): a pole on the imaginary axis sends |L| to ∞ as ω → 0; the log view shows the whole band."
        ));
    }

    #[test]
    fn an_unstable_gain_says_so_under_its_plot() {
        // 0.05 is above ugv-x's upper stable gain 0.0272: positive feedback
        // past the +1 point. The schema only accepts negative gains, so it
        // is set after parsing.
        let mut s = scenario("[yaw]\nenabled = false\n");
        s.k_r = [0.05, 0.05];
        let html = section(&s);
        assert!(html.contains("ugv-x, K = 0.05"), "{html}");
        assert!(
            html.contains("<b>agent 0 x</b>. Continuous loop UNSTABLE"),
            "{html}"
        );
    }

    #[test]
    fn identical_loops_share_a_figure_that_names_them_all() {
        let s = scenario("");
        let groups = distinct_loops(certify::scenario_loops(&s));
        let yaw_c = groups
            .iter()
            .find(|g| g.first.axis == "yaw" && g.first.agent == 1)
            .unwrap();
        assert_eq!(yaw_c.loops_text(), "agent 1 yaw");
        let mut g = yaw_c.clone();
        g.members = vec![(1, "x"), (1, "y"), (2, "x"), (2, "y"), (3, "x"), (5, "x")];
        assert_eq!(g.loops_text(), "agents 1–2 x/y; agents 3, 5 x");
        // Without yaw the loops are x and y only, as check lists them.
        let no_yaw = certify::scenario_loops(&scenario("[yaw]\nenabled = false\n"));
        assert!(no_yaw.iter().all(|l| l.axis != "yaw"));
        assert_eq!(no_yaw.len(), 4);
    }

    #[test]
    fn the_full_report_has_the_section_after_latency() {
        let f = super::super::tests::fixture("nyquist", &super::super::tests::metrics());
        let html = super::super::tests::build(&f);
        let latency = html.find("<h2 id=\"latency\">").expect("latency section");
        let nyquist = html.find("<h2 id=\"nyquist\">").expect("nyquist section");
        assert!(latency < nyquist);
        let plots = svg_blocks(&html[nyquist..]);
        // The fixture: ugv master, uav and ugv slaves with the default
        // models and gains, yaw on: 8 distinct loops.
        assert_eq!(plots.len(), 8);
        for b in plots {
            check_xml(b).unwrap_or_else(|e| panic!("malformed: {e}"));
        }
    }

    #[test]
    fn clipping_keeps_the_inside_and_cuts_at_the_edge() {
        let w = [0.0, 1.0, 0.0, 1.0];
        let runs = clip_polyline(
            &[
                (0.5, 0.5),
                (0.6, 0.5),
                (2.0, 0.5),
                (3.0, 0.5),
                (0.5, 0.6),
                (0.5, 0.7),
            ],
            w,
        );
        // Out through x = 1 at y = 0.5; back in through x = 1 at
        // t = 0.8 of (3, 0.5) → (0.5, 0.6), y = 0.58.
        assert_eq!(runs.len(), 2, "{runs:?}");
        assert_eq!(runs[0], vec![(0.5, 0.5), (0.6, 0.5), (1.0, 0.5)]);
        assert_eq!(runs[1].len(), 3);
        assert!((runs[1][0].0 - 1.0).abs() < 1e-12 && (runs[1][0].1 - 0.58).abs() < 1e-12);
        assert_eq!(runs[1][1..], [(0.5, 0.6), (0.5, 0.7)]);
        assert!(clip_polyline(&[(2.0, 2.0), (3.0, 3.0)], w).is_empty());
    }
}
