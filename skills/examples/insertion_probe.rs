//! Insertion from the simulator's placement just inside the mouth (a study): scripted
//! "push straight down" and the same with a share ε of random actions, per Table II case.
//! `cargo run --release -p skills --example insertion_probe -- [epsilon] [rotation_step_deg] [episodes]`
use protocol::rng::SplitMix64;
use protocol::{PegPreset, Scenario};
use sim_robot::{SimConfig, SimRobot};
use skills::{EpisodeOutcome, Observation, Policy, SkillSpec, run_episode};

struct PushDown {
    epsilon: f64,
    rng: SplitMix64,
}

impl Policy for PushDown {
    fn act(&mut self, _: &Observation) -> usize {
        if self.rng.uniform() < self.epsilon {
            self.rng.below(5)
        } else {
            0
        }
    }
}

fn main() {
    let arg = |i: usize, d: f64| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let epsilon = arg(1, 0.0);
    let rd_deg = arg(2, 0.2);
    let episodes = arg(3, 12.0) as u64;
    let cfg = SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        ..SimConfig::default()
    };
    let mut spec = SkillSpec::insertion();
    spec.rotation_rad = rd_deg.to_radians();
    spec.moment_reference_m = cfg.sensor_height_mm * 1e-3;
    let mut r = SimRobot::new(cfg).expect("cell");
    for (name, peg, tilt_deg) in [
        ("flat S1", PegPreset::S1, 0.0),
        ("tilted S2 1.6°", PegPreset::S2, 1.6),
    ] {
        let (mut ok, mut steps, mut reward) = (0, 0, 0.0);
        let mut rng = SplitMix64::new(5, 5);
        for e in 0..episodes {
            let axis = rng.uniform() * std::f64::consts::TAU;
            let sc = Scenario::insertion(peg, f64::to_radians(tilt_deg), axis, 100 + e);
            let mut p = PushDown {
                epsilon,
                rng: SplitMix64::new(e, 9),
            };
            let rec = run_episode(&mut r, &spec, &mut p, &sc).expect("episode");
            if rec.outcome == EpisodeOutcome::Success {
                ok += 1;
                steps += rec.steps.len();
            }
            reward += rec.reward;
        }
        println!(
            "{name}: ε {epsilon} Rd {rd_deg}°: {ok}/{episodes} inserted, mean steps {:.1}, mean reward {:+.3}",
            steps as f64 / ok.max(1) as f64,
            reward / episodes as f64
        );
    }
}
