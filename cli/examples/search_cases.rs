//! What a trained search network does on the tilted plate (S2, 1.6°, Table II's paper-B), by
//! the kind of start and the kind of success, over the scenarios `tenon train` evaluates on.
//!
//! A vertical peg pressed on the tilted plate rests one of two ways. With the hole downhill of
//! the peg's axis, its uphill rim stands on the plate: the moment is the tilt's (|M| ≈ 1.7 in
//! state units) and says where uphill is, not where the hole is. With the hole uphill (the
//! rim over the mouth), the peg straddles the mouth edge, already about 0.2–0.45 mm lower, and
//! only a real entry falls Δzs further. A straddling start and its mirror image in the line
//! through the peg's axis perpendicular to the offset (the hole on the other side) read nearly
//! the same force and moment (F lies nearly along the mirror line, M, a pseudovector, nearly
//! along the offset; `skills` example `mirror_starts`), so its first observation hardly says
//! on which side the hole is.
//! A success is an *entry* when the tip ends more than 0.3 mm below the mouth, otherwise a
//! *straddle*: the peg fell Δzs by sliding half over the mouth, where no insertion can finish
//! (`skills` example `handover_study`).
//!
//! `cargo run --release -p tenon --example search_cases -- SEARCH.safetensors [draws] [stage]`
//! (stage: search-1mm by default, or paper-B_search-1mm); `TRACE=1` prints every episode.
use std::collections::BTreeMap;

use actor::curriculum::{SkillParams, stage};
use anyhow::Context;
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use protocol::{Robot, Skill};
use sim_robot::{SimConfig, SimRobot};
use skills::network::{GreedyPolicy, QNetwork};
use skills::{EpisodeOutcome, run_episode};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let path = a
        .get(1)
        .context("usage: search_cases SEARCH.safetensors [draws] [stage]")?;
    let draws: usize = a.get(2).map_or(Ok(200), |v| v.parse())?;
    let stage_name = a.get(3).map_or("search-1mm", |v| v.as_str());
    let trace = std::env::var("TRACE").is_ok();
    let net =
        QNetwork::from_safetensors(NetworkShape::paper(Skill::Search), &std::fs::read(path)?)?;
    // tenon train's cell and skill parameters.
    let sim = SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        ..SimConfig::default()
    };
    let params = SkillParams {
        moment_reference_m: sim.sensor_height_mm * 1e-3,
        ..SkillParams::default()
    };
    let st = stage(stage_name, &params).context("unknown stage")?;
    let mut r = SimRobot::new(sim)?;
    // The periodic evaluations' draws (search_study's stream).
    let mut rng = SplitMix64::new(999, 1);
    let mut table: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    let mut steps: BTreeMap<(&str, &str), usize> = BTreeMap::new();
    for i in 0..draws {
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
        let mut g = GreedyPolicy::new(net.clone());
        let rec = run_episode(&mut r, &st.spec, &mut g, &sc)?;
        let t = r.true_state();
        let outcome = match rec.outcome {
            EpisodeOutcome::Success if t.tip_in_plate.z < -0.3e-3 => "entry",
            EpisodeOutcome::Success => "straddle success",
            EpisodeOutcome::Timeout => "timeout",
            _ => "left the boundary",
        };
        *table.entry((start, outcome)).or_default() += 1;
        *steps.entry((start, outcome)).or_default() += rec.steps.len();
        if trace {
            println!(
                "{i:3} axis {:4.2} rad  start: tip [{:+.3} {:+.3} {:+.3}] mm, F [{:+.3} {:+.3}] M [{:+.2} {:+.2}] ({start})  {outcome} in {} steps, tip ends [{:+.3} {:+.3} {:+.3}] mm",
                d.tilt_axis_rad,
                t0.tip_in_plate.x * 1e3,
                t0.tip_in_plate.y * 1e3,
                t0.tip_in_plate.z * 1e3,
                o0[0],
                o0[1],
                o0[3],
                o0[4],
                rec.steps.len(),
                t.tip_in_plate.x * 1e3,
                t.tip_in_plate.y * 1e3,
                t.tip_in_plate.z * 1e3,
            );
        }
    }
    for start in ["rim on the plate", "straddling"] {
        let n: usize = table
            .iter()
            .filter(|((s, _), _)| *s == start)
            .map(|(_, c)| c)
            .sum();
        let line: Vec<String> = table
            .iter()
            .filter(|((s, _), _)| *s == start)
            .map(|(&(s, o), c)| {
                format!(
                    "{o} {c} (mean {:.0} steps)",
                    steps[&(s, o)] as f64 / *c as f64
                )
            })
            .collect();
        println!("{start}: {n} starts: {}", line.join(", "));
    }
    Ok(())
}
