//! Bad scenario files: exit 2, one line with file, line, column and field;
//! nothing is spawned.

use std::time::Duration;

use crate::util::{self, TempDir};

const GOOD: &str = r#"name = "t"
dt_s = 0.01
duration_s = 10.0
edges = [[0, 1]]

[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]

[[agents]]
id = 1
kind = "ugv"
start_m = [-1.0, 0.0]
offset_m = [-1.0, 0.0]

[path]
waypoints_m = [[1.0, 0.0]]
"#;

fn check_bad(text: &str, expect: &[&str]) {
    let dir = TempDir::new("bad");
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).unwrap();
    let out = dir.join("run");
    let o = util::formica_run(
        &[
            "run",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(o.status.code(), Some(2), "{}", util::stderr(&o));
    let err = util::stderr(&o);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("bad.toml:"), "{err}");
    for e in expect {
        assert!(err.contains(e), "expected {e:?} in {err}");
    }
    assert!(
        !out.exists(),
        "nothing may be spawned or written for a bad file"
    );
}

#[test]
fn good_file_is_accepted() {
    let dir = TempDir::new("good");
    let path = dir.join("good.toml");
    std::fs::write(&path, GOOD).unwrap();
    let out = dir.join("run");
    let o = util::formica_run(
        &[
            "run",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "-q",
        ],
        Duration::from_secs(120),
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
}

#[test]
fn unknown_key() {
    check_bad(
        &GOOD.replace("duration_s = 10.0", "duration_s = 10.0\nspeeed = 2"),
        &[":4:", "speeed"],
    );
}

#[test]
fn wrong_type() {
    check_bad(&GOOD.replace("dt_s = 0.01", "dt_s = \"fast\""), &[":2:"]);
}

#[test]
fn edge_names_a_missing_agent() {
    check_bad(&GOOD.replace("[[0, 1]]", "[[0, 5]]"), &["edges[0]", "5"]);
}

#[test]
fn cycle() {
    check_bad(&GOOD.replace("[[0, 1]]", "[[0, 1], [1, 0]]"), &["edges"]);
}

#[test]
fn dt_not_positive() {
    check_bad(
        &GOOD.replace("dt_s = 0.01", "dt_s = -0.01"),
        &[":2:", "dt_s"],
    );
}

#[test]
fn positive_gain() {
    check_bad(
        &format!("{GOOD}\n[gains]\nk_c = [0.5, -0.5]\n"),
        &["gains.k_c", "negative"],
    );
}

#[test]
fn robots_inside_each_other() {
    check_bad(
        &GOOD.replace("offset_m = [-1.0, 0.0]", "offset_m = [-0.1, 0.0]"),
        &["inside each other"],
    );
}

#[test]
fn unknown_model() {
    check_bad(
        &GOOD.replace(
            "kind = \"ugv\"\nstart_m = [-1.0, 0.0]",
            "kind = \"ugv\"\nmodel = { x = \"ugv-z\" }\nstart_m = [-1.0, 0.0]",
        ),
        &["ugv-z"],
    );
}

#[test]
fn unstable_scenario_is_refused_unless_forced() {
    // K_c = −200 on the UAV's x loop lies outside its stable interval.
    let text = GOOD.replace(
        "offset_m = [-1.0, 0.0]",
        "offset_m = [-1.0, 0.0]\nk_c = [-200.0, -0.7]",
    );
    let dir = TempDir::new("unstable");
    let path = dir.join("unstable.toml");
    std::fs::write(&path, text).unwrap();
    let check = util::formica_run(&["check", path.to_str().unwrap()], Duration::from_secs(60));
    assert_eq!(check.status.code(), Some(3), "{}", util::stderr(&check));
    let out = dir.join("run");
    let o = util::formica_run(
        &[
            "run",
            path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(o.status.code(), Some(3), "{}", util::stderr(&o));
    assert!(util::stderr(&o).contains("--force"), "{}", util::stderr(&o));
    assert!(!out.exists());
}

const OBSTACLE: &str = "\n[[obstacles]]\nbox = { center_m = [3.0, 0.0], size_m = [0.36, 0.36] }\n";

#[test]
fn unknown_field_of_view() {
    check_bad(
        &format!("{GOOD}\n[sensing]\nfov = \"cone\"\n{OBSTACLE}"),
        &["sensing.fov", "cone"],
    );
}

#[test]
fn obstacle_with_two_shapes() {
    check_bad(
        &format!(
            "{GOOD}\n[[obstacles]]\nbox = {{ center_m = [3.0, 0.0], size_m = [0.36, 0.36] }}\ncircle = {{ center_m = [3.0, 1.0], radius_m = 0.2 }}\n"
        ),
        &["obstacles[0]", "exactly one"],
    );
}

#[test]
fn self_intersecting_polygon() {
    check_bad(
        &format!(
            "{GOOD}{OBSTACLE}\n[[obstacles]]\npolygon_m = [[3.0, 3.0], [4.0, 4.0], [4.0, 3.0], [3.0, 4.0]]\n"
        ),
        &["obstacles[1]", "simple polygon"],
    );
}

#[test]
fn box_with_no_size() {
    check_bad(
        &format!(
            "{GOOD}\n[[obstacles]]\nbox = {{ center_m = [3.0, 0.0], size_m = [0.0, 0.36] }}\n"
        ),
        &["obstacles[0].box.size_m"],
    );
}

#[test]
fn start_inside_an_obstacle() {
    check_bad(
        &format!("{GOOD}\n[[obstacles]]\ncircle = {{ center_m = [-1.0, 0.1], radius_m = 0.2 }}\n"),
        &["agents[1].start_m", "inside obstacles[0]"],
    );
}

#[test]
fn waypoint_too_close_to_an_obstacle() {
    // The master's circle (0.16 m) reaches 0.03 m from the box: inside the
    // 0.05 m margin.
    check_bad(
        &format!(
            "{GOOD}\n[[obstacles]]\nbox = {{ center_m = [1.0, 0.39], size_m = [0.4, 0.4] }}\n"
        ),
        &["path.waypoints_m[0]", "sensing.margin_m"],
    );
}

#[test]
fn goal_inside_an_obstacle() {
    let text = GOOD.replace(
        "[path]\nwaypoints_m = [[1.0, 0.0]]",
        "[goal]\nposition_m = [4.0, 0.0]",
    );
    check_bad(
        &format!("{text}\n[[obstacles]]\ncircle = {{ center_m = [4.0, 0.0], radius_m = 0.3 }}\n"),
        &["goal.position_m"],
    );
}

/// `check` and `run` share one validation path: what `run` refuses as bad
/// input, `check` refuses too.
#[test]
fn check_refuses_what_run_refuses() {
    let dir = TempDir::new("check-bad");
    for (k, extra) in [
        "\n[[obstacles]]\npolygon_m = [[3.0, 3.0], [4.0, 4.0], [4.0, 3.0], [3.0, 4.0]]\n",
        "\n[[obstacles]]\ncircle = { center_m = [0.0, 0.0], radius_m = 0.2 }\n",
    ]
    .iter()
    .enumerate()
    {
        let path = dir.join(&format!("bad{k}.toml"));
        std::fs::write(&path, format!("{GOOD}{extra}")).unwrap();
        let o = util::formica_run(&["check", path.to_str().unwrap()], Duration::from_secs(60));
        assert_eq!(o.status.code(), Some(2), "{}", util::stderr(&o));
        let err = util::stderr(&o);
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(err.contains("obstacles[0]"), "{err}");
    }
}

/// A run that flies to its end without finishing its task exits 4 and says
/// why; cut short on purpose by `--duration`, its route is not judged.
#[test]
fn a_run_that_does_not_finish_its_task_exits_4() {
    let dir = TempDir::new("task");
    let path = dir.join("short.toml");
    std::fs::write(&path, GOOD.replace("duration_s = 10.0", "duration_s = 1.0")).unwrap();
    let out = dir.join("run");
    let args = |out: &std::path::Path| {
        vec![
            "run".to_string(),
            path.to_str().unwrap().to_string(),
            "--in-process".into(),
            "--out".into(),
            out.to_str().unwrap().to_string(),
        ]
    };
    let a = args(&out);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = util::formica_run(&a, Duration::from_secs(60));
    assert_eq!(o.status.code(), Some(4), "{}", util::stderr(&o));
    let err = util::stderr(&o);
    assert_eq!(err.trim(), "error: task failed: laps not done", "{err}");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("task failed: laps not done"), "{stdout}");
    let m = util::metrics(&out);
    assert_eq!(m["task_failures"], serde_json::json!(["laps not done"]));
    assert_eq!(m["safety"]["contacts"], 0);

    std::fs::write(&path, GOOD).unwrap();
    let cut = dir.join("cut");
    let mut a = args(&cut);
    a.extend(["--duration".into(), "1".into()]);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let o = util::formica_run(&a, Duration::from_secs(60));
    assert!(o.status.success(), "{}", util::stderr(&o));
    let m = util::metrics(&cut);
    assert_eq!(m["cut_short"], true);
    assert_eq!(m["goal_reached"], false);
}
