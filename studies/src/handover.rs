//! The search → insertion hand-over ("with the search skill already in place"): a trained
//! search network runs greedily, and where it succeeds, scripted insertions (push only,
//! `ComplyWithMoment`, uniformly random actions) continue from where it left the peg, without
//! a reset. Separates "the insertion policy fails" from "the search hands over a peg no
//! insertion can finish". From the simulator's placement in the mouth, the same compliance
//! is the reference.

use std::path::PathBuf;

use anyhow::Result;
use protocol::rng::SplitMix64;
use protocol::{PegPreset, Robot, Scenario};
use sim_robot::SimRobot;
use skills::baseline::ComplyWithMoment;
use skills::network::{GreedyPolicy, QNetwork};
use skills::{
    EpisodeOutcome, EpisodeRecord, Policy, SkillSpec, continue_episode, observe, run_episode,
};

use crate::common::{CellArgs, Push, RandomActions, load_search, mm};

#[derive(clap::Args)]
pub struct Args {
    /// The search network (.safetensors).
    search: PathBuf,
    /// Episodes per case (flat S1 at 0°, tilted S2 at 1.6°).
    #[arg(long, default_value_t = 32)]
    episodes: u64,
    /// Random-action insertions tried from each hand-over.
    #[arg(long, default_value_t = 3)]
    random_tries: u64,
    #[command(flatten)]
    cell: CellArgs,
}

/// Counts of one case.
#[derive(Default)]
struct Tally {
    found: usize,
    push: usize,
    comply: usize,
    random: usize,
    random_tries: usize,
    placed: usize,
}

struct Setup {
    robot: SimRobot,
    search: SkillSpec,
    insertion: SkillSpec,
    net: QNetwork,
}

impl Setup {
    /// The greedy search from `sc`, run afresh (the cell is seeded by the scenario, so every
    /// run hands over the same peg); its record where it succeeded.
    fn handover(&mut self, sc: &Scenario) -> Result<Option<EpisodeRecord>> {
        let mut g = GreedyPolicy::new(self.net.clone());
        let rec = run_episode(&mut self.robot, &self.search, &mut g, sc)?;
        Ok((rec.outcome == EpisodeOutcome::Success).then_some(rec))
    }

    /// Whether `policy` inserts from the search's hand-over at `sc`.
    fn inserts_after(&mut self, sc: &Scenario, policy: &mut dyn Policy) -> Result<bool> {
        let Some(found) = self.handover(sc)? else {
            return Ok(false);
        };
        let ins = continue_episode(&mut self.robot, &self.insertion, policy, &found)?;
        Ok(ins.outcome == EpisodeOutcome::Success)
    }

    /// The search step by step, for the deepest penetration on its way; prints where it left
    /// the peg.
    fn trace_search(&mut self, name: &str, e: u64, sc: &Scenario) -> Result<()> {
        let r = &mut self.robot;
        r.reset(sc)?;
        let s0 = r.poll()?;
        let z0 = r.true_state().tip_in_plate.z;
        let last = s0
            .last()
            .copied()
            .ok_or_else(|| anyhow::anyhow!("no sample"))?;
        let mut ep = skills::Episode::new(self.search.clone(), &last);
        let mut o = observe(&self.search, &s0).ok_or_else(|| anyhow::anyhow!("no state"))?;
        let mut g = GreedyPolicy::new(self.net.clone());
        g.begin_episode();
        let (mut deepest, mut outcome) = (0.0f64, None);
        for _ in 0..self.search.k_max {
            r.send(&self.search.command(g.act(&o))?)?;
            let s = r.poll()?;
            o = observe(&self.search, &s).ok_or_else(|| anyhow::anyhow!("no state"))?;
            deepest = deepest.max(r.true_state().max_penetration);
            outcome = ep.step(&s).outcome;
            if outcome.is_some() {
                break;
            }
        }
        let t = r.true_state();
        println!(
            "{name} e {e}: search {outcome:?}, deepest penetration {:.2} µm, tip fell {:.3} mm, ends at {} mm (plate frame)",
            deepest * 1e6,
            (z0 - t.tip_in_plate.z) * 1e3,
            mm(&t.tip_in_plate),
        );
        Ok(())
    }
}

pub fn run(args: Args) -> Result<()> {
    let sim = args.cell.sim();
    let params = args.cell.skill_params();
    let mut setup = Setup {
        robot: SimRobot::new(sim)?,
        search: SkillSpec {
            moment_reference_m: params.moment_reference_m,
            search_drop_m: params.search_drop_m,
            ..SkillSpec::search(1e-3)
        },
        insertion: SkillSpec::insertion(),
        net: load_search(&args.search)?,
    };
    let mut rng = SplitMix64::new(7, 1);
    for (name, peg, tilt_deg) in [
        ("flat", PegPreset::S1, 0.0f64),
        ("tilted", PegPreset::S2, 1.6),
    ] {
        let mut n = Tally::default();
        for e in 0..args.episodes {
            let axis = rng.uniform() * std::f64::consts::TAU;
            let sc = Scenario::search(peg, 1e-3, (e % 16) as u8, 3000 + e)
                .with_tilt(tilt_deg.to_radians(), axis);
            setup.trace_search(name, e, &sc)?;
            if setup.handover(&sc)?.is_none() {
                continue;
            }
            n.found += 1;
            n.push += setup.inserts_after(&sc, &mut Push)? as usize;
            let comply = setup.inserts_after(&sc, &mut ComplyWithMoment { threshold: 0.2 })?;
            n.comply += comply as usize;
            for t in 0..args.random_tries {
                let mut random = RandomActions(SplitMix64::new(e, t), 5);
                n.random += setup.inserts_after(&sc, &mut random)? as usize;
                n.random_tries += 1;
            }
            let placed = Scenario::insertion(peg, tilt_deg.to_radians(), axis, 3000 + e);
            let mut policy = ComplyWithMoment { threshold: 0.2 };
            let ins = run_episode(&mut setup.robot, &setup.insertion, &mut policy, &placed)?;
            n.placed += (ins.outcome == EpisodeOutcome::Success) as usize;
        }
        println!(
            "{name}: search found {}/{}; from its hand-over push inserts {}, comply {}, random actions {} of {} tries; from the simulator's placement comply {}",
            n.found, args.episodes, n.push, n.comply, n.random, n.random_tries, n.placed
        );
    }
    Ok(())
}
