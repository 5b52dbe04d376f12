//! Insertion from the simulator's placement just inside the mouth (a study): scripted
//! "push straight down" (or comply with the moment) and the same with a share ε of random
//! actions, per Table II case.
//! `cargo run --release -p skills --example insertion_probe -- [epsilon] [rotation_step_deg] [episodes] [moment_threshold]`
//! (with a threshold: `baseline::ComplyWithMoment` instead of pushing)
use protocol::rng::SplitMix64;
use protocol::{PegPreset, Scenario};
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::ComplyWithMoment;
use skills::{EpisodeOutcome, Observation, Policy, SkillSpec, run_episode};

struct PushDown {
    epsilon: f64,
    rng: SplitMix64,
    /// Comply with the moment above this threshold instead of pushing.
    follow: Option<f32>,
}

impl Policy for PushDown {
    fn act(&mut self, o: &Observation) -> usize {
        if self.rng.uniform() < self.epsilon {
            self.rng.below(5)
        } else if let Some(threshold) = self.follow {
            ComplyWithMoment { threshold }.act(o)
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
    let follow = std::env::args().nth(4).map(|_| arg(4, 0.2) as f32);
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
                follow,
            };
            let rec = run_episode(&mut r, &spec, &mut p, &sc).expect("episode");
            if std::env::var("TRACE").is_ok() && tilt_deg > 0.0 {
                let z = rec
                    .final_samples
                    .last()
                    .map(|s| s.tip_position_m[2])
                    .unwrap_or(0.0);
                println!(
                    "episode {e} axis {:.0}°: {:?}, tip z {:.2} mm",
                    axis.to_degrees(),
                    rec.outcome,
                    z * 1e3
                );
                for (k, st) in rec.steps.iter().enumerate().step_by(10) {
                    let o = st.observation;
                    println!(
                        "  k {k:3} a {} Fz {:+.2} Mx {:+.3} My {:+.3}",
                        st.action, o[2], o[3], o[4]
                    );
                }
            }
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
