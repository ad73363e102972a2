//! `formica bench --safety N`: the property test's long mode. Flies N
//! scenarios of [`crate::generate`] in memory and reports how many were
//! clean (no contact, no overlap, goal reached), the failures by class,
//! shape and camera, and the distribution of each flight's minimum
//! clearance and separation.

use std::collections::BTreeMap;

use anyhow::Result;
use serde::Serialize;

use crate::generate::{Flown, Shape};

#[derive(Debug, Serialize)]
struct Distribution {
    min: f64,
    p1: f64,
    p10: f64,
    median: f64,
}

impl Distribution {
    /// Nearest-rank percentiles; `None` for no values.
    fn of(mut v: Vec<f64>) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((p / 100.0 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Self {
            min: v[0],
            p1: at(1.0),
            p10: at(10.0),
            median: at(50.0),
        })
    }
}

#[derive(Debug, Default, Serialize)]
struct Class {
    flown: u64,
    clean: u64,
}

#[derive(Debug, Serialize)]
struct Report {
    scenarios: u64,
    first_seed: u64,
    /// Draws the loader refused (regenerated).
    rejected_draws: u32,
    clean: u64,
    /// Scenarios with at least one tick of each failure.
    contact: u64,
    overlap: u64,
    goal_not_reached: u64,
    by_shape: BTreeMap<&'static str, Class>,
    by_camera: BTreeMap<&'static str, Class>,
    moving_obstacle: Class,
    min_clearance_m: Option<Distribution>,
    min_separation_m: Option<Distribution>,
    /// Seeds that were not clean, with what went wrong.
    failed: Vec<String>,
}

pub fn run(first_seed: u64, n: u64, json: bool) -> Result<()> {
    if n == 0 {
        return Err(formica_node::exit::bad_input(
            "--safety: give a number of scenarios ≥ 1",
        ));
    }
    let end = first_seed
        .checked_add(n)
        .ok_or_else(|| formica_node::exit::bad_input("--seed: too large for --safety"))?;
    if !json {
        eprintln!(
            "formica bench: flying {n} generated scenarios in memory (seeds {first_seed}..{end})"
        );
    }
    let (flown, rejected) = crate::generate::fly_suite(first_seed..end)?;
    let report = summarise(&flown, first_seed, rejected);
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("serialises")
        );
    } else {
        print(&report);
    }
    Ok(())
}

fn summarise(flown: &[Flown], first_seed: u64, rejected: u32) -> Report {
    let count = |what: &str| {
        flown
            .iter()
            .filter(|f| f.failures().contains(&what))
            .count() as u64
    };
    let mut by_shape: BTreeMap<&'static str, Class> = Shape::ALL
        .iter()
        .map(|s| (s.name(), Class::default()))
        .collect();
    let mut by_camera: BTreeMap<&'static str, Class> = BTreeMap::new();
    let mut moving_obstacle = Class::default();
    for f in flown {
        let clean = u64::from(f.tally.clean());
        let add = |c: &mut Class| {
            c.flown += 1;
            c.clean += clean;
        };
        add(by_shape.entry(f.shape.name()).or_default());
        add(by_camera
            .entry(if f.sector { "sector" } else { "disc" })
            .or_default());
        if f.moving {
            add(&mut moving_obstacle);
        }
    }
    Report {
        scenarios: flown.len() as u64,
        first_seed,
        rejected_draws: rejected,
        clean: flown.iter().filter(|f| f.tally.clean()).count() as u64,
        contact: count("contact"),
        overlap: count("overlap"),
        goal_not_reached: count("goal not reached"),
        by_shape,
        by_camera,
        moving_obstacle,
        min_clearance_m: Distribution::of(
            flown
                .iter()
                .filter_map(|f| f.tally.min_clearance_m)
                .collect(),
        ),
        min_separation_m: Distribution::of(
            flown
                .iter()
                .filter_map(|f| f.tally.min_separation_m)
                .collect(),
        ),
        failed: flown
            .iter()
            .filter(|f| !f.tally.clean())
            .map(Flown::describe)
            .collect(),
    }
}

fn print(r: &Report) {
    println!(
        "safety: {} of {} generated scenarios clean (seeds {}..{}, {} draws refused by validation and redrawn)",
        r.clean,
        r.scenarios,
        r.first_seed,
        r.first_seed + r.scenarios,
        r.rejected_draws
    );
    println!(
        "  failed: {} with contact, {} with overlap, {} goal not reached",
        r.contact, r.overlap, r.goal_not_reached
    );
    let classes = |name: &str, m: &BTreeMap<&'static str, Class>| {
        let parts: Vec<String> = m
            .iter()
            .map(|(k, c)| format!("{k} {}/{}", c.clean, c.flown))
            .collect();
        println!("  clean by {name}: {}", parts.join(", "));
    };
    classes("shape", &r.by_shape);
    classes("camera", &r.by_camera);
    println!(
        "  clean with a moving obstacle: {}/{}",
        r.moving_obstacle.clean, r.moving_obstacle.flown
    );
    for (what, d) in [
        ("clearance", &r.min_clearance_m),
        ("separation", &r.min_separation_m),
    ] {
        if let Some(d) = d {
            println!(
                "  min {what} (m): min {:.3}, p1 {:.3}, p10 {:.3}, median {:.3}",
                d.min, d.p1, d.p10, d.median
            );
        }
    }
    const LISTED: usize = 20;
    for f in r.failed.iter().take(LISTED) {
        println!("  {f}");
    }
    if r.failed.len() > LISTED {
        println!(
            "  … and {} more (--json lists all)",
            r.failed.len() - LISTED
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let d = Distribution::of((1..=200).map(f64::from).collect()).unwrap();
        assert_eq!((d.min, d.p1, d.p10, d.median), (1.0, 2.0, 20.0, 100.0));
        assert!(Distribution::of(Vec::new()).is_none());
    }
}
