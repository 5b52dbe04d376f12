//! Success rates of scripted search policies on the simulated cell: following the moment
//! (`FollowMoment`), the moment about the tip or a point above it (`FollowTipMoment`,
//! `--about-mm`), that moment across the slide (`FollowMomentAcrossSlide`), the moment to the
//! first reversal and then across (`ApproachThenAcross`), two variants of it measured and not
//! kept in `skills` (`sweep`, `legs2/4/8`: RESULTS.md R-16), and
//! random actions, 48 episodes each, on a cell with the given knobs.

use anyhow::Result;
use protocol::Scenario;
use protocol::rng::SplitMix64;
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::{
    ApproachThenAcross, FollowMoment, FollowMomentAcrossSlide, FollowTipMoment,
};
use skills::{EpisodeOutcome, Policy, SkillSpec, run_episode};

use crate::common::RandomActions;

/// Sweeps one axis while the moment along it keeps its sign, then turns to the other axis
/// in the direction the clean across-slide component gives.
#[derive(Clone, Copy, Debug)]
struct Sweep {
    tip: FollowTipMoment,
    last: Option<usize>,
}

impl Policy for Sweep {
    fn begin_episode(&mut self) {
        self.last = None;
    }
    fn act(&mut self, o: &skills::Observation) -> usize {
        let t = self.tip.about_tip(o);
        let (hx, hy) = (-t[4], t[3]);
        let x_dir = |h: f32| if h > 0.0 { 0 } else { 1 };
        let y_dir = |h: f32| if h > 0.0 { 2 } else { 3 };
        let a = match self.last {
            None => FollowMoment.act(&t),
            Some(l) if l < 2 => {
                if x_dir(hx) == l {
                    l
                } else {
                    y_dir(hy)
                }
            }
            Some(l) => {
                if y_dir(hy) == l {
                    l
                } else {
                    x_dir(hx)
                }
            }
        };
        self.last = Some(a);
        a
    }
}

/// Across the slide, x and y in turn, with legs that double (up to `cap`) while an axis's
/// clean reading keeps its direction and fall back to one step when it flips.
#[derive(Clone, Copy, Debug)]
struct Legs {
    tip: FollowTipMoment,
    cap: usize,
    /// Current axis (0 x, 1 y), steps left in its leg, per-axis direction (+1/−1) and leg.
    axis: usize,
    left: usize,
    dir: [i8; 2],
    leg: [usize; 2],
    started: bool,
}

impl Legs {
    fn new(tip: FollowTipMoment, cap: usize) -> Self {
        Self {
            tip,
            cap,
            axis: 0,
            left: 0,
            dir: [0; 2],
            leg: [1; 2],
            started: false,
        }
    }
    fn action(&self) -> usize {
        2 * self.axis + (self.dir[self.axis] < 0) as usize
    }
}

impl Policy for Legs {
    fn begin_episode(&mut self) {
        *self = Self::new(self.tip, self.cap);
    }
    fn act(&mut self, o: &skills::Observation) -> usize {
        let t = self.tip.about_tip(o);
        let h = [-t[4], t[3]];
        let sign = |v: f32| if v > 0.0 { 1i8 } else { -1 };
        if !self.started {
            self.started = true;
            self.axis = (h[1].abs() > h[0].abs()) as usize;
            self.dir = [sign(h[0]), sign(h[1])];
            self.left = 1;
        }
        if self.left == 0 {
            // The leg along `axis` is done: its last step read the other axis cleanly.
            let other = 1 - self.axis;
            let d = sign(h[other]);
            self.leg[other] = if d == self.dir[other] {
                (self.leg[other] * 2).min(self.cap)
            } else {
                1
            };
            self.dir[other] = d;
            self.axis = other;
            self.left = self.leg[other];
        }
        self.left -= 1;
        self.action()
    }
}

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
    /// Gauss–Seidel sweeps of rapier's contact solver per substep (`SimConfig::pgs_iterations`;
    /// the cell's default, 2).
    #[arg(long, default_value_t = 2)]
    pgs_iterations: usize,
    /// Height above the peg tip of the point the tip-moment policies take the moment about,
    /// mm (0: the tip; the grip's compliance centre is 45 mm up).
    #[arg(long, default_value_t = 0.0)]
    about_mm: f64,
    /// Only these policies (comma-separated: moment, tip-moment, across-slide, approach, sweep, legs2, legs4, legs8, random).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "moment,tip-moment,across-slide,random"
    )]
    policies: Vec<String>,
    /// Calibrate the peg's orientation to the plate before each search
    /// (`SkillSpec::calibrate_orientation`).
    #[arg(long)]
    calibrate: bool,
    /// The plate's tilt axis, radians from +x [default: 0.7 × the episode's index].
    #[arg(long)]
    tilt_axis_rad: Option<f64>,
    /// Episodes; episode e starts in direction (e × `direction_step`) mod 16 with seed
    /// `seed_base` + e × `direction_step` (as `skills/tests/on_sim.rs`'s tilted-plate test: 8, 2, 3000 with
    /// `--tilt-axis-rad 2.5`).
    #[arg(long, default_value_t = 48)]
    episodes: u64,
    #[arg(long, default_value_t = 1)]
    direction_step: u64,
    #[arg(long, default_value_t = 1000)]
    seed_base: u64,
    /// Print each episode: direction, outcome, actions.
    #[arg(long)]
    verbose: bool,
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
    // The calibration reads the moment about the tip, so with it the state's moment is taken
    // there and the policies shift it up by `about_mm`; without it the state's moment is the
    // sensor's and the policies take it down to `about_mm` above the tip.
    let (reference_m, tip) = if a.calibrate {
        (cfg.sensor_height_mm * 1e-3, -a.about_mm * 1e-3)
    } else {
        (0.0, (cfg.sensor_height_mm - a.about_mm) * 1e-3)
    };
    let spec = SkillSpec {
        moment_reference_m: reference_m,
        calibrate_orientation: a.calibrate,
        ..SkillSpec::search(a.d0_mm * 1e-3)
    };
    let tip = FollowTipMoment {
        sensor_height_m: tip,
    };
    for name in a.policies.iter().map(String::as_str) {
        let (mut ok, mut steps) = (0, 0);
        for e in 0..a.episodes {
            let direction = ((e * a.direction_step) % 16) as u8;
            let seed = a.seed_base + e * a.direction_step;
            let sc = Scenario::search(peg, a.d0_mm * 1e-3, direction, seed).with_tilt(
                a.tilt_deg.to_radians(),
                a.tilt_axis_rad.unwrap_or(e as f64 * 0.7),
            );
            let mut policy: Box<dyn Policy> = match name {
                "moment" => Box::new(FollowMoment),
                "tip-moment" => Box::new(tip),
                "across-slide" => Box::new(FollowMomentAcrossSlide::new(tip.sensor_height_m)),
                "sweep" => Box::new(Sweep { tip, last: None }),
                "approach" => Box::new(ApproachThenAcross::new(tip.sensor_height_m)),
                "legs2" => Box::new(Legs::new(tip, 2)),
                "legs4" => Box::new(Legs::new(tip, 4)),
                "legs8" => Box::new(Legs::new(tip, 8)),
                _ => Box::new(RandomActions(SplitMix64::new(e, 3), 4)),
            };
            let rec = run_episode(&mut r, &spec, policy.as_mut(), &sc)?;
            if a.verbose {
                let acts: String = rec
                    .steps
                    .iter()
                    .map(|s| char::from(b'0' + s.action as u8))
                    .collect();
                let last = rec
                    .final_samples
                    .last()
                    .map(|s| s.tip_position_m)
                    .unwrap_or_default();
                println!(
                    "  {name} e{e} dir {:2}: {:?} in {:3} steps, ends at ({:+.3}, {:+.3}) mm: {acts}",
                    e % 16,
                    rec.outcome,
                    rec.steps.len(),
                    last[0] * 1e3,
                    last[1] * 1e3
                );
            }
            if rec.outcome == EpisodeOutcome::Success {
                ok += 1;
                steps += rec.steps.len();
            }
        }
        println!(
            "{name}: {ok}/{} succeed, mean steps {:.1} (wrist {} N·m/rad, accuracy {} mm, chamfers {}/{} mm, lateral gain {}, d0 {} mm, tilt {}°, {} sweeps, moment about {} mm)",
            a.episodes,
            steps as f64 / ok.max(1) as f64,
            a.wrist_rot_stiffness,
            a.accuracy_mm,
            a.bore_chamfer_mm,
            a.peg_chamfer_mm,
            a.lateral_gain,
            a.d0_mm,
            a.tilt_deg,
            a.pgs_iterations,
            a.about_mm
        );
    }
    Ok(())
}
