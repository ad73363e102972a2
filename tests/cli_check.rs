//! `formica check` from the outside: exit codes, one-line errors that name
//! the argument, and the JSON certificate.

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

/// The `formica` binary next to this test executable:
/// `target/debug/deps/tests-…` → `target/debug/formica`.
///
/// Cargo does not build a binary of another package for an integration
/// test, and it holds the build-directory lock while tests run, so a
/// nested `cargo build` here would deadlock; the binary must be built
/// first (`.ci/run` does, or `cargo build -p formica`).
fn formica() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable has a path");
    let profile_dir = exe
        .ancestors()
        .find(|dir| dir.file_name().is_some_and(|n| n == "deps"))
        .and_then(|deps| deps.parent())
        .expect("tests run from target/<profile>/deps");
    let bin = profile_dir.join(format!("formica{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.is_file(),
        "{} is missing: build it first with `cargo build -p formica`",
        bin.display()
    );
    bin
}

fn check(args: &[&str]) -> Output {
    Command::new(formica())
        .arg("check")
        .args(args)
        .output()
        .expect("formica runs")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit 2, nothing on stdout, exactly one line on stderr naming `arg`.
fn assert_bad_input(args: &[&str], arg: &str) {
    let out = check(args);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
    assert!(out.stdout.is_empty(), "{args:?}: stdout not empty");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: not one line: {err}"
    );
    assert!(err.starts_with("error: "), "{args:?}: {err}");
    assert!(err.contains(arg), "{args:?}: does not name {arg}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
}

#[test]
fn malformed_coefficients_name_num_or_den() {
    assert_bad_input(&["--tf", "1 x", "1 2", "--gain", "-1"], "--tf NUM");
    assert_bad_input(&["--tf", "1", "1 abc", "--gain", "-1"], "--tf DEN");
    assert_bad_input(&["--tf", "1,,2;", "1 2", "--gain", "-1"], "--tf NUM");
}

#[test]
fn non_finite_coefficients_are_rejected() {
    assert_bad_input(&["--tf", "1 inf", "1 2 3", "--gain", "-1"], "--tf NUM");
    assert_bad_input(&["--tf", "1", "1 NaN", "--gain", "-1"], "--tf DEN");
    assert_bad_input(&["--tf", "1", "1 1e999", "--gain", "-1"], "--tf DEN");
}

#[test]
fn empty_polynomials_are_rejected() {
    assert_bad_input(&["--tf", "", "1 2", "--gain", "-1"], "--tf NUM");
    assert_bad_input(&["--tf", "1", " , ", "--gain", "-1"], "--tf DEN");
}

#[test]
fn zero_leading_or_zero_denominators_are_rejected() {
    assert_bad_input(&["--tf", "1", "0 1 2", "--gain", "-1"], "--tf DEN");
    assert_bad_input(&["--tf", "1", "0 0", "--gain", "-1"], "--tf DEN");
    // A zero inside the denominator is fine (s^2 + 2).
    let out = check(&["--tf", "1", "1 0 2", "--gain", "-1"]);
    assert_ne!(out.status.code(), Some(2), "{}", stderr(&out));
}

#[test]
fn improper_transfer_functions_are_rejected() {
    assert_bad_input(&["--tf", "1 2 3", "1 2", "--gain", "-1"], "--tf NUM");
}

#[test]
fn unknown_models_list_the_valid_names() {
    assert_bad_input(&["--plant", "ugv-z"], "--plant");
    let err = stderr(&check(&["--plant", "ugv-z"]));
    assert!(err.contains("ugv-x") && err.contains("ugv-yaw"), "{err}");
}

#[test]
fn bad_time_steps_are_rejected() {
    for dt in ["0", "-0.01", "inf", "NaN", "abc", ""] {
        assert_bad_input(&["--plant", "ugv-x", "--gain", "-0.7", "--dt", dt], "--dt");
    }
}

#[test]
fn bad_gains_are_rejected() {
    for k in ["inf", "-inf", "NaN", "abc", "--json"] {
        assert_bad_input(&["--plant", "ugv-x", "--gain", k], "--gain");
    }
    // A custom plant has no default gain.
    assert_bad_input(&["--tf", "1", "1 1"], "--gain");
}

#[test]
fn nothing_to_check_is_bad_input() {
    let out = check(&[]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(
        stderr(&out).trim_end().lines().count(),
        1,
        "{}",
        stderr(&out)
    );
    // --tf and --plant together: clap's usage error, also exit 2.
    let out = check(&["--plant", "ugv-x", "--tf", "1", "1 1", "--gain", "-1"]);
    assert_eq!(out.status.code(), Some(2));
}

fn json(args: &[&str]) -> (Option<i32>, Value) {
    let out = check(args);
    let text = String::from_utf8(out.stdout).expect("utf-8");
    let value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    (out.status.code(), value)
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn ugv_x_at_the_paper_gain_is_stable_and_not_ni() {
    let (code, r) = json(&["--plant", "ugv-x", "--gain", "-0.7", "--json"]);
    assert_eq!(code, Some(0), "{r}");
    for key in [
        "plant",
        "gain",
        "dc_gain",
        "poles",
        "zeros",
        "stable",
        "strictly_proper",
        "ni",
        "dc_condition",
        "closed_loop",
        "discrete",
    ] {
        assert!(r.get(key).is_some(), "missing {key}: {r}");
    }
    assert_eq!(r["plant"], "ugv-x");
    assert_eq!(num(&r["gain"]), -0.7);
    assert!((num(&r["dc_gain"]) - 36.7772).abs() < 1e-4);
    assert_eq!(r["poles"].as_array().unwrap().len(), 4);
    assert_eq!(r["poles"][0].as_array().unwrap().len(), 2);
    assert_eq!(r["stable"], true);
    assert_eq!(r["strictly_proper"], true);
    assert_eq!(r["ni"]["sni"], false);
    assert_eq!(r["ni"]["ni"], false);
    let w = r["ni"]["im_zero_crossings_w"].as_array().unwrap();
    assert_eq!(w.len(), 3);
    assert!((num(&w[1]) - 181.063).abs() < 1e-3);
    assert!(r["ni"]["max_im"]["value"].is_number() && r["ni"]["max_im"]["w"].is_number());
    assert!((num(&r["dc_condition"]["value"]) + 0.7 * 54489.05 / 1481.6).abs() < 1e-9);
    assert_eq!(r["dc_condition"]["holds"], true);
    assert_eq!(r["dc_condition"]["lemma_applies"], false);
    let cl = &r["closed_loop"];
    assert_eq!(cl["stable"], true);
    assert_eq!(cl["poles"].as_array().unwrap().len(), 4);
    let interval = cl["stable_gain_interval"].as_array().unwrap();
    assert!((num(&interval[0]) + 15.1674).abs() < 1e-4, "{interval:?}");
    assert!((num(&interval[1]) - 0.0271908).abs() < 1e-7, "{interval:?}");
    assert!(num(&cl["steady_state_fraction"]) > 0.9);
    assert!(num(&cl["step"]["overshoot_pct"]) > 0.0);
    assert!(num(&cl["step"]["settling_2pct_s"]) > 0.0);
    assert!(r["discrete"].is_null());
}

#[test]
fn discrete_section_with_dt() {
    let (code, r) = json(&[
        "--plant", "ugv-x", "--gain", "-0.7", "--dt", "0.01", "--json",
    ]);
    assert_eq!(code, Some(0), "{r}");
    let d = &r["discrete"];
    assert_eq!(num(&d["dt"]), 0.01);
    assert_eq!(d["method"], "zoh");
    assert!(num(&d["spectral_radius"]) < 1.0);
    assert_eq!(d["stable"], true);
    let interval = d["stable_gain_interval"].as_array().unwrap();
    assert!(
        num(&interval[0]) > -15.1674 && num(&interval[0]) < -0.7,
        "{interval:?}"
    );
    assert!((num(&interval[1]) - 0.0271908).abs() < 1e-7, "{interval:?}");
}

#[test]
fn several_gains_give_an_array_in_order() {
    let (code, r) = json(&[
        "--plant", "uav-x", "--gain", "-0.7", "--gain", "-0.0028", "--gain", "-0.1", "--json",
    ]);
    assert_eq!(code, Some(0));
    let gains: Vec<f64> = r
        .as_array()
        .unwrap()
        .iter()
        .map(|l| num(&l["gain"]))
        .collect();
    assert_eq!(gains, [-0.7, -0.0028, -0.1]);
}

#[test]
fn custom_tf_with_leading_minus_parses() {
    let (code, r) = json(&[
        "--tf",
        "-0.043 5.16 -1860.11 54489.05",
        "1, 86.155, 54490.53, 29510.63, 1481.6",
        "--gain",
        "-0.7",
        "--json",
    ]);
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(r["plant"], "custom");
    let interval = r["closed_loop"]["stable_gain_interval"].as_array().unwrap();
    assert!((num(&interval[0]) + 15.1674).abs() < 1e-4, "{interval:?}");
}

#[test]
fn a_gain_outside_the_interval_exits_3() {
    for k in ["0.1", "-20"] {
        let out = check(&["--plant", "ugv-x", "--gain", k]);
        assert_eq!(out.status.code(), Some(3), "K = {k}: {}", stderr(&out));
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains(&format!("K = {k} is not stable")), "{text}");
    }
    // One bad loop among good ones is enough.
    let (code, r) = json(&[
        "--plant", "ugv-x", "--gain", "-0.7", "--gain", "0.1", "--json",
    ]);
    assert_eq!(code, Some(3));
    assert_eq!(r[1]["closed_loop"]["stable"], false);
    assert!(r[1]["closed_loop"]["step"]["overshoot_pct"].is_null());
}

#[test]
fn a_gain_stable_only_in_continuous_time_exits_3_with_dt() {
    // -14 is inside (-15.17, 0.027) but outside the ZOH interval at 10 ms.
    let out = check(&["--plant", "ugv-x", "--gain", "-14"]);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let (code, r) = json(&[
        "--plant", "ugv-x", "--gain", "-14", "--dt", "0.01", "--json",
    ]);
    assert_eq!(code, Some(3));
    assert_eq!(r["closed_loop"]["stable"], true);
    assert_eq!(r["discrete"]["stable"], false);
}

#[test]
fn human_output_says_what_does_not_hold() {
    let out = check(&["--plant", "ugv-x", "--gain", "-0.7", "--dt", "0.01"]);
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("ugv-x is not negative imaginary"), "{text}");
    assert!(text.contains("(the paper claims SNI)"), "{text}");
    assert!(text.contains("The DC-gain lemma does not apply"), "{text}");
    assert!(
        text.contains("K = -0.7 is stable: it lies inside (-15.167, 0.027191)."),
        "{text}"
    );
}

#[test]
fn named_models_default_to_the_paper_gains() {
    let (code, r) = json(&["--plant", "ugv-y", "--json"]);
    assert_eq!(code, Some(0), "{r}");
    let gains: Vec<f64> = r
        .as_array()
        .unwrap()
        .iter()
        .map(|l| num(&l["gain"]))
        .collect();
    assert_eq!(gains, [-0.0028, -0.0069]);
}
