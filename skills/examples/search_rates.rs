//! Success rates of scripted search policies on the simulated cell (a study, not a test):
//! `cargo run --release -p skills --example search_rates -- [wrist_rot_stiffness] [robot_accuracy_mm] [bore_chamfer_mm] [lateral_admittance_m_s_n] [d0_mm] [plate_tilt_deg (S2 when > 0)] [peg_chamfer_mm]`.
use protocol::rng::SplitMix64;
use protocol::{PegPreset, Scenario};
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::{FollowMoment, FollowTipMoment};
use skills::{EpisodeOutcome, Observation, Policy, SkillSpec, run_episode};

struct Random(SplitMix64);
impl Policy for Random {
    fn act(&mut self, _: &Observation) -> usize {
        self.0.below(4)
    }
}

fn main() {
    let kr: f64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(8000.0);
    let acc: f64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.06);
    let chamfer: f64 = std::env::args()
        .nth(3)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.0);
    let lateral: f64 = std::env::args()
        .nth(4)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.25e-4);
    let d0_mm: f64 = std::env::args()
        .nth(5)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    let tilt_deg: f64 = std::env::args()
        .nth(6)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.0);
    let peg_chamfer: f64 = std::env::args()
        .nth(7)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.0);
    let peg = if tilt_deg > 0.0 {
        PegPreset::S2
    } else {
        PegPreset::S1
    };
    let cfg = SimConfig {
        lateral_admittance_m_s_n: lateral,
        bore_chamfer_mm: chamfer,
        peg_chamfer_mm: peg_chamfer,
        wrist_rot_stiffness_nm_rad: kr,
        wrist_rot_damping_nm_s_rad: 2.0 * (kr / 8000.0f64).sqrt(),
        robot_accuracy_mm: acc,
        ..SimConfig::default()
    };
    let mut r = SimRobot::new(cfg.clone()).unwrap();
    let spec = SkillSpec::search(d0_mm * 1e-3);
    for name in ["moment", "tip-moment", "random"] {
        let mut ok = 0;
        let mut steps = 0;
        for e in 0..48u64 {
            let sc = Scenario::search(peg, d0_mm * 1e-3, (e % 16) as u8, 1000 + e)
                .with_tilt(tilt_deg.to_radians(), e as f64 * 0.7);
            let rec = match name {
                "moment" => run_episode(&mut r, &spec, &mut FollowMoment, &sc),
                "tip-moment" => run_episode(
                    &mut r,
                    &spec,
                    &mut FollowTipMoment {
                        sensor_height_m: cfg.sensor_height_mm * 1e-3,
                    },
                    &sc,
                ),
                _ => run_episode(&mut r, &spec, &mut Random(SplitMix64::new(e, 3)), &sc),
            }
            .unwrap();
            if rec.outcome == EpisodeOutcome::Success {
                ok += 1;
                steps += rec.steps.len();
            }
        }
        println!(
            "kr {kr} acc {acc} chamfer {chamfer} peg chamfer {peg_chamfer} lateral {lateral} d0 {d0_mm} mm tilt {tilt_deg}° {name}: {ok}/48 succeed, mean steps {:.1}",
            steps as f64 / ok.max(1) as f64
        );
    }
}
