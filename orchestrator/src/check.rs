//! `formica check`: certify plants and constant gains before flying them.
//!
//! For a named model or a custom transfer function and one or more gains
//! `K` of the positive-feedback loop `u = K·y`, prints the NI certificate of
//! each loop (see `plant_sim::report`): whether the plant is (S)NI, where
//! `Im P(jω)` changes sign, the DC-gain condition and whether the NI lemma
//! even applies, the true closed-loop poles and stable gain interval, the
//! reference-step figures, and with `--dt` the same for the ZOH loop.
//!
//! Exit codes: 0 every loop asked about is stable (continuous and, with
//! `--dt`, discrete); 3 at least one is not; 2 bad input (one line on
//! stderr naming the argument). clap's own usage errors also exit with 2.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::certify;
use plant_sim::models;
use plant_sim::report::{self, LoopReport};
use plant_sim::ss;
use plant_sim::tf::{Part, TfError, TransferFunction};

use formica_node::exit::{BAD_INPUT as EXIT_BAD_INPUT, UNSTABLE as EXIT_UNSTABLE};

const AFTER_HELP: &str = "\
Plants (--plant):
  ugv-x, ugv-y, uav-x, uav-y   the paper's identified models (Tables I, II)
  ugv-x-int ... uav-y-int      the same with the slowest pole moved to the
                               origin, velocity gain 1 (they hold position)
  ugv-yaw                      1/(s (0.1 s + 1)), formica's yaw assumption

Default gains (no --gain): the paper's constant NI gains as printed for that
vehicle: ugv-* -0.0028 and -0.0069, uav-* -0.7, ugv-yaw -0.0056 and -0.0107.
A custom --tf plant has no default: give --gain.

Loop: positive feedback u = K y (the paper's NI form, gains negative); the
step figures are for the reference loop u = K (y - r).

Exit status: 0 every loop is stable (and with --dt its ZOH discretisation),
3 at least one is not, 2 bad input.

Example:
  formica check --plant ugv-x --gain -0.7 --dt 0.01
  formica check --tf \"-0.043 5.16 -1860.11 54489.05\" \"1 86.155 54490.53 29510.63 1481.6\" --gain -0.7 --json";

/// Arguments of `formica check`.
#[derive(Debug, Clone, clap::Args)]
#[command(after_help = AFTER_HELP)]
pub struct CheckArgs {
    /// Scenario file to certify (every plant and loop in it).
    pub scenario: Option<PathBuf>,

    /// A custom plant N(s)/D(s): two quoted coefficient lists, highest power
    /// first, separated by spaces or commas (e.g. "1 2" "1 3 2").
    #[arg(
        long,
        num_args = 2,
        value_names = ["NUM", "DEN"],
        allow_hyphen_values = true,
        conflicts_with = "plant"
    )]
    pub tf: Option<Vec<String>>,

    /// A named plant model (see below).
    #[arg(long, value_name = "NAME")]
    pub plant: Option<String>,

    /// Constant gain K of the loop u = K y; repeat for several loops.
    #[arg(long = "gain", value_name = "K", allow_hyphen_values = true)]
    pub gains: Vec<String>,

    /// Also check the loop discretised by zero-order hold at this step, s.
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub dt: Option<String>,

    /// Print JSON: one object per loop (an array with several --gain).
    #[arg(long)]
    pub json: bool,
}

/// Bad input: which argument, and what is wrong with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{arg}: {message}")]
pub struct InputError {
    /// The argument as the user wrote it (`--tf NUM`, `--gain`, …).
    pub arg: &'static str,
    /// What is wrong, with the bad value and a hint; one line.
    pub message: String,
}

impl InputError {
    fn new(arg: &'static str, message: impl Into<String>) -> Self {
        InputError {
            arg,
            message: message.into(),
        }
    }
}

/// What to check: one plant, its gains, an optional time step.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Model name or `"custom"`.
    pub name: String,
    /// The plant.
    pub tf: TransferFunction,
    /// Gains in the order given.
    pub gains: Vec<f64>,
    /// ZOH time step.
    pub dt: Option<f64>,
}

/// Validates the arguments into a [`Plan`]; scenario files are not handled
/// here.
pub fn plan(args: &CheckArgs) -> Result<Plan, InputError> {
    let (name, tf, defaults): (String, TransferFunction, &[f64]) = match (&args.tf, &args.plant) {
        (Some(tf), _) => {
            let [num, den] = tf.as_slice() else {
                return Err(InputError::new("--tf", "needs two values: NUM DEN"));
            };
            let tf = TransferFunction::parse(num, den).map_err(tf_error)?;
            // P ≡ 0 is NI by definition, so it passed as "NI yes": no
            // user means that plant.
            if tf.num().is_zero() {
                return Err(InputError::new(
                    "--tf NUM",
                    "every coefficient is 0: P(s) = 0 is no plant (it would pass every NI test vacuously)",
                ));
            }
            ("custom".to_string(), tf, &[])
        }
        (None, Some(name)) => {
            let tf = models::named(name).map_err(|e| InputError::new("--plant", e.to_string()))?;
            let defaults = models::info(name).map_or(&[][..], |m| m.paper_gains);
            (name.clone(), tf, defaults)
        }
        (None, None) => {
            return Err(InputError::new(
                "formica check",
                "nothing to check: give --plant NAME, --tf NUM DEN or a scenario file (see formica check --help)",
            ));
        }
    };
    let gains = if args.gains.is_empty() {
        if defaults.is_empty() {
            return Err(InputError::new(
                "--gain",
                "required with --tf (a custom plant has no default gain), e.g. --gain -0.7",
            ));
        }
        defaults.to_vec()
    } else {
        args.gains
            .iter()
            .map(|g| parse_gain(g))
            .collect::<Result<_, _>>()?
    };
    let dt = args.dt.as_deref().map(parse_dt).transpose()?;
    Ok(Plan {
        name,
        tf,
        gains,
        dt,
    })
}

fn tf_error(e: TfError) -> InputError {
    let arg = match e.part() {
        Part::Numerator => "--tf NUM",
        Part::Denominator => "--tf DEN",
    };
    InputError::new(arg, e.to_string())
}

fn parse_number(arg: &'static str, text: &str, example: &str) -> Result<f64, InputError> {
    let value: f64 = text.trim().parse().map_err(|_| {
        InputError::new(
            arg,
            format!("'{text}' is not a number (e.g. {arg} {example})"),
        )
    })?;
    if !value.is_finite() {
        return Err(InputError::new(
            arg,
            format!("'{text}' is not finite (e.g. {arg} {example})"),
        ));
    }
    Ok(value)
}

fn parse_gain(text: &str) -> Result<f64, InputError> {
    parse_number("--gain", text, "-0.7")
}

fn parse_dt(text: &str) -> Result<f64, InputError> {
    let dt = parse_number("--dt", text, "0.01")?;
    ss::check_dt(dt).map_err(|e| InputError::new("--dt", e.to_string()))
}

/// The reports of every loop in a plan, in the order of its gains.
pub fn reports(plan: &Plan) -> Vec<LoopReport> {
    plan.gains
        .iter()
        .map(|&k| report::loop_report(&plan.name, &plan.tf, k, plan.dt))
        .collect()
}

/// Runs `formica check` and returns its exit code.
pub fn run(args: &CheckArgs) -> ExitCode {
    if let Some(path) = &args.scenario {
        if args.tf.is_some() || args.plant.is_some() || !args.gains.is_empty() || args.dt.is_some()
        {
            eprintln!(
                "error: a scenario is checked with its own models, gains and dt: drop --tf/--plant/--gain/--dt"
            );
            return ExitCode::from(EXIT_BAD_INPUT);
        }
        return check_scenario(path, args.json);
    }
    let plan = match plan(args) {
        Ok(plan) => plan,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    let reports = reports(&plan);
    if args.json {
        let json = if let [one] = reports.as_slice() {
            serde_json::to_string_pretty(one)
        } else {
            serde_json::to_string_pretty(&reports)
        };
        match json {
            Ok(text) => println!("{text}"),
            Err(e) => {
                eprintln!("error: cannot write the report as JSON: {e}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        let texts: Vec<String> = reports.iter().map(report::render_text).collect();
        print!("{}", texts.join("\n"));
    }
    if reports.iter().all(LoopReport::loop_stable) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(EXIT_UNSTABLE)
    }
}

/// `formica check SCENARIO`: print the certificate; exit 0 stable, 3 not, 2 bad file.
fn check_scenario(path: &std::path::Path, json: bool) -> std::process::ExitCode {
    use std::process::ExitCode;
    let s = match crate::validate::load(path) {
        Ok(s) => s,
        Err(e) => return formica_node::exit::report(&e),
    };
    let v = certify::certify(&s);
    let g = s.graph_matrices();
    if json {
        let out = serde_json::json!({
            "scenario": s.name,
            "stable": v.stable,
            "summary": v.summary,
            "loops": v.loops,
            "network": {
                "states": v.network_states,
                "spectral_radius": v.network_spectral_radius,
                "dt": s.dt_s,
                "method": "zoh",
            },
            "graph": {
                "edges": g.edges,
                "incidence": g.incidence,
                "consensus": g.consensus,
                "reference": g.reference,
            },
        });
        println!("{}", serde_json::to_string_pretty(&out).expect("serialise"));
    } else {
        println!(
            "scenario {} ({} agents, dt {} s, ZOH)",
            s.name,
            s.n_agents(),
            s.dt_s
        );
        println!("graph: edges (leader, follower) {:?}", g.edges);
        let show = |name: &str, m: &Vec<Vec<i8>>| {
            println!("  {name}:");
            for row in m {
                println!("    {row:?}");
            }
        };
        if s.n_agents() <= 16 {
            show("Q_i (incidence)", &g.incidence);
            show("Q_c (consensus)", &g.consensus);
            println!("  Q_r (reference): {:?}", g.reference);
        }
        println!(
            "{:<6} {:<4} {:<10} {:>8} {:>12} {:>22} {:>10}  NI",
            "agent", "axis", "model", "K", "continuous", "stable K interval", "rho(dt)"
        );
        let show_n = s.n_agents().min(12);
        for l in v.loops.iter().filter(|l| l.agent < show_n) {
            println!(
                "{:<6} {:<4} {:<10} {:>8} {:>12} {:>22} {:>10}  {}",
                l.agent,
                l.axis,
                l.model,
                l.report.gain,
                if l.continuous_stable() {
                    "stable"
                } else {
                    "UNSTABLE"
                },
                certify::interval_text(l.stable_gain_interval()),
                l.discrete_spectral_radius()
                    .map_or("-".into(), |r| format!("{r:.6}")),
                certify::ni_class(l),
            );
        }
        if s.n_agents() > show_n {
            println!("  … {} more agents", s.n_agents() - show_n);
        }
        match v.network_spectral_radius {
            Some(r) => println!(
                "network: {} states, discrete closed-loop spectral radius {r:.6} ({})",
                v.network_states,
                if r < 1.0 { "stable" } else { "UNSTABLE" }
            ),
            None => println!(
                "network: {} states; the tree makes it block-triangular, so its spectrum is the union of the loops above",
                v.network_states
            ),
        }
        println!(
            "verdict: {}",
            if v.stable {
                "stable — every loop and the network"
            } else {
                &v.summary
            }
        );
    }
    ExitCode::from(if v.stable {
        0
    } else {
        formica_node::exit::UNSTABLE
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        check: CheckArgs,
    }

    fn args(argv: &[&str]) -> CheckArgs {
        Cli::try_parse_from(std::iter::once("check").chain(argv.iter().copied()))
            .unwrap()
            .check
    }

    #[test]
    fn hyphen_values_parse() {
        let a = args(&[
            "--tf",
            "-0.043 5.16",
            "1 2 3",
            "--gain",
            "-0.7",
            "--gain",
            "-inf",
            "--dt",
            "-1",
        ]);
        assert_eq!(
            a.tf.as_deref(),
            Some(&["-0.043 5.16".to_string(), "1 2 3".to_string()][..])
        );
        assert_eq!(a.gains, ["-0.7", "-inf"]);
        assert_eq!(a.dt.as_deref(), Some("-1"));
    }

    #[test]
    fn errors_name_the_argument() {
        let cases: &[(&[&str], &str)] = &[
            (&["--tf", "1 x", "1 2", "--gain", "-1"], "--tf NUM:"),
            (&["--tf", "1", "1 nan", "--gain", "-1"], "--tf DEN:"),
            (&["--tf", "1", "", "--gain", "-1"], "--tf DEN:"),
            (&["--tf", "1", "0 1 2", "--gain", "-1"], "--tf DEN:"),
            (&["--tf", "1 2 3", "1 2", "--gain", "-1"], "--tf NUM:"),
            (&["--tf", "1", "1 2"], "--gain:"),
            (&["--plant", "ugv-z"], "--plant:"),
            (&["--plant", "ugv-x", "--dt", "0"], "--dt:"),
            (&["--plant", "ugv-x", "--dt", "inf"], "--dt:"),
            (&["--plant", "ugv-x", "--gain", "NaN"], "--gain:"),
            (&["--plant", "ugv-x", "--gain", "abc"], "--gain:"),
            (&["--tf", "0 0", "1 2 1", "--gain", "-1"], "--tf NUM:"),
            (
                &["--tf", "1e308", "1 1e308 1e308", "--gain", "-1"],
                "--tf NUM:",
            ),
        ];
        for (argv, want) in cases {
            let e = plan(&args(argv)).unwrap_err().to_string();
            assert!(e.starts_with(want), "{argv:?}: {e}");
            assert!(!e.contains('\n'), "{argv:?}: {e}");
        }
    }

    #[test]
    fn named_models_default_to_the_paper_gains() {
        let p = plan(&args(&["--plant", "uav-x"])).unwrap();
        assert_eq!(p.gains, [-0.7]);
        let p = plan(&args(&[
            "--plant", "ugv-y", "--gain", "-1", "--gain", "0.5", "--dt", "0.01",
        ]))
        .unwrap();
        assert_eq!(p.gains, [-1.0, 0.5]);
        assert_eq!(p.dt, Some(0.01));
    }

    #[test]
    fn help_lists_every_model() {
        for name in models::MODEL_NAMES {
            let base = name.trim_end_matches("-int");
            assert!(AFTER_HELP.contains(base), "{name}");
        }
    }
}
