//! `formica report DIR`: a run directory becomes one self-contained HTML page.

use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(120);

#[test]
fn a_run_directory_gets_a_report() {
    let dir = TempDir::new("report");
    let out = dir.path().display().to_string();
    let o = util::formica_run(
        &[
            "run",
            "scenarios/paper-test1.toml",
            "--duration",
            "10",
            "--out",
            &out,
            "-q",
        ],
        WATCHDOG,
    );
    assert!(
        o.status.success(),
        "formica run failed: {}",
        util::stderr(&o)
    );

    let o = util::formica_run(&["report", &out], WATCHDOG);
    assert_eq!(o.status.code(), Some(0), "stderr: {}", util::stderr(&o));
    let path = dir.join("report.html");
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        path.display().to_string(),
        "report prints its path"
    );
    let html = std::fs::read_to_string(&path).expect("report.html");
    assert!(
        html.contains(r#"<p class="summary pass">PASS"#)
            || html.contains(r#"<p class="summary fail">FAIL"#),
        "no summary line"
    );
    // Ten seconds is not a lap of the rectangle: the route is unfinished.
    assert!(html.contains("lap not reached within 10.0 s"));
    assert!(html.contains(r#"class="trajectory""#), "no trajectory plot");
    for section in ["formation-error", "separation", "yaw", "latency", "nyquist"] {
        assert!(
            html.contains(&format!("<h2 id=\"{section}\">")),
            "no {section}"
        );
    }
    assert!(!html.contains("<script"));
}

#[test]
fn a_missing_directory_is_bad_input() {
    let o = util::formica_run(&["report", "/nonexistent"], WATCHDOG);
    assert_eq!(o.status.code(), Some(2));
    let err = util::stderr(&o);
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(err.contains("/nonexistent"), "names the directory: {err}");
}
