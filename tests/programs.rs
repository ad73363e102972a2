//! A user's own plant and detector (`[programs]`): wrappers that log their
//! arguments and exec the built-in roles fly the same run, bit for bit, and
//! a killed user plant is restarted through the same program with
//! `--resume`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(300);

/// `dir/NAME.sh`: appends its arguments to `dir/NAME.log`, then becomes
/// `formica ROLE` with them.
fn wrapper(dir: &TempDir, name: &str, role: &str) -> PathBuf {
    let path = dir.join(&format!("{name}.sh"));
    let log = dir.join(&format!("{name}.log"));
    let script = format!(
        "#!/bin/sh\necho \"$@\" >> '{}'\nexec '{}' {role} \"$@\"\n",
        log.display(),
        util::formica().display()
    );
    util::executable(&path, &script);
    path
}

/// The shipped scenario `name` with `extra` TOML appended, as `dir/as_name`.
fn scenario(dir: &TempDir, name: &str, as_name: &str, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(util::root().join("scenarios").join(name)).unwrap();
    let p = dir.join(as_name);
    std::fs::write(&p, format!("{text}\n{extra}")).unwrap();
    p
}

fn run(scenario: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let (s, o) = (scenario.display().to_string(), out.display().to_string());
    let mut args = vec!["run", &s, "--out", &o, "-q"];
    args.extend_from_slice(extra);
    let r = util::formica_run(&args, WATCHDOG);
    assert!(r.status.success(), "{}", util::stderr(&r));
    util::assert_clean(out);
    util::metrics(out)
}

fn log_lines(dir: &TempDir, name: &str) -> Vec<String> {
    std::fs::read_to_string(dir.join(&format!("{name}.log")))
        .unwrap_or_default()
        .lines()
        .map(str::to_string)
        .collect()
}

#[test]
fn a_users_plant_program_flies_the_run_and_is_restarted_through_it() {
    let dir = TempDir::new("plant-program");
    wrapper(&dir, "plant", "plant");
    let plain = scenario(&dir, "paper-test1.toml", "plain.toml", "");
    let s = scenario(
        &dir,
        "paper-test1.toml",
        "user-plant.toml",
        "[programs]\nplant = [\"./plant.sh\"]\n",
    );
    // The same run through the user's program is the same run.
    let base = run(&plain, &dir.join("base"), &[]);
    let m = run(&s, &dir.join("run"), &[]);
    assert_eq!(m["trajectory_sha256"], base["trajectory_sha256"]);
    let lines = log_lines(&dir, "plant");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].starts_with("--run ") && lines[0].contains("--clock lockstep"),
        "the role's arguments follow the program's own: {lines:?}"
    );
    // Killed, it comes back through the same program, told to resume.
    let k = run(&s, &dir.join("kill"), &["--chaos", "kill plant at 30s"]);
    assert_eq!(k["faults"].as_array().unwrap().len(), 1, "{k}");
    assert_eq!(k["unrecovered"], 0, "{k}");
    assert_eq!(k["goal_reached"], true, "{k}");
    let lines = log_lines(&dir, "plant");
    assert_eq!(lines.len(), 3, "{lines:?}");
    assert!(lines[2].ends_with("--resume"), "{lines:?}");
}

#[test]
fn a_users_detector_program_sees_what_formica_sense_sees() {
    let dir = TempDir::new("sense-program");
    wrapper(&dir, "sense", "sense");
    let plain = scenario(&dir, "paper-test2-one-obstacle.toml", "plain.toml", "");
    let s = scenario(
        &dir,
        "paper-test2-one-obstacle.toml",
        "user-sense.toml",
        "[programs]\nsense = [\"./sense.sh\"]\n",
    );
    let base = run(&plain, &dir.join("base"), &[]);
    let m = run(&s, &dir.join("run"), &[]);
    assert_eq!(m["trajectory_sha256"], base["trajectory_sha256"]);
    let lines = log_lines(&dir, "sense");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].starts_with("--run ") && lines[0].contains("--out "),
        "{lines:?}"
    );
}

#[test]
fn a_program_that_is_not_there_is_refused_naming_the_field() {
    let dir = TempDir::new("no-program");
    let s = scenario(
        &dir,
        "paper-test1.toml",
        "missing.toml",
        "[programs]\nplant = [\"./missing-plant\"]\n",
    );
    let (s, o) = (
        s.display().to_string(),
        dir.join("run").display().to_string(),
    );
    let r = util::formica_run(&["run", &s, "--out", &o, "-q"], WATCHDOG);
    assert_eq!(r.status.code(), Some(2), "{}", util::stderr(&r));
    let e = util::stderr(&r);
    assert!(
        e.contains("programs.plant") && e.contains("missing-plant"),
        "{e}"
    );
    assert_eq!(e.trim().lines().count(), 1, "one line: {e}");
}
