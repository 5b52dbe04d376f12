//! What a trained search network does on the tilted plate (S2, 1.6°, Table II's paper-B), by
//! the kind of start and the kind of success, over the scenarios `search-study` evaluates on.
//!
//! A vertical peg pressed on the tilted plate rests one of two ways. With the hole downhill of
//! the peg's axis, its uphill rim stands on the plate: the moment is the tilt's (|M| ≈ 1.7 in
//! state units) and says where uphill is, not where the hole is. With the hole uphill (the
//! rim over the mouth), the peg straddles the mouth edge, already about 0.2–0.45 mm lower, and
//! only a real entry falls Δzs further; such a start and its mirror image (the hole on the
//! other side) read nearly the same force and moment (RESULTS.md R-3).
//! A success is an *entry* when the tip ends more than 0.3 mm below the mouth, otherwise a
//! *straddle*: the peg fell Δzs by sliding half over the mouth, where no insertion can finish
//! (`handover`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use actor::curriculum::stage;
use anyhow::{Context, Result};
use protocol::Robot;
use protocol::rng::SplitMix64;
use sim_robot::SimRobot;
use skills::network::GreedyPolicy;
use skills::{EpisodeOutcome, run_episode};

use crate::common::{CellArgs, load_search, mm};

#[derive(clap::Args)]
pub struct Args {
    /// The search network (.safetensors).
    search: PathBuf,
    /// Draws of the stage's scenarios to go through (the tilted ones are run).
    #[arg(long, default_value_t = 200)]
    draws: usize,
    /// The search stage whose scenarios to draw (or paper-B_search-1mm).
    #[arg(long, default_value = "search-1mm")]
    stage: String,
    /// Print every episode.
    #[arg(long)]
    trace: bool,
    #[command(flatten)]
    cell: CellArgs,
}

/// (kind of start, outcome) → (episodes, their summed steps).
type Table = BTreeMap<(&'static str, &'static str), (usize, usize)>;

pub fn run(args: Args) -> Result<()> {
    let net = load_search(&args.search)?;
    let st = stage(&args.stage, &args.cell.skill_params())
        .with_context(|| format!("no stage {}", args.stage))?;
    let mut r = SimRobot::new(args.cell.sim())?;
    // The periodic evaluations' draws (search-study's stream).
    let mut rng = SplitMix64::new(999, 1);
    let mut table = Table::new();
    for i in 0..args.draws {
        let d = st.draw(&mut rng);
        if d.plate_tilt_rad == 0.0 {
            continue;
        }
        let sc = st.scenario_of(&d);
        r.reset(&sc)?;
        let o0 = skills::observe(&st.spec, &r.poll()?).context("start state")?;
        let t0 = r.true_state();
        // The rim stands on the plate: the tilt's moment, R·Fz ≈ 0.35 N·m = 1.75 state units.
        let start = if o0[3].hypot(o0[4]) > 1.3 {
            "rim on the plate"
        } else {
            "straddling"
        };
        let rec = run_episode(&mut r, &st.spec, &mut GreedyPolicy::new(net.clone()), &sc)?;
        let t = r.true_state();
        let outcome = match rec.outcome {
            EpisodeOutcome::Success if t.tip_in_plate.z < -0.3e-3 => "entry",
            EpisodeOutcome::Success => "straddle success",
            EpisodeOutcome::Timeout => "timeout",
            _ => "left the boundary",
        };
        let cell = table.entry((start, outcome)).or_default();
        cell.0 += 1;
        cell.1 += rec.steps.len();
        if args.trace {
            println!(
                "{i:3} axis {:4.2} rad  start: tip {} mm, F [{:+.3} {:+.3}] M [{:+.2} {:+.2}] ({start})  {outcome} in {} steps, tip ends {} mm",
                d.tilt_axis_rad,
                mm(&t0.tip_in_plate),
                o0[0],
                o0[1],
                o0[3],
                o0[4],
                rec.steps.len(),
                mm(&t.tip_in_plate),
            );
        }
    }
    for start in ["rim on the plate", "straddling"] {
        let rows: Vec<_> = table.iter().filter(|((s, _), _)| *s == start).collect();
        let n: usize = rows.iter().map(|(_, (c, _))| c).sum();
        let line: Vec<String> = rows
            .iter()
            .map(|((_, o), (c, steps))| {
                format!("{o} {c} (mean {:.0} steps)", *steps as f64 / *c as f64)
            })
            .collect();
        println!("{start}: {n} starts: {}", line.join(", "));
    }
    Ok(())
}
