//! Success rates of scripted search policies on the simulated cell: following the moment
//! (`FollowMoment`), the moment about the tip (`FollowTipMoment`), the tip's moment across
//! the slide (`FollowMomentAcrossSlide`), and random actions, 48
//! episodes each, on a cell with the given knobs.

use anyhow::Result;
use protocol::Scenario;
use protocol::rng::SplitMix64;
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::{FollowMoment, FollowMomentAcrossSlide, FollowTipMoment};
use skills::{EpisodeOutcome, Policy, SkillSpec, run_episode};

use crate::common::RandomActions;

#[derive(clap::Args)]
pub struct Args {
    /// Rotational stiffness of the wrist, N·m/rad (damping scales with its square root).
    #[arg(long, default_value_t = 8000.0)]
    wrist_rot_stiffness: f64,
    /// Robot positioning accuracy, mm.
    #[arg(long, default_value_t = 0.06)]
    accuracy_mm: f64,
    /// Bore chamfer, mm.
    #[arg(long, default_value_t = 0.0)]
    bore_chamfer_mm: f64,
    /// Peg chamfer, mm.
    #[arg(long, default_value_t = 0.0)]
    peg_chamfer_mm: f64,
    /// Lateral force gain of the controller, (m/s)/N.
    #[arg(long, default_value_t = 1.25e-4)]
    lateral_gain: f64,
    /// The search's start offset d0, mm.
    #[arg(long, default_value_t = 1.0)]
    d0_mm: f64,
    /// Plate tilt, degrees (S2 when above 0, S1 at 0).
    #[arg(long, default_value_t = 0.0)]
    tilt_deg: f64,
    /// Gauss–Seidel sweeps of rapier's contact solver per substep (`SimConfig::pgs_iterations`).
    #[arg(long, default_value_t = 1)]
    pgs_iterations: usize,
}

pub fn run(a: Args) -> Result<()> {
    let peg = crate::common::peg_for_tilt(a.tilt_deg);
    let cfg = SimConfig {
        lateral_admittance_m_s_n: a.lateral_gain,
        bore_chamfer_mm: a.bore_chamfer_mm,
        peg_chamfer_mm: a.peg_chamfer_mm,
        wrist_rot_stiffness_nm_rad: a.wrist_rot_stiffness,
        wrist_rot_damping_nm_s_rad: 2.0 * (a.wrist_rot_stiffness / 8000.0f64).sqrt(),
        robot_accuracy_mm: a.accuracy_mm,
        pgs_iterations: a.pgs_iterations,
        ..SimConfig::default()
    };
    cfg.validate()?;
    let mut r = SimRobot::new(cfg.clone())?;
    let spec = SkillSpec::search(a.d0_mm * 1e-3);
    let tip = FollowTipMoment {
        sensor_height_m: cfg.sensor_height_mm * 1e-3,
    };
    for name in ["moment", "tip-moment", "across-slide", "random"] {
        let (mut ok, mut steps) = (0, 0);
        for e in 0..48u64 {
            let sc = Scenario::search(peg, a.d0_mm * 1e-3, (e % 16) as u8, 1000 + e)
                .with_tilt(a.tilt_deg.to_radians(), e as f64 * 0.7);
            let mut policy: Box<dyn Policy> = match name {
                "moment" => Box::new(FollowMoment),
                "tip-moment" => Box::new(tip),
                "across-slide" => Box::new(FollowMomentAcrossSlide::new(tip.sensor_height_m)),
                _ => Box::new(RandomActions(SplitMix64::new(e, 3), 4)),
            };
            let rec = run_episode(&mut r, &spec, policy.as_mut(), &sc)?;
            if rec.outcome == EpisodeOutcome::Success {
                ok += 1;
                steps += rec.steps.len();
            }
        }
        println!(
            "{name}: {ok}/48 succeed, mean steps {:.1} (wrist {} N·m/rad, accuracy {} mm, chamfers {}/{} mm, lateral gain {}, d0 {} mm, tilt {}°, {} sweeps)",
            steps as f64 / ok.max(1) as f64,
            a.wrist_rot_stiffness,
            a.accuracy_mm,
            a.bore_chamfer_mm,
            a.peg_chamfer_mm,
            a.lateral_gain,
            a.d0_mm,
            a.tilt_deg,
            a.pgs_iterations
        );
    }
    Ok(())
}
