//! `formica report DIR`: rebuild `DIR/report.html` from the run's recording
//! `DIR/run.mcap` alone (see [`crate::recording`]) as one self-contained
//! page (inline SVG and CSS, no scripts, no network).
//!
//! The verdict is read from the run's metrics (in the recording), which the
//! run computed from the same samples, so the page and `formica run` never disagree; the plots
//! are recomputed from the recording (every frame is read, each series is
//! then reduced to its envelope, see [`svg::decimate`]). Nothing here
//! touches iceoryx2: a report can be built long after the run, on another
//! machine.

mod nyquist;
mod svg;

use formica_node::run_dir::RunDir;
use std::fmt::Write;
use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result};
use glam::DVec2;
use plant_sim::record::Recording;
use protocol::scenario::{Route, Scenario};
use protocol::wire::Mode;

use crate::metrics::{ErrorStats, FaultRecord, Metrics, Outcome};
use crate::recording::{self, RunData};
use formica_node::exit;
use svg::{LineChart, Mark, PALETTE, Series, esc};

/// Points per plotted series, at most.
const MAX_POINTS: usize = 1500;
/// Series per plot, at most (a swarm shows its first agents and says so).
const MAX_SERIES: usize = 12;
/// Pair distances per report for the separation plot; above it frames are
/// sampled (a 1024-robot swarm would otherwise take minutes).
const MAX_PAIR_WORK: f64 = 5e7;

/// `formica report DIR`.
pub fn run(dir: &Path) -> Result<ExitCode> {
    let out = write(dir)?;
    println!("{}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// Build `DIR/report.html` from the run's recording `DIR/run.mcap` alone
/// (assembled first from the run's journals if the run could not: its
/// orchestrator was killed); `formica run` calls this when a run ends.
pub fn write(dir: &Path) -> Result<std::path::PathBuf> {
    if !dir.is_dir() {
        return Err(exit::bad_input(format!(
            "report: {}: no such run directory",
            dir.display()
        )));
    }
    if let Some(holder) = crate::rundir::holder(dir) {
        let run = std::fs::read_to_string(RunDir::new(dir).run_id()).unwrap_or_default();
        return Err(exit::bad_input(format!(
            "report: {}: {holder} is still flying there; its report is written when it ends (`formica top {}` shows it live)",
            dir.display(),
            run.trim()
        )));
    }
    // What a run killed while writing left: half files nobody finishes.
    for p in crate::rundir::remove_stale_parts(dir) {
        tracing::info!("removed {}", p.display());
    }
    let mcap = RunDir::new(dir).recording();
    // An orchestrator killed (SIGKILL) before the end wrote no metrics:
    // they are computed here from what its processes recorded.
    let rebuilt = !RunDir::new(dir).metrics().exists()
        && RunDir::new(dir).trajectory().exists()
        && rebuild_metrics(dir)?;
    let inputs = if mcap.exists() && !rebuilt {
        recording::read(&mcap).map_err(|e| exit::bad_input(format!("report: {e:#}")))?
    } else {
        let data = recording::write(dir).map_err(|e| {
            exit::bad_input(format!(
                "report: {}: no {}, and assembling it from the run's journals failed: {e:#}",
                dir.display(),
                RunDir::RECORDING
            ))
        })?;
        tracing::warn!(
            "{} was missing; assembled it from the run's journals",
            mcap.display()
        );
        data
    };
    write_from(dir, &inputs)
}

/// Compute `DIR/metrics.json` of a run whose orchestrator died before
/// writing it, from the recording its plant kept (`outcome`: interrupted).
/// Returns whether it was written.
fn rebuild_metrics(dir: &Path) -> Result<bool> {
    let text = std::fs::read_to_string(RunDir::new(dir).scenario())
        .with_context(|| format!("report: {}: read scenario.toml", dir.display()))?;
    let s = Scenario::parse("scenario.toml", &text)
        .map_err(|e| exit::bad_input(format!("report: {}: {e}", dir.display())))?;
    let path = RunDir::new(dir).trajectory();
    let rec = Recording::read(&path)
        .map_err(|e| exit::bad_input(format!("report: {}: {e}", path.display())))?;
    if rec.frames.is_empty() {
        return Ok(false);
    }
    // A plant killed with its orchestrator wrote no counters.
    let plant = crate::metrics::plant_stats(&RunDir::new(dir))
        .ok()
        .flatten();
    let sim_s = rec.frames.len() as f64 * s.dt_s;
    let p = plant.unwrap_or_default();
    let counters = crate::metrics::Counters {
        // The orchestrator's clock died with it; the plant's, if it finished.
        wall_s: if p.wall_s > 0.0 { p.wall_s } else { sim_s },
        deadline_misses: p.deadline_misses,
        stale_setpoints: p.stale_setpoints,
        rejected_samples: p.rejected_samples,
        restarts: 0,
        faults: Vec::new(),
        // The orchestrator's spawn times died with it.
        startup: None,
    };
    let mut m = crate::metrics::compute(&s, &rec, s.clock, false, false, &counters);
    m.outcome = crate::metrics::Outcome::Interrupted(Some("the orchestrator ended without writing its metrics (rebuilt by `formica report` from the recording; its faults and restarts are not known)".to_string()));
    m.run_id = std::fs::read_to_string(RunDir::new(dir).run_id())
        .ok()
        .map(|r| r.trim().to_string());
    (m.latency_us, m.cpu) = crate::metrics::latency_from_dir(dir, s.n_agents(), m.wall_s);
    let json = serde_json::to_string_pretty(&m).expect("metrics serialise");
    let path = RunDir::new(dir).metrics();
    crate::rundir::write_atomic(&path, json.as_bytes(), crate::rundir::Sharing::of_dir(dir))
        .context("report")?;
    tracing::warn!(
        "{} was missing; computed it from the recording",
        path.display()
    );
    Ok(true)
}

/// Write `DIR/report.html` of a run's recording (as [`recording::write`]
/// returned it, or [`recording::read`] read it back).
pub fn write_from(dir: &Path, inputs: &RunData) -> Result<std::path::PathBuf> {
    if inputs.rec.frames.is_empty() {
        return Err(exit::bad_input(format!(
            "report: {}: the recording holds no frames",
            dir.display()
        )));
    }
    let html = render(inputs);
    let out = RunDir::new(dir).report();
    crate::rundir::write_atomic(&out, html.as_bytes(), crate::rundir::Sharing::of_dir(dir))
        .context("report")?;
    Ok(out)
}

/// What the report is drawn from.
type Inputs = RunData;

/// PASS or FAIL, why, and the numbers behind it.
#[derive(Debug, Clone, PartialEq)]
struct Verdict {
    pass: bool,
    failures: Vec<String>,
    facts: Vec<String>,
}

impl Verdict {
    fn line(&self) -> String {
        let mut s = if self.pass {
            "PASS".to_string()
        } else {
            format!("FAIL ({})", self.failures.join("; "))
        };
        if !self.facts.is_empty() {
            s.push_str(" — ");
            s.push_str(&self.facts.join(", "));
        }
        s
    }
}

fn m3(v: f64) -> String {
    format!("{v:.3} m")
}

/// FAIL on overlap, collision, an unfinished route, an avoidance after
/// which the formation never came back, or a fault never recovered from;
/// and on no metrics at all.
fn verdict(s: &Scenario, m: Option<&Metrics>) -> Verdict {
    let mut failures = Vec::new();
    let mut facts = Vec::new();
    let Some(m) = m else {
        return Verdict {
            pass: false,
            failures: vec!["no metrics: the run ended before it could write them".to_string()],
            facts,
        };
    };
    if let Some(sep) = m.min_separation_m {
        facts.push(format!("min separation {}", m3(sep)));
        if sep < 0.0 {
            failures.push(format!("robots overlapped: min separation {}", m3(sep)));
        }
    }
    if let Some(c) = m.min_clearance_m {
        facts.push(format!("min clearance {}", m3(c)));
        if c < 0.0 {
            failures.push(format!("a robot hit an obstacle: min clearance {}", m3(c)));
        }
    }
    let (done, what) = match s.route {
        Route::Path { .. } => (m.lap_time_s, "lap"),
        Route::Goal { .. } => (m.goal_time_s, "goal"),
    };
    if !s.route.waypoints().is_empty() {
        match done {
            Some(t) => facts.push(format!("{what} at {t:.2} s")),
            None => failures.push(format!("{what} not reached within {:.1} s", m.sim_s)),
        }
    }
    let errors: Vec<&ErrorStats> = m
        .agents
        .iter()
        .filter_map(|a| a.formation_error_m.as_ref())
        .collect();
    if !errors.is_empty() {
        let max = errors.iter().map(|e| e.max).fold(0.0, f64::max);
        let rms = errors.iter().map(|e| e.rms).fold(0.0, f64::max);
        facts.push(format!(
            "formation error max {max:.3} m / worst rms {rms:.3} m (tolerance {:.3} m)",
            s.formation_tolerance_m
        ));
    }
    let unrestored = m
        .avoidances
        .iter()
        .filter(|a| a.restored_after_s.is_none())
        .count();
    if !m.avoidances.is_empty() {
        facts.push(format!(
            "{} avoidance(s), {} restored",
            m.avoidances.len(),
            m.avoidances.len() - unrestored
        ));
    }
    if unrestored > 0 {
        failures.push(format!(
            "{unrestored} avoidance(s) without the formation restored"
        ));
    }
    let unrecovered: Vec<String> = m
        .faults
        .iter()
        .filter(|f| f.recovered_s.is_none())
        .map(fault_label)
        .collect();
    if !m.faults.is_empty() {
        facts.push(format!(
            "{} fault(s), {} recovered",
            m.faults.len(),
            m.faults.len() - unrecovered.len()
        ));
    }
    if !unrecovered.is_empty() {
        failures.push(format!("not recovered: {}", unrecovered.join(", ")));
    }
    // A run that did not fly to its end never passes, however good its
    // numbers so far.
    if m.outcome != Outcome::Completed {
        failures.insert(0, format!("run {}", m.outcome));
    }
    Verdict {
        pass: failures.is_empty(),
        failures,
        facts,
    }
}

fn fault_label(f: &FaultRecord) -> String {
    format!("{} {} at {:.2} s", f.target, f.kind, f.at_s)
}

/// Faults, restarts and mode changes as time marks.
fn time_marks(m: Option<&Metrics>) -> Vec<Mark> {
    let mut marks = Vec::new();
    let Some(m) = m else {
        return marks;
    };
    for f in &m.faults {
        marks.push(Mark {
            t_s: f.at_s,
            label: format!("{} {}", f.target, f.kind),
            color: "#c00000",
        });
        if let Some(t) = f.restarted_s {
            marks.push(Mark {
                t_s: t,
                label: format!("restart {}", f.target),
                color: "#e07000",
            });
        }
    }
    for c in &m.mode_changes {
        marks.push(Mark {
            t_s: c.t_s,
            label: format!("agent {} {}", c.agent, mode_name(c.mode)),
            color: "#6a3d9a",
        });
    }
    marks.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    marks
}

/// The agents a plot shows: the master first, then by id, at most `cap`.
fn pick(s: &Scenario, candidates: impl Iterator<Item = usize>, cap: usize) -> Vec<usize> {
    let mut ids: Vec<usize> = candidates.collect();
    ids.sort_by_key(|&i| (i != s.master, i));
    ids.truncate(cap);
    ids
}

fn color(k: usize) -> String {
    PALETTE[k % PALETTE.len()].to_string()
}

/// One colour per agent on every plot: the master's first, then by id.
fn agent_color(s: &Scenario, i: usize) -> String {
    let rank = match i.cmp(&s.master) {
        std::cmp::Ordering::Equal => 0,
        std::cmp::Ordering::Less => i + 1,
        std::cmp::Ordering::Greater => i,
    };
    color(rank)
}

/// Per-frame series computed from the recording, before decimation.
struct Traces {
    t: Vec<f64>,
    /// Per agent: |p_i − p_leader − offset| (empty for the master).
    formation: Vec<Vec<(f64, f64)>>,
    separation: Vec<(f64, f64)>,
    separation_sampled: bool,
    /// Per agent, with obstacles: robot circle to the nearest footprint.
    clearance: Vec<Vec<(f64, f64)>>,
    yaw: Vec<Vec<(f64, f64)>>,
}

fn traces(s: &Scenario, rec: &Recording) -> Traces {
    let n = rec.agents;
    let t: Vec<f64> = rec.frames.iter().map(|f| f.tick as f64 * s.dt_s).collect();
    let mut formation = vec![Vec::new(); n];
    let mut yaw = vec![Vec::new(); n];
    let mut separation = Vec::new();
    let mut clearance = vec![Vec::new(); n];
    let mut scene = sensing::scene::Scene::new(s)
        .ok()
        .filter(|sc| !sc.is_empty());
    let pairs = (n * n.saturating_sub(1) / 2) as f64;
    let stride = ((pairs * rec.frames.len() as f64 / MAX_PAIR_WORK).ceil() as usize).max(1);
    for (k, f) in rec.frames.iter().enumerate() {
        let tk = t[k];
        for i in 0..n {
            let p = f.states[i].position_m;
            yaw[i].push((tk, f.states[i].yaw_rad));
            if let Some(l) = s.leader[i] {
                let q = f.states[l].position_m;
                let o = f.applied[i].offset_m;
                formation[i].push((tk, (p[0] - q[0] - o[0]).hypot(p[1] - q[1] - o[1])));
            }
        }
        if n >= 2 && k % stride == 0 {
            let mut best = f64::INFINITY;
            for i in 0..n {
                for j in i + 1..n {
                    let (p, q) = (f.states[i].position_m, f.states[j].position_m);
                    let gap = (p[0] - q[0]).hypot(p[1] - q[1])
                        - s.agents[i].radius_m
                        - s.agents[j].radius_m;
                    best = best.min(gap);
                }
            }
            separation.push((tk, best));
        }
        if let Some(scene) = scene.as_mut() {
            let fps = scene.at_tick(f.tick);
            for ((trace, st), a) in clearance.iter_mut().zip(&f.states).zip(&s.agents) {
                let c = DVec2::from_array(st.position_m);
                let d = fps
                    .iter()
                    .map(|fp| fp.distance_to_circle(c, a.radius_m))
                    .fold(f64::INFINITY, f64::min);
                trace.push((tk, d));
            }
        }
    }
    Traces {
        t,
        formation,
        separation,
        separation_sampled: stride > 1,
        clearance,
        yaw,
    }
}

fn render(inp: &Inputs) -> String {
    let (s, rec, m) = (&inp.scenario, &inp.rec, inp.metrics.as_ref());
    let v = verdict(s, m);
    let marks = time_marks(m);
    let tr = traces(s, rec);
    let t_range = [tr.t[0], *tr.t.last().expect("frames checked non-empty")];
    let n = rec.agents;
    let mut html = String::new();
    let title = format!("formica report: {}", s.name);
    let _ = write!(
        html,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{CSS}</style></head><body>\n<h1>{}</h1>\n<p class=\"summary {}\">{}</p>\n",
        esc(&title),
        esc(&title),
        if v.pass { "pass" } else { "fail" },
        esc(&v.line())
    );
    let _ = writeln!(
        html,
        "<p class=\"meta\">{} · run {} · {} clock · {} robots · {:.2} s simulated ({} ticks of {} s) · trajectory sha256 <code>{}</code></p>",
        esc(&s.description),
        esc(m.and_then(|m| m.run_id.as_deref()).unwrap_or("?")),
        m.map_or("?", |m| m.clock.name()),
        n,
        rec.frames.len() as f64 * s.dt_s,
        rec.frames.len(),
        s.dt_s,
        esc(m.map_or("?", |m| m.trajectory_sha256.as_str()))
    );

    let shown = pick(s, 0..n, MAX_SERIES);
    let note = |shown: usize, of: usize, what: &str| {
        if shown < of {
            format!(
                "<p class=\"note\">Showing {shown} of {of} {what} (the master first, then by id).</p>\n"
            )
        } else {
            String::new()
        }
    };

    html.push_str("<h2 id=\"trajectories\">Trajectories</h2>\n");
    html.push_str(&note(shown.len(), n, "agents' paths"));
    let (svg, every_s) = trajectory_svg(s, rec, &inp.obstacles, &shown);
    let _ = writeln!(
        html,
        "<p class=\"note\">Formation (leader→follower edges) and robot circles every {every_s} s, with the virtual circles each robot's camera reported then (red, dashed); obstacles at the start (filled) and, when moving, at the end (dashed).</p>"
    );
    html.push_str(&svg);

    let slaves = pick(s, (0..n).filter(|&i| s.leader[i].is_some()), MAX_SERIES);
    let n_slaves = (0..n).filter(|&i| s.leader[i].is_some()).count();
    html.push_str("\n<h2 id=\"formation-error\">Formation error</h2>\n");
    html.push_str(&note(slaves.len(), n_slaves, "slaves"));
    html.push_str(&svg::line_chart(&LineChart {
        title: "Formation error |p_i − p_leader − offset| per slave",
        y_label: "error (m)",
        series: series(s, &slaves, &tr.formation),
        hlines: vec![(
            s.formation_tolerance_m,
            format!("tolerance {} m", s.formation_tolerance_m),
            "#c00000",
        )],
        marks: &marks,
        t_range,
    }));

    html.push_str("\n<h2 id=\"separation\">Separation and clearance</h2>\n");
    if tr.separation_sampled {
        html.push_str("<p class=\"note\">Separation sampled on a subset of ticks (large swarm); metrics.json holds the exact minimum.</p>\n");
    }
    html.push_str(&svg::line_chart(&LineChart {
        title: "Min separation between robot circles",
        y_label: "gap (m)",
        series: vec![Series {
            label: "min over pairs".into(),
            color: "#333".into(),
            points: svg::decimate(&tr.separation, MAX_POINTS),
        }],
        hlines: vec![(0.0, "contact".into(), "#c00000")],
        marks: &marks,
        t_range,
    }));
    if !s.obstacles.is_empty() {
        html.push('\n');
        html.push_str(&note(shown.len(), n, "agents"));
        html.push_str(&svg::line_chart(&LineChart {
            title: "Clearance from each robot circle to the nearest obstacle",
            y_label: "clearance (m)",
            series: series(s, &shown, &tr.clearance),
            hlines: vec![
                (0.0, "contact".into(), "#c00000"),
                (
                    s.sensing.margin_m,
                    format!("margin {} m", s.sensing.margin_m),
                    "#e07000",
                ),
            ],
            marks: &marks,
            t_range,
        }));
    }

    html.push_str("\n<h2 id=\"yaw\">Yaw</h2>\n");
    html.push_str(&note(shown.len(), n, "agents"));
    html.push_str(&svg::line_chart(&LineChart {
        title: "Yaw of each robot",
        y_label: "yaw (rad)",
        series: series(s, &shown, &tr.yaw),
        hlines: Vec::new(),
        marks: &marks,
        t_range,
    }));
    if !marks.is_empty() {
        let _ = writeln!(
            html,
            "<p class=\"note\">Time marks: <span style=\"color:#c00000\">faults</span>, <span style=\"color:#e07000\">restarts</span>, <span style=\"color:#6a3d9a\">mode changes</span> ({} in all).</p>",
            marks.len()
        );
    }

    html.push_str("\n<h2 id=\"agents\">Agents</h2>\n");
    html.push_str(&agents_table(m));
    html.push_str(&faults_table(m));

    html.push_str("\n<h2 id=\"latency\">Latency</h2>\n");
    html.push_str(&latency(m));
    html.push_str(&latency_cdf(&inp.latency));
    let slowest = slowest_loop_us(rec);
    if !slowest.is_empty() {
        html.push_str(&svg::line_chart(&LineChart {
            title: "Loop per tick: the slowest agent's measurement → set point received",
            y_label: "loop (µs)",
            series: vec![Series {
                label: "slowest agent".into(),
                color: color(0),
                points: svg::decimate(&slowest, MAX_POINTS),
            }],
            hlines: Vec::new(),
            marks: &marks,
            t_range,
        }));
    }
    html.push_str(&nyquist::section(s));
    html.push_str("\n</body></html>\n");
    html
}

/// The chosen agents' traces, decimated, coloured by their place in `ids`.
fn series(s: &Scenario, ids: &[usize], traces: &[Vec<(f64, f64)>]) -> Vec<Series> {
    ids.iter()
        .map(|&i| Series {
            label: format!("agent {i}"),
            color: agent_color(s, i),
            points: svg::decimate(&traces[i], MAX_POINTS),
        })
        .collect()
}

/// The x–y plot: paths, obstacles, the route and formation snapshots.
/// Returns the SVG and the snapshot interval.
fn trajectory_svg(
    s: &Scenario,
    rec: &Recording,
    obstacles: &[sensing::record::ObstacleFrame],
    shown: &[usize],
) -> (String, f64) {
    let n = rec.agents;
    let first = rec.frames.first().expect("frames checked non-empty");
    let last = rec.frames.last().expect("frames checked non-empty");
    let mut scene = sensing::scene::Scene::new(s).ok();
    let mut start_rings: Vec<Vec<DVec2>> = Vec::new();
    let mut end_rings: Vec<Vec<DVec2>> = Vec::new();
    if let Some(scene) = scene.as_mut() {
        start_rings = scene
            .at_tick(first.tick)
            .iter()
            .map(|p| p.ring().to_vec())
            .collect();
        let end = scene.at_tick(last.tick);
        for (k, spec) in s.obstacles.iter().enumerate() {
            if !spec.is_static() {
                end_rings.push(end[k].ring().to_vec());
            }
        }
    }
    let waypoints = s.route.waypoints();

    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut grow = |p: [f64; 2]| {
        if p[0].is_finite() && p[1].is_finite() {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
    };
    for f in &rec.frames {
        for st in &f.states {
            grow(st.position_m);
        }
    }
    for r in start_rings.iter().chain(&end_rings) {
        for p in r {
            grow(p.to_array());
        }
    }
    for w in &waypoints {
        grow(*w);
    }
    let r_max = s.agents.iter().map(|a| a.radius_m).fold(0.0, f64::max);
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(0.5);
    let pad = r_max + 0.05 * span;
    let lo = [lo[0] - pad, lo[1] - pad];
    let hi = [hi[0] + pad, hi[1] + pad];
    let (left, top) = (70.0, 30.0);
    let f = svg::Frame::equal(lo, hi, left, top, 620.0, 560.0);
    let legend_w = 170.0;
    let (w, h) = (left + f.width + legend_w, top + f.height + 50.0);

    let mut out = String::new();
    let _ = write!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.0} {h:.0}" font-family="sans-serif" font-size="11" class="trajectory"><text x="{left}" y="16" font-size="13" font-weight="bold">Trajectories (x–y, equal aspect)</text>"#
    );
    svg::axes(&mut out, &f, "x (m)", "y (m)");

    let ring_points = |r: &[DVec2]| {
        r.iter()
            .map(|p| format!("{:.1},{:.1}", f.px(p.x), f.py(p.y)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for r in &start_rings {
        let _ = write!(
            out,
            r##"<polygon points="{}" fill="#9a9a9a" fill-opacity="0.7" stroke="#555"/>"##,
            ring_points(r)
        );
    }
    for r in &end_rings {
        let _ = write!(
            out,
            r##"<polygon points="{}" fill="none" stroke="#555" stroke-dasharray="4 3"/>"##,
            ring_points(r)
        );
    }

    // The route: the path as a dashed polyline, or the goal with its tolerance.
    match &s.route {
        Route::Path { waypoints_m, .. } => {
            let mut pts: Vec<(f64, f64)> = waypoints_m.iter().map(|w| (w[0], w[1])).collect();
            if let Some(w) = waypoints_m.first() {
                pts.push((w[0], w[1]));
            }
            svg::polyline(&mut out, &f, &pts, "#888", r#"stroke-dasharray="6 4""#);
            for (k, w) in waypoints_m.iter().enumerate() {
                let (x, y) = (f.px(w[0]), f.py(w[1]));
                let _ = write!(
                    out,
                    r##"<rect x="{:.1}" y="{:.1}" width="7" height="7" fill="#333"/><text x="{:.1}" y="{:.1}" fill="#333">w{k}</text>"##,
                    x - 3.5,
                    y - 3.5,
                    x + 6.0,
                    y - 6.0
                );
            }
        }
        Route::Goal {
            position_m,
            tolerance_m,
        } => {
            let (x, y) = (f.px(position_m[0]), f.py(position_m[1]));
            let _ = write!(
                out,
                r##"<circle cx="{x:.1}" cy="{y:.1}" r="{:.1}" fill="none" stroke="#333"/><path d="M{:.1} {:.1}L{:.1} {:.1}M{:.1} {:.1}L{:.1} {:.1}" stroke="#333" stroke-width="2"/><text x="{:.1}" y="{:.1}" fill="#333">goal</text>"##,
                (tolerance_m * f.scale_x()).max(4.0),
                x - 6.0,
                y - 6.0,
                x + 6.0,
                y + 6.0,
                x - 6.0,
                y + 6.0,
                x + 6.0,
                y - 6.0,
                x + 8.0,
                y - 8.0
            );
        }
    }

    // Paths, thinned by stride (a path is smooth; its envelope means nothing).
    let stride = rec.frames.len().div_ceil(MAX_POINTS).max(1);
    for &i in shown {
        let mut pts: Vec<(f64, f64)> = rec
            .frames
            .iter()
            .step_by(stride)
            .map(|fr| (fr.states[i].position_m[0], fr.states[i].position_m[1]))
            .collect();
        let p = last.states[i].position_m;
        pts.push((p[0], p[1]));
        pts.retain(|p| p.0.is_finite() && p.1.is_finite());
        svg::polyline(&mut out, &f, &pts, &agent_color(s, i), "");
    }

    // Formation snapshots (the paper's Fig. 11): every `every_s`, and the end.
    let (t0, t1) = (first.tick as f64 * s.dt_s, last.tick as f64 * s.dt_s);
    let (_, every_s) = svg::nice_ticks(0.0, (t1 - t0).max(s.dt_s), 8);
    let every_ticks = ((every_s / s.dt_s).round() as u64).max(1);
    let colour_of = |i: usize| {
        if shown.contains(&i) {
            agent_color(s, i)
        } else {
            "#999".to_string()
        }
    };
    let snapshots = rec
        .frames
        .iter()
        .filter(|fr| fr.tick.is_multiple_of(every_ticks))
        .chain((!last.tick.is_multiple_of(every_ticks)).then_some(last));
    let mut drawn: Option<&plant_sim::record::Frame> = None;
    for fr in snapshots {
        // A formation at rest (the goal reached) is drawn once, not stacked.
        let unmoved = drawn.is_some_and(|d| {
            d.states.iter().zip(&fr.states).all(|(a, b)| {
                let (a, b) = (a.position_m, b.position_m);
                (a[0] - b[0]).hypot(a[1] - b[1]) * f.scale_x() < 1.0
            })
        });
        if unmoved {
            continue;
        }
        drawn = Some(fr);
        let pos = |i: usize| fr.states[i].position_m;
        out.push_str(r#"<g class="snapshot">"#);
        // The virtual circles each robot's camera reported at that tick,
        // turned from its own frame into the world's.
        if let Ok(k) = obstacles.binary_search_by_key(&fr.tick, |o| o.tick) {
            for (i, circles) in obstacles[k].circles.iter().enumerate().take(n) {
                let st = &fr.states[i];
                let (sn, cs) = st.yaw_rad.sin_cos();
                for c in circles {
                    let [x, y] = c.center_m;
                    let w = [
                        st.position_m[0] + cs * x - sn * y,
                        st.position_m[1] + sn * x + cs * y,
                    ];
                    let _ = write!(
                        out,
                        r##"<circle class="virtual" cx="{:.1}" cy="{:.1}" r="{:.1}" fill="none" stroke="#c0392b" stroke-width="0.9" stroke-dasharray="3 2"/>"##,
                        f.px(w[0]),
                        f.py(w[1]),
                        (c.radius_m * f.scale_x()).max(1.0)
                    );
                }
            }
        }
        for i in 0..n {
            if let Some(l) = s.leader[i] {
                let (a, b) = (pos(l), pos(i));
                let _ = write!(
                    out,
                    r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#222" stroke-width="0.9" opacity="0.7"/>"##,
                    f.px(a[0]),
                    f.py(a[1]),
                    f.px(b[0]),
                    f.py(b[1])
                );
            }
        }
        for i in 0..n {
            let p = pos(i);
            let _ = write!(
                out,
                r#"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="{}" fill-opacity="0.25" stroke="{}"/>"#,
                f.px(p[0]),
                f.py(p[1]),
                (s.agents[i].radius_m * f.scale_x()).max(1.5),
                colour_of(i),
                colour_of(i)
            );
        }
        let p = pos(s.master);
        let _ = write!(
            out,
            r##"<text x="{:.1}" y="{:.1}" font-size="9" fill="#222">{}</text>"##,
            f.px(p[0]) + 6.0,
            f.py(p[1]) + 12.0,
            esc(&format!("{:.0} s", fr.tick as f64 * s.dt_s))
        );
        out.push_str("</g>");
    }

    let mut entries: Vec<(String, String, bool)> = shown
        .iter()
        .map(|&i| {
            let role = if i == s.master { "master" } else { "slave" };
            (
                format!("agent {i} ({}, {role})", s.agents[i].kind.name()),
                agent_color(s, i),
                false,
            )
        })
        .collect();
    if shown.len() < n {
        entries.push((
            format!("{} more (circles only)", n - shown.len()),
            "#999".into(),
            false,
        ));
    }
    entries.push(("route".into(), "#888".into(), true));
    if !start_rings.is_empty() {
        entries.push(("obstacle".into(), "#9a9a9a".into(), false));
    }
    svg::legend(&mut out, left + f.width + 14.0, top + 8.0, &entries);
    out.push_str("</svg>\n");
    (out, every_s)
}

/// A number to `digits` decimals; `–` for none.
fn cell(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.digits$}"))
}

fn mode_name(m: Option<Mode>) -> &'static str {
    m.map_or("unknown", Mode::name)
}

fn agents_table(m: Option<&Metrics>) -> String {
    let Some(m) = m else {
        return String::new();
    };
    let mut out = String::from(
        "<table><tr><th>id</th><th>kind</th><th>role</th><th>leader</th><th>formation error max (m)</th><th>rms (m)</th><th>tracking rms (m)</th><th>min clearance (m)</th><th>distance (m)</th><th>restarts</th></tr>\n",
    );
    for a in &m.agents {
        let _ = writeln!(
            out,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            a.id,
            a.kind.name(),
            a.role,
            a.leader.map_or("–".into(), |l| l.to_string()),
            cell(a.formation_error_m.as_ref().map(|e| e.max), 4),
            cell(a.formation_error_m.as_ref().map(|e| e.rms), 4),
            cell(a.tracking_error_m.as_ref().map(|e| e.rms), 4),
            cell(a.min_clearance_m, 3),
            cell(Some(a.distance_m), 2),
            a.restarts,
        );
    }
    out.push_str("</table>\n");
    out
}

fn faults_table(m: Option<&Metrics>) -> String {
    let Some(m) = m else {
        return String::new();
    };
    let mut out = String::new();
    if !m.faults.is_empty() {
        out.push_str("<h3>Faults</h3>\n<table><tr><th>target</th><th>kind</th><th>origin</th><th>at (s)</th><th>restarted (s)</th><th>recovered (s)</th><th>peak error (m)</th><th>min separation (m)</th></tr>\n");
        for f in &m.faults {
            let _ = writeln!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                f.target,
                f.kind,
                f.origin,
                cell(Some(f.at_s), 2),
                cell(f.restarted_s, 2),
                cell(f.recovered_s, 2),
                cell(f.peak_error_m, 3),
                cell(f.min_separation_m, 3),
            );
        }
        out.push_str("</table>\n");
    }
    if !m.avoidances.is_empty() {
        out.push_str("<h3>Avoidances</h3>\n<table><tr><th>start (s)</th><th>end (s)</th><th>modes</th><th>restored after (s)</th><th>off slots after (s)</th></tr>\n");
        for a in &m.avoidances {
            let modes: Vec<&str> = a.modes.iter().map(|m| m.name()).collect();
            let _ = writeln!(
                out,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                cell(Some(a.start_s), 2),
                cell(Some(a.end_s), 2),
                esc(&modes.join(", ")),
                cell(a.restored_after_s, 2),
                cell(Some(a.off_slot_s), 2),
            );
        }
        out.push_str("</table>\n");
    }
    out
}

fn latency(m: Option<&Metrics>) -> String {
    let Some(links) = m.map(|m| &m.latency_us).filter(|l| !l.is_empty()) else {
        return "<p class=\"note\">No latency recorded (an in-process run, or every process was killed).</p>\n".into();
    };
    let mut out = String::from("<table><tr><th>link</th>");
    for c in ["count", "p50", "p90", "p99", "p999", "max"] {
        let _ = write!(
            out,
            "<th>{c}{}</th>",
            if c == "count" { "" } else { " (µs)" }
        );
    }
    out.push_str("</tr>\n");
    let mut groups = Vec::new();
    for (name, l) in links {
        let _ = write!(out, "<tr><td>{}</td><td>{}</td>", esc(name), l.count);
        for v in [l.p50, l.p90, l.p99, l.p999, l.max] {
            let _ = write!(out, "<td>{}</td>", cell(Some(v), 1));
        }
        out.push_str("</tr>\n");
        groups.push((name.clone(), vec![l.p50, l.p99]));
    }
    out.push_str("</table>\n");
    out.push_str(&svg::bar_chart(
        "Latency per link: p50 and p99",
        "latency (µs)",
        &["p50", "p99"],
        &groups,
    ));
    out
}

/// Per tick with answers, the slowest answer's loop in µs (from the
/// recording's per-sample latency; none in an in-process run).
fn slowest_loop_us(rec: &Recording) -> Vec<(f64, f64)> {
    rec.frames
        .iter()
        .filter_map(|f| {
            let worst = f.applied.iter().filter_map(|a| a.loop_ns).max()?;
            Some((f.tick as f64 * rec.dt_s, worst as f64 / 1e3))
        })
        .collect()
}

/// The cumulative distribution of every link's latency, merged over the
/// run's processes from the histograms in the recording.
fn latency_cdf(files: &[formica_node::latency::LatencyFile]) -> String {
    let series = latency_cdf_series(files);
    if series.is_empty() {
        return String::new();
    }
    svg::cdf_chart("Latency per link: cumulative distribution", "µs", &series)
}

/// Per link with samples: (µs, fraction of samples ≤ it) at every bucket.
fn latency_cdf_series(files: &[formica_node::latency::LatencyFile]) -> Vec<Series> {
    let mut merged: std::collections::BTreeMap<&str, std::collections::BTreeMap<u64, u64>> =
        Default::default();
    for f in files {
        for (link, buckets) in &f.links {
            let m = merged.entry(link.as_str()).or_default();
            for &(ns, n) in buckets {
                *m.entry(ns).or_default() += n;
            }
        }
    }
    formica_node::latency::Link::ALL
        .iter()
        .enumerate()
        .filter_map(|(k, l)| {
            let m = merged.get(l.name()).filter(|m| !m.is_empty())?;
            let total = m.values().sum::<u64>() as f64;
            let mut acc = 0u64;
            let pts = m
                .iter()
                .map(|(&ns, &n)| {
                    acc += n;
                    (ns as f64 / 1e3, acc as f64 / total)
                })
                .collect();
            Some(Series {
                label: l.name().to_string(),
                color: color(k),
                points: pts,
            })
        })
        .collect()
}

const CSS: &str = "body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 1em;color:#222}\
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em;border-bottom:1px solid #ccc}\
.summary{font-size:1.05em;font-weight:bold;padding:.5em .8em;border-radius:4px}\
.pass{background:#e3f4e3;border:1px solid #2a8a2a}.fail{background:#fbe4e4;border:1px solid #b00}\
.meta,.note{color:#555;font-size:.9em}table{border-collapse:collapse;font-size:.9em;margin:.5em 0}\
td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}th{background:#f3f3f3}svg{display:block;margin:.5em 0}";

#[cfg(test)]
mod tests {
    use super::*;
    use plant_sim::record::{Applied, Recorder};
    use protocol::wire::RobotState;

    /// A minimal XML well-formedness check: one root element, balanced
    /// tags, quoted and unique attributes, no `<` in values, and only the
    /// predefined or numeric entities.
    pub(super) fn check_xml(s: &str) -> Result<(), String> {
        let b = s.as_bytes();
        let mut i = 0;
        let mut stack: Vec<&str> = Vec::new();
        let mut roots = 0;
        let name_end = |from: usize| {
            let mut j = from;
            while j < b.len() && (b[j].is_ascii_alphanumeric() || b"_-:.".contains(&b[j])) {
                j += 1;
            }
            j
        };
        let entity = |at: usize| -> Result<usize, String> {
            let end = s[at..]
                .find(';')
                .filter(|&e| e <= 10)
                .ok_or_else(|| format!("bare & at {at}"))?;
            let body = &s[at + 1..at + end];
            let ok = matches!(body, "amp" | "lt" | "gt" | "quot" | "apos")
                || body
                    .strip_prefix("#x")
                    .is_some_and(|h| !h.is_empty() && h.chars().all(|c| c.is_ascii_hexdigit()))
                || body
                    .strip_prefix('#')
                    .is_some_and(|d| !d.is_empty() && d.chars().all(|c| c.is_ascii_digit()));
            if ok {
                Ok(at + end + 1)
            } else {
                Err(format!("unknown entity &{body}; at {at}"))
            }
        };
        while i < b.len() {
            match b[i] {
                b'<' if s[i..].starts_with("</") => {
                    let j = name_end(i + 2);
                    let name = &s[i + 2..j];
                    if s[j..].trim_start().as_bytes().first() != Some(&b'>') {
                        return Err(format!("malformed end tag </{name} at {i}"));
                    }
                    match stack.pop() {
                        Some(open) if open == name => {}
                        other => return Err(format!("</{name}> at {i} closes {other:?}")),
                    }
                    i = j + s[j..].find('>').expect("checked") + 1;
                }
                b'<' => {
                    let mut j = name_end(i + 1);
                    let name = &s[i + 1..j];
                    if name.is_empty() || !b[i + 1].is_ascii_alphabetic() {
                        return Err(format!("bad tag name at {i}"));
                    }
                    if stack.is_empty() {
                        roots += 1;
                        if roots > 1 {
                            return Err(format!("a second root <{name}> at {i}"));
                        }
                    }
                    let mut seen: Vec<&str> = Vec::new();
                    loop {
                        let ws = j;
                        while j < b.len() && b[j].is_ascii_whitespace() {
                            j += 1;
                        }
                        if j >= b.len() {
                            return Err(format!("unterminated <{name}>"));
                        }
                        if s[j..].starts_with("/>") {
                            j += 2;
                            break;
                        }
                        if b[j] == b'>' {
                            stack.push(name);
                            j += 1;
                            break;
                        }
                        if ws == j {
                            return Err(format!("no space before an attribute in <{name}> at {j}"));
                        }
                        let k = name_end(j);
                        let attr = &s[j..k];
                        if attr.is_empty() {
                            return Err(format!("bad attribute in <{name}> at {j}"));
                        }
                        if seen.contains(&attr) {
                            return Err(format!("duplicate attribute {attr} in <{name}>"));
                        }
                        seen.push(attr);
                        if b.get(k) != Some(&b'=') {
                            return Err(format!("attribute {attr} without = in <{name}>"));
                        }
                        let q = *b.get(k + 1).ok_or("truncated attribute")?;
                        if q != b'"' && q != b'\'' {
                            return Err(format!("unquoted attribute {attr} in <{name}>"));
                        }
                        let close = s[k + 2..]
                            .find(q as char)
                            .ok_or_else(|| format!("unterminated value of {attr}"))?
                            + k
                            + 2;
                        let value = &s[k + 2..close];
                        if value.contains('<') {
                            return Err(format!("< in the value of {attr}"));
                        }
                        let mut v = 0;
                        while let Some(a) = value[v..].find('&') {
                            v = entity(k + 2 + v + a)? - (k + 2);
                        }
                        j = close + 1;
                    }
                    i = j;
                }
                b'&' => i = entity(i)?,
                c => {
                    if stack.is_empty() && !c.is_ascii_whitespace() {
                        return Err(format!("text outside the root at {i}"));
                    }
                    i += 1;
                }
            }
        }
        if let Some(open) = stack.last() {
            return Err(format!("<{open}> never closed"));
        }
        if roots != 1 {
            return Err("no root element".into());
        }
        Ok(())
    }

    pub(super) fn svg_blocks(html: &str) -> Vec<&str> {
        let mut out = Vec::new();
        let mut rest = html;
        while let Some(a) = rest.find("<svg") {
            let end = rest[a..].find("</svg>").expect("closed svg") + a + "</svg>".len();
            out.push(&rest[a..end]);
            rest = &rest[end..];
        }
        out
    }

    #[test]
    fn the_latency_cdf_merges_processes_and_rises_to_one() {
        use formica_node::latency::LatencyFile;
        let file = |process: &str, loops: Vec<(u64, u64)>| LatencyFile {
            process: process.into(),
            cpu_s: 0.0,
            links: vec![("loop".into(), loops), ("obstacles".into(), vec![])],
        };
        let svg = latency_cdf(&[
            file("plant", vec![(10_000, 3), (100_000, 1)]),
            file("plant", vec![(10_000, 4), (2_000_000, 2)]),
        ]);
        assert_eq!(check_xml(&svg), Ok(()));
        assert!(svg.contains(">loop<"), "{svg}");
        let points = &latency_cdf_series(&[
            file("plant", vec![(10_000, 3), (100_000, 1)]),
            file("plant", vec![(10_000, 4), (2_000_000, 2)]),
        ])[0]
            .points;
        // Merged: 7 of the 10 loop samples at 10 µs, 8 by 100 µs, all by 2 ms.
        assert_eq!(points, &[(10.0, 0.7), (100.0, 0.8), (2000.0, 1.0)]);
        assert!(!svg.contains("obstacles"), "an empty link is left out");
        // Decade ticks from 10 µs to 10 ms.
        for t in [">10<", ">100<", ">1000<", ">10000<"] {
            assert!(svg.contains(t), "tick {t}");
        }
        assert!(latency_cdf(&[]).is_empty());
    }

    #[test]
    fn the_checker_rejects_malformed_xml() {
        assert_eq!(
            check_xml(r#"<svg a="1"><g b='2'/>x &amp; &#60;</svg>"#),
            Ok(())
        );
        for bad in [
            "<svg><g></svg>",
            "<svg a=1/>",
            "<svg>a & b</svg>",
            r#"<svg a="1" a="2"/>"#,
            r#"<svg a="<"/>"#,
            "<svg/><svg/>",
            "<svg>",
            r#"<svg a="1"b="2"/>"#,
            "<svg>&nbsp;</svg>",
            "</svg>",
        ] {
            assert!(check_xml(bad).is_err(), "accepted {bad}");
        }
    }

    /// A run directory in the temp dir, removed on drop.
    pub(super) struct Fixture(std::path::PathBuf);

    impl Drop for Fixture {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    const SCENARIO: &str = r#"
name = "synthetic"
description = "synthetic <&> \"run\""
dt_s = 0.1
duration_s = 30.0
edges = [[0, 1], [0, 2]]
[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]
[[agents]]
id = 1
kind = "uav"
start_m = [-1.0, -1.0]
offset_m = [-1.0, -1.0]
[[agents]]
id = 2
kind = "ugv"
start_m = [-1.0, 1.0]
offset_m = [-1.0, 1.0]
[path]
waypoints_m = [[0.0, 0.0], [4.0, 0.0]]
[formation]
tolerance_m = 0.1
[[obstacles]]
box = { center_m = [2.0, 2.5], size_m = [0.4, 0.4] }
[[obstacles]]
circle = { center_m = [3.0, -2.5], radius_m = 0.3 }
motion = { waypoints_m = [[0.0, 1.0]], speed_mps = 0.05 }
"#;

    /// A run's metrics as `metrics.json` holds them (every field: the
    /// fixture is read back as the typed [`Metrics`]).
    pub(super) fn metrics() -> Metrics {
        let stats = |max: f64, rms: f64| serde_json::json!({"max": max, "rms": rms});
        let link = |p50: f64| {
            serde_json::json!({"count": 300, "p50": p50, "p90": 1.5 * p50, "p99": 3.5 * p50,
                               "p999": 5.5 * p50, "max": 10.0 * p50})
        };
        serde_json::from_value(serde_json::json!({
            "scenario": "synthetic", "outcome": "completed", "run_id": "rtest", "clock": "lockstep",
            "in_process": false, "ticks": 300, "dt_s": 0.1, "sim_s": 30.0, "wall_s": 1.0,
            "realtime_factor": 30.0, "trajectory_sha256": "00",
            "agents": [
                {"id": 0, "kind": "ugv", "role": "master", "leader": null, "restarts": 0,
                 "formation_error_m": null, "formation_error_outside_avoidance_m": null,
                 "tracking_error_m": null, "min_clearance_m": 1.2, "distance_m": 3.0},
                {"id": 1, "kind": "uav", "role": "slave", "leader": 0, "restarts": 1,
                 "formation_error_m": stats(0.05, 0.02),
                 "formation_error_outside_avoidance_m": stats(0.04, 0.02),
                 "tracking_error_m": stats(0.01, 0.005), "min_clearance_m": 1.0, "distance_m": 3.1}
            ],
            "lap_time_s": 25.0, "goal_time_s": null, "goal_reached": true, "route": "path",
            "cut_short": false, "task_failures": [],
            "min_separation_m": 0.9, "min_clearance_m": 1.0,
            "safety": {"contacts": 0, "overlaps": 0, "min_clearance_m": 1.0, "min_separation_m": 0.9,
                       "filter_active_fraction": 0.0, "max_filter_correction_mps": 0.0},
            "avoidances": [{"start_s": 8.0, "end_s": 10.0, "modes": ["avoid-slave"],
                            "restored_after_s": 1.5, "off_slot_s": 0.5}],
            "faults": [{"target": "agent 1", "kind": "kill", "origin": "scheduled", "at_s": 5.0,
                        "detected_s": 5.1, "restarted_s": 5.2, "rejoined_s": 5.3,
                        "detection_ms": 3.0, "rejoin_ms": 40.0,
                        "recovered_s": 7.0, "peak_error_m": 0.3, "min_separation_m": 0.9}],
            "restarts": 1, "unrecovered": 0, "shm_leftovers": 0,
            "latency_us": {"loop": link(70.0), "setpoint": link(25.0)},
            "cpu": {"plant_s": 0.1, "sense_s": 0.0, "agents_s": 0.2, "per_agent_pct": 3.3},
            "startup_s": null, "deadline_misses": 0, "stale_setpoints": 0, "rejected_samples": 0,
            "mode_changes": [{"agent": 1, "tick": 80, "t_s": 8.0, "mode": "avoid-slave"},
                             {"agent": 1, "tick": 100, "t_s": 10.0, "mode": "formation"},
                             // A code no mode has (a user's program sent it).
                             {"agent": 2, "tick": 120, "t_s": 12.0, "mode": null}]
        }))
        .expect("the fixture is a complete metrics.json")
    }

    pub(super) fn fixture(tag: &str, metrics: &Metrics) -> Fixture {
        let dir = std::env::temp_dir().join(format!("formica-report-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("scenario.toml"), SCENARIO).unwrap();
        std::fs::write(
            dir.join("metrics.json"),
            serde_json::to_string(metrics).unwrap(),
        )
        .unwrap();
        let mut rec = Recorder::create(&dir.join("trajectory.bin"), 3, 0.1).unwrap();
        let offsets = [[0.0, 0.0], [-1.0, -1.0], [-1.0, 1.0]];
        for k in 0..300u64 {
            let t = k as f64 * 0.1;
            let master = [t * 4.0 / 30.0, 0.0];
            let wobble = 0.05 * (t * 0.7).sin();
            let states: Vec<RobotState> = (0..3)
                .map(|i| RobotState {
                    position_m: [
                        master[0] + offsets[i][0] + if i > 0 { wobble } else { 0.0 },
                        master[1] + offsets[i][1],
                    ],
                    velocity_mps: [4.0 / 30.0, 0.0],
                    yaw_rad: 0.1 * i as f64 + 0.01 * t,
                    yaw_rate_radps: 0.01,
                })
                .collect();
            let applied: Vec<Applied> = offsets
                .iter()
                .map(|o| Applied {
                    offset_m: *o,
                    slot: protocol::wire::Slot {
                        tracked_offset_m: *o,
                        ..Default::default()
                    },
                    ..Applied::default()
                })
                .collect();
            rec.write(k, &states, &applied).unwrap();
        }
        rec.finish().unwrap();
        Fixture(dir)
    }

    pub(super) fn build(f: &Fixture) -> String {
        let code = run(&f.0).expect("report builds");
        assert_eq!(code, ExitCode::SUCCESS);
        std::fs::read_to_string(f.0.join("report.html")).expect("report.html written")
    }

    #[test]
    fn a_report_has_every_section_and_well_formed_svg() {
        let f = fixture("ok", &metrics());
        let html = build(&f);
        assert!(
            html.contains(r#"<p class="summary pass">PASS — min separation 0.900 m"#),
            "{}",
            &html[..html.len().min(2000)]
        );
        for id in [
            "trajectories",
            "formation-error",
            "separation",
            "yaw",
            "latency",
            "nyquist",
        ] {
            assert!(
                html.contains(&format!("<h2 id=\"{id}\">")),
                "no section {id}"
            );
        }
        // The scenario's text is escaped, never raw markup.
        assert!(html.contains("synthetic &lt;&amp;&gt; &quot;run&quot;"));
        assert!(!html.contains("synthetic <&>"));
        // Marks: the fault, the restart, the mode changes.
        for label in ["agent 1 kill", "restart agent 1", "agent 1 avoid-slave"] {
            assert!(html.contains(label), "no mark {label}");
        }
        // Obstacles: two at the start, the moving one again at the end.
        assert_eq!(html.matches("<polygon").count(), 3);
        assert!(html.contains("Clearance from each robot circle"));
        assert!(html.contains("<td>loop</td>") && html.contains("Latency per link"));
        assert!(only_svg_namespace(&html), "a script or a URL in the report");
        let blocks = svg_blocks(&html);
        let nyquist = html.find("<h2 id=\"nyquist\">").expect("nyquist section");
        assert_eq!(
            svg_blocks(&html[..nyquist]).len(),
            6,
            "trajectory, error, separation, clearance, yaw, latency"
        );
        for b in blocks {
            if let Err(e) = check_xml(b) {
                panic!("malformed svg: {e}\n{}", &b[..b.len().min(400)]);
            }
        }
    }

    /// The only URL in a report is the SVG namespace (no network access).
    fn only_svg_namespace(html: &str) -> bool {
        !html.contains("<script")
            && html
                .replace("http://www.w3.org/2000/svg", "")
                .find("http")
                .is_none()
    }

    #[test]
    fn overlap_fails_the_report() {
        let mut m = metrics();
        m.min_separation_m = Some(-0.1);
        let f = fixture("overlap", &m);
        let html = build(&f);
        assert!(html.contains(
            r#"<p class="summary fail">FAIL (robots overlapped: min separation -0.100 m)"#
        ));
    }

    #[test]
    fn the_verdict_follows_the_rules() {
        let s = Scenario::parse("synthetic.toml", SCENARIO).unwrap();
        assert!(verdict(&s, Some(&metrics())).pass);
        let fails = |edit: &dyn Fn(&mut Metrics), why: &str| {
            let mut m = metrics();
            edit(&mut m);
            let v = verdict(&s, Some(&m));
            assert!(!v.pass, "passed with {why}");
            assert!(v.line().contains(why), "{} lacks {why}", v.line());
        };
        fails(
            &|m| m.outcome = Outcome::Interrupted(None),
            "run interrupted",
        );
        fails(
            &|m| m.outcome = Outcome::Failed("restart budget exhausted".into()),
            "run failed: restart budget exhausted",
        );
        let none = verdict(&s, None);
        assert!(
            !none.pass && none.line().contains("no metrics"),
            "{}",
            none.line()
        );
        fails(&|m| m.min_separation_m = Some(-0.01), "overlapped");
        fails(&|m| m.min_clearance_m = Some(-0.02), "hit an obstacle");
        fails(&|m| m.lap_time_s = None, "lap not reached within 30.0 s");
        fails(
            &|m| m.avoidances[0].restored_after_s = None,
            "1 avoidance(s) without the formation restored",
        );
        fails(
            &|m| m.faults[0].recovered_s = None,
            "not recovered: agent 1 kill at 5.00 s",
        );
    }

    #[test]
    fn a_missing_directory_is_bad_input() {
        let e = run(Path::new("/nonexistent/run")).unwrap_err();
        let coded = e.downcast_ref::<exit::Coded>().expect("coded");
        assert_eq!(coded.code, exit::BAD_INPUT);
        assert!(coded.message.contains("/nonexistent/run"));
    }
}
