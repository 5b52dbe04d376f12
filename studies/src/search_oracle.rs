//! The tilted search's ceiling: a policy that sees the true tip offset (no real robot has it)
//! takes, of the four search actions, the one along the larger offset component toward the
//! axis. What no policy of F/T and pose alone can beat.

use anyhow::{Context, Result};
use protocol::{Robot, Scenario};
use sim_robot::SimRobot;
use skills::{Episode, EpisodeOutcome, SkillSpec, observe};

use crate::common::{CellArgs, mm};

#[derive(clap::Args)]
pub struct Args {
    /// Plate tilt, degrees (S2 when above 0, S1 at 0).
    #[arg(long, default_value_t = 1.6)]
    tilt_deg: f64,
    #[arg(long, default_value_t = 48)]
    episodes: u64,
    /// Print every step.
    #[arg(long)]
    trace: bool,
    /// Calibrate the peg's orientation to the plate first (`skills::calibration`), the state's
    /// moment then about the tip as the calibration reads it.
    #[arg(long)]
    calibrate: bool,
    /// Print only each start's state (offset directions at tilt axis 0) and run nothing.
    #[arg(long)]
    starts: bool,
    #[command(flatten)]
    cell: CellArgs,
}

/// The search action along the larger offset component, toward the axis (actions 0/1: ±x,
/// 2/3: ±y, as `SkillSpec::search`'s table).
fn toward_axis(x: f64, y: f64) -> usize {
    if x.abs() >= y.abs() {
        (x > 0.0) as usize
    } else {
        2 + (y > 0.0) as usize
    }
}

pub fn run(args: Args) -> Result<()> {
    let peg = crate::common::peg_for_tilt(args.tilt_deg);
    let mut r = SimRobot::new(args.cell.sim())?;
    let spec = SkillSpec {
        search_drop_m: args.cell.drop_mm * 1e-3,
        moment_reference_m: if args.calibrate {
            args.cell.sim().sensor_height_mm * 1e-3
        } else {
            0.0
        },
        ..SkillSpec::search(1e-3)
    };
    let (mut ok, mut steps) = (0, 0);
    for e in 0..args.episodes {
        let axis = if args.starts { 0.0 } else { e as f64 * 0.7 };
        let sc = Scenario::search(peg, 1e-3, (e % 16) as u8, 1000 + e)
            .with_tilt(args.tilt_deg.to_radians(), axis);
        let sc = if args.calibrate {
            let c = skills::calibration::calibrate(&mut r, &spec, &sc)?;
            sc.with_peg_tilt(c.rotation_rad)
        } else {
            sc
        };
        r.reset(&sc)?;
        let s = r.poll()?;
        if args.starts {
            let o = observe(&spec, &s).context("start state")?;
            let o: Vec<f32> = o.iter().map(|v| (v * 1000.0).round() / 1000.0).collect();
            println!(
                "start dir {} tip {} mm obs {o:?}",
                e % 16,
                mm(&r.true_state().tip_in_plate)
            );
            continue;
        }
        let z0 = r.true_state().tip.z;
        let last = s.last().copied().context("no sample")?;
        let mut ep = Episode::new(spec.clone(), &last);
        let (mut outcome, mut lowest) = (None, 0.0f64);
        for k in 0..spec.k_max {
            let t = r.true_state();
            let a = toward_axis(t.tip_in_plate.x, t.tip_in_plate.y);
            r.send(&spec.command(a)?)?;
            let s = r.poll()?;
            let t = r.true_state();
            lowest = lowest.min(t.tip.z - z0);
            if args.trace {
                let o = observe(&spec, &s).context("state")?;
                let o: Vec<String> = o[..5].iter().map(|v| format!("{v:+.3}")).collect();
                println!(
                    "e {e} k {k:3} a {a} tip {} mm (plate frame), F/T state {}",
                    mm(&t.tip_in_plate),
                    o.join(" ")
                );
            }
            outcome = ep.step(&s).outcome;
            if outcome == Some(EpisodeOutcome::Success) {
                ok += 1;
                steps += k + 1;
            }
            if outcome.is_some() {
                break;
            }
        }
        println!(
            "episode {e} dir {} axis {axis:.2} {outcome:?} deepest fall {:.3} mm",
            e % 16,
            lowest * 1e3
        );
    }
    if !args.starts {
        println!(
            "tilt {}°: oracle {ok}/{} succeed, mean steps {:.1}",
            args.tilt_deg,
            args.episodes,
            steps as f64 / ok.max(1) as f64
        );
    }
    Ok(())
}
