//! The one way a scenario file becomes a [`Scenario`] a command may act on.
//!
//! `formica run`, `formica check SCENARIO` and the scenario generator's
//! property test all load through [`load`] / [`parse`], so they accept and
//! refuse the same files. On top of the schema checks of
//! [`Scenario::parse`] (which cannot see geometry: `protocol` does not
//! depend on `sensing`) this adds what needs the obstacle footprints:
//!
//! - every footprint must be usable (a self-intersecting polygon is refused
//!   here, not first by the detector process);
//! - no robot may start, and the master may not be sent (goal, path
//!   waypoint), and no slave's final slot (the route's end plus the offsets
//!   of the last phase in force, composed along the leader tree) may lie
//!   inside an obstacle or closer to it than the robot's radius plus
//!   `sensing.margin_m`.
//!
//! Moving obstacles: starts are checked against the footprint at t = 0; the
//! goal, waypoints and final slots against a static obstacle where it
//! stands and against a moving one where it comes to rest (a motion that
//! does not repeat ends there for good). A repeating motion only passes
//! through: a robot can wait for it, so it is not checked for those.

use std::path::Path;

use anyhow::Result;
use glam::DVec2;
use protocol::scenario::{Route, Scenario, Trigger};
use sensing::footprint::PreparedFootprint;

/// Load, validate and certify-check the models of a scenario file; any
/// problem is a one-line bad-input error (exit 2) naming the field.
pub fn load(path: &Path) -> Result<Scenario> {
    let s = Scenario::load(path).map_err(|e| formica_node::exit::bad_input(e.to_string()))?;
    check(&s, &path.display().to_string(), Programs::MustExist)
        .map_err(formica_node::exit::bad_input)?;
    Ok(s)
}

/// [`load`] for a scenario whose `agents[].program` may name a binary of
/// this workspace that is not built yet (a shipped scenario on a fresh
/// clone): the program argv is still checked, only its file is not.
#[cfg(test)]
pub fn load_unbuilt(path: &Path) -> Result<Scenario> {
    let s = Scenario::load(path).map_err(|e| formica_node::exit::bad_input(e.to_string()))?;
    check(&s, &path.display().to_string(), Programs::MayBeUnbuilt)
        .map_err(formica_node::exit::bad_input)?;
    Ok(s)
}

/// Whether validation requires each agent program's file to exist now.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Programs {
    MustExist,
    #[cfg_attr(not(test), allow(dead_code))]
    MayBeUnbuilt,
}

/// [`load`] on text in memory; `file` names it in errors.
pub fn parse(file: &str, text: &str) -> Result<Scenario, String> {
    let s = Scenario::parse(file, text).map_err(|e| e.to_string())?;
    check(&s, file, Programs::MustExist)?;
    Ok(s)
}

/// What the schema cannot check: the models exist, the footprints are
/// usable, and nobody starts, is sent or ends up in or too near an obstacle.
fn check(s: &Scenario, file: &str, programs: Programs) -> Result<(), String> {
    validate_models(s, Path::new(file))?;
    let fields = s
        .agents
        .iter()
        .map(|a| (format!("agents[{}].program", a.id), &a.program))
        .chain([
            ("programs.plant".to_string(), &s.programs.plant),
            ("programs.sense".to_string(), &s.programs.sense),
        ]);
    for (field, argv) in fields {
        if let Some(argv) = argv {
            let resolved = UserProgram::resolve(Path::new(file), argv);
            let unbuilt = programs == Programs::MayBeUnbuilt
                && matches!(&resolved, Err(e) if e.ends_with(NOT_EXECUTABLE));
            if !unbuilt {
                resolved.map_err(|e| format!("{file}: {field}: {e}"))?;
            }
        }
    }
    let mut scene = sensing::scene::Scene::new(s).map_err(|e| format!("{file}: {e}"))?;
    if scene.is_empty() {
        return Ok(());
    }
    clearances(s, &mut scene).map_err(|e| format!("{file}: {e}"))
}

/// Every model a scenario names must exist (the schema cannot know the
/// plant library's names): a one-line error naming the field otherwise.
pub fn validate_models(s: &Scenario, file: &std::path::Path) -> Result<(), String> {
    for (i, a) in s.agents.iter().enumerate() {
        for (axis, model) in [("x", &a.model_x), ("y", &a.model_y), ("yaw", &a.model_yaw)] {
            if let Err(e) = plant_sim::models::resolve(model) {
                return Err(format!("{}: agents[{i}].model.{axis}: {e}", file.display()));
            }
        }
    }
    Ok(())
}

/// A user's own program (`agents[].program`, `programs.plant`,
/// `programs.sense`), resolved: what to exec and
/// where. A program path with a `/` is relative to the scenario file's
/// directory (a bare name is looked up on `PATH`), and the program runs in
/// that directory, so a relative script argument resolves there too — the
/// scenario is portable with its programs beside it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UserProgram {
    pub exe: std::path::PathBuf,
    pub args: Vec<String>,
    /// The scenario file's directory (absolute).
    pub cwd: std::path::PathBuf,
    /// The argv as written, for messages.
    pub written: Vec<String>,
}

impl UserProgram {
    pub fn resolve(scenario: &Path, argv: &[String]) -> Result<Self, String> {
        let Some((name, args)) = argv.split_first() else {
            return Err(
                "empty: give the program and its arguments, e.g. [\"python3\", \"agent.py\"]"
                    .into(),
            );
        };
        if name.is_empty() {
            return Err("the program name is empty".into());
        }
        let dir = scenario.parent().filter(|d| !d.as_os_str().is_empty());
        let cwd = std::path::absolute(dir.unwrap_or(Path::new(".")))
            .map_err(|e| format!("cannot resolve the scenario's directory: {e}"))?;
        let exe = if name.contains('/') {
            let p = std::path::absolute(cwd.join(name)).unwrap_or_else(|_| cwd.join(name));
            if !is_executable(&p) {
                return Err(format!("{name:?} ({}){NOT_EXECUTABLE}", p.display()));
            }
            p
        } else {
            let path = std::env::var_os("PATH").unwrap_or_default();
            std::env::split_paths(&path)
                .map(|d| d.join(name))
                .find(|p| is_executable(p))
                .ok_or_else(|| format!("{name:?} is not an executable found on PATH"))?
        };
        Ok(Self {
            exe,
            args: args.to_vec(),
            cwd,
            written: argv.to_vec(),
        })
    }
}

const NOT_EXECUTABLE: &str = " is not an executable file";

/// A regular file (or a link to one) this user may execute.
fn is_executable(p: &Path) -> bool {
    use std::os::unix::ffi::OsStrExt;
    let Ok(m) = std::fs::metadata(p) else {
        return false;
    };
    let Ok(c) = std::ffi::CString::new(p.as_os_str().as_bytes()) else {
        return false;
    };
    // SAFETY: access reads the NUL-terminated path it is given.
    m.is_file() && unsafe { libc::access(c.as_ptr(), libc::X_OK) } == 0
}

/// A point a robot of `radius_m` must be able to stand on, and the field it
/// comes from.
struct Spot {
    field: String,
    what: String,
    at: [f64; 2],
    radius_m: f64,
}

fn clearances(s: &Scenario, scene: &mut sensing::scene::Scene) -> Result<(), String> {
    let margin = s.sensing.margin_m;
    let starts: Vec<Spot> = s
        .agents
        .iter()
        .map(|a| Spot {
            field: format!("agents[{}].start_m", a.id),
            what: format!("agent {}'s start", a.id),
            at: a.start_m,
            radius_m: a.radius_m,
        })
        .collect();
    let now = scene.at_tick(0);
    first_too_close(&starts, now.iter().enumerate(), margin)?;

    // Where the master is sent, and where every robot ends up.
    let master_r = s.agents[s.master].radius_m;
    let mut sent: Vec<Spot> = Vec::new();
    let end = match &s.route {
        Route::Goal { position_m, .. } => {
            sent.push(Spot {
                field: "goal.position_m".into(),
                what: "the goal".into(),
                at: *position_m,
                radius_m: master_r,
            });
            *position_m
        }
        Route::Path { waypoints_m, .. } => {
            for (k, w) in waypoints_m.iter().enumerate() {
                sent.push(Spot {
                    field: format!("path.waypoints_m[{k}]"),
                    what: format!("waypoint {k}"),
                    at: *w,
                    radius_m: master_r,
                });
            }
            // A lap ends back at the first waypoint.
            waypoints_m[0]
        }
    };
    // The last phase that takes effect within the run.
    let (k, phase) = s
        .phases
        .iter()
        .enumerate()
        .rfind(|(_, p)| !matches!(p.trigger, Trigger::Time(t) if t >= s.duration_s))
        .expect("phase 0 triggers at t = 0");
    let slots = s.formation_positions(phase);
    for (i, rel) in slots.iter().enumerate() {
        if i == s.master {
            continue;
        }
        sent.push(Spot {
            field: if k == 0 {
                format!("agents[{i}].offset_m")
            } else {
                format!("formation.phases[{}].offsets_m", k - 1)
            },
            what: format!("agent {i}'s final slot"),
            at: [end[0] + rel[0], end[1] + rel[1]],
            radius_m: s.agents[i].radius_m,
        });
    }
    // Static obstacles where they stand, moving ones where they come to rest.
    let resting: Vec<(usize, PreparedFootprint)> = s
        .obstacles
        .iter()
        .enumerate()
        .filter_map(|(j, o)| match &o.motion {
            None => Some((j, scene.at_tick(0)[j].clone())),
            Some(m) if !m.repeat => {
                let last = *m.points_m.last().expect("motion starts at [0, 0]");
                sensing::scene::footprint(o)
                    .translated(DVec2::from_array(last))
                    .prepare()
                    .ok()
                    .map(|p| (j, p))
            }
            Some(_) => None,
        })
        .collect();
    first_too_close(&sent, resting.iter().map(|(j, p)| (*j, p)), margin)
}

fn first_too_close<'a>(
    spots: &[Spot],
    obstacles: impl Iterator<Item = (usize, &'a PreparedFootprint)> + Clone,
    margin_m: f64,
) -> Result<(), String> {
    for spot in spots {
        for (j, fp) in obstacles.clone() {
            let gap = fp.distance_to_circle(DVec2::from_array(spot.at), spot.radius_m);
            if gap < margin_m {
                let where_ = if gap < -spot.radius_m {
                    "inside"
                } else if gap < 0.0 {
                    "overlapping"
                } else {
                    "too close to"
                };
                return Err(format!(
                    "{}: {} [{:.3}, {:.3}] is {where_} obstacles[{j}] (gap {gap:.3} m; a robot of radius {:.3} m needs sensing.margin_m = {margin_m:.3} m)",
                    spot.field, spot.what, spot.at[0], spot.at[1], spot.radius_m
                ));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"name = "t"
edges = [[0, 1], [1, 2]]

[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]

[[agents]]
id = 1
kind = "ugv"
start_m = [-0.8, 0.0]
offset_m = [-0.8, 0.0]

[[agents]]
id = 2
kind = "uav"
start_m = [-1.6, 0.0]
offset_m = [-0.8, 0.0]

[goal]
position_m = [8.0, 0.0]
"#;

    fn with(obstacle: &str) -> Result<Scenario, String> {
        parse("v.toml", &format!("{BASE}\n[[obstacles]]\n{obstacle}\n"))
    }

    #[test]
    fn a_clear_scenario_loads() {
        with("circle = { center_m = [4.0, 1.5], radius_m = 0.3 }").unwrap();
    }

    #[test]
    fn a_start_inside_an_obstacle_names_the_agent() {
        let e = with("box = { center_m = [-1.6, 0.0], size_m = [0.4, 0.4] }").unwrap_err();
        assert!(e.starts_with("v.toml: agents[2].start_m:"), "{e}");
        assert!(e.contains("inside obstacles[0]"), "{e}");
        assert_eq!(e.lines().count(), 1);
    }

    #[test]
    fn a_start_within_the_margin_is_refused() {
        // Gap 0.03 m: outside the circle, inside the 0.05 m margin.
        let e = with("circle = { center_m = [0.0, 0.49], radius_m = 0.3 }").unwrap_err();
        assert!(e.contains("agents[0].start_m"), "{e}");
        assert!(e.contains("too close to obstacles[0]"), "{e}");
        // 0.06 m is enough.
        with("circle = { center_m = [0.0, 0.52], radius_m = 0.3 }").unwrap();
    }

    #[test]
    fn a_goal_inside_an_obstacle_is_refused() {
        let e = with("circle = { center_m = [8.0, 0.2], radius_m = 0.5 }").unwrap_err();
        assert!(e.contains("goal.position_m"), "{e}");
    }

    #[test]
    fn a_blocked_final_slot_is_refused_along_the_chain() {
        // Agent 2 ends at goal − 1.6 m in x: composed through agent 1.
        let e = with("box = { center_m = [6.4, 0.0], size_m = [0.3, 0.3] }").unwrap_err();
        assert!(e.contains("agents[2].offset_m"), "{e}");
        assert!(e.contains("agent 2's final slot [6.400, 0.000]"), "{e}");
    }

    #[test]
    fn a_later_phase_decides_the_final_slot() {
        let text = format!(
            "{BASE}\n[[formation.phases]]\nat_s = 5.0\noffsets_m = {{ 2 = [0.0, 0.8] }}\n\n[[obstacles]]\nbox = {{ center_m = [6.4, 0.0], size_m = [0.3, 0.3] }}\n"
        );
        // Agent 2 now ends beside agent 1, and the box is free.
        parse("v.toml", &text).unwrap();
        let blocked = text.replace("center_m = [6.4, 0.0]", "center_m = [7.2, 0.8]");
        let e = parse("v.toml", &blocked).unwrap_err();
        assert!(e.contains("formation.phases[0].offsets_m"), "{e}");
    }

    #[test]
    fn a_waypoint_inside_an_obstacle_is_refused() {
        let text = BASE.replace(
            "[goal]\nposition_m = [8.0, 0.0]",
            "[path]\nwaypoints_m = [[3.0, 0.0], [6.0, 3.0], [0.0, 3.0]]",
        );
        let e = parse(
            "v.toml",
            &format!("{text}\n[[obstacles]]\npolygon_m = [[5.5, 2.5], [6.5, 2.5], [6.0, 3.5]]\n"),
        )
        .unwrap_err();
        assert!(e.contains("path.waypoints_m[1]"), "{e}");
    }

    #[test]
    fn a_moving_obstacle_is_judged_at_rest_for_the_goal_and_at_zero_for_starts() {
        // Comes to rest on the goal: refused.
        let e = with(
            "circle = { center_m = [8.0, 3.0], radius_m = 0.3 }\nmotion = { waypoints_m = [[0.0, -3.0]], speed_mps = 0.2 }",
        )
        .unwrap_err();
        assert!(e.contains("goal.position_m"), "{e}");
        // Passes through the goal and goes round again: the master can wait.
        with(
            "circle = { center_m = [8.0, 3.0], radius_m = 0.3 }\nmotion = { waypoints_m = [[0.0, -6.0]], speed_mps = 0.2, repeat = true }",
        )
        .unwrap();
        // Starts on a robot and walks away: refused (t = 0).
        let e = with(
            "circle = { center_m = [0.0, 0.0], radius_m = 0.3 }\nmotion = { waypoints_m = [[0.0, 5.0]], speed_mps = 0.2 }",
        )
        .unwrap_err();
        assert!(e.contains("agents[0].start_m"), "{e}");
    }

    #[test]
    fn a_self_intersecting_polygon_is_refused_here() {
        let e = with("polygon_m = [[3.0, 3.0], [4.0, 4.0], [4.0, 3.0], [3.0, 4.0]]").unwrap_err();
        assert!(e.starts_with("v.toml: obstacles[0]:"), "{e}");
        assert!(e.contains("simple polygon"), "{e}");
    }
}
