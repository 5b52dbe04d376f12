//! A study of the tilted search's ceiling: a policy that sees the true tip offset (no real
//! robot has it) picks, of the four search actions, the one along the larger offset component
//! toward the axis. `cargo run --release -p skills --example search_oracle -- [tilt_deg] [episodes]`.
use protocol::{PegPreset, Robot, Scenario};
use sim_robot::{SimConfig, SimRobot};
use skills::{Episode, EpisodeOutcome, SkillSpec};

fn main() {
    let arg = |i: usize, d: f64| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let tilt_deg = arg(1, 1.6);
    let episodes = arg(2, 48.0) as u64;
    let trace = std::env::var("TRACE").is_ok();
    let cfg = SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        ..SimConfig::default()
    };
    let peg = if tilt_deg > 0.0 {
        PegPreset::S2
    } else {
        PegPreset::S1
    };
    let mut r = SimRobot::new(cfg).unwrap();
    // DROP=mm: the search's success drop Δzs (the paper's 0.5 mm by default).
    let spec = SkillSpec {
        search_drop_m: std::env::var("DROP")
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(0.5e-3, |mm| mm * 1e-3),
        ..SkillSpec::search(1e-3)
    };
    let (mut ok, mut steps, mut drops) = (0, 0, Vec::new());
    for e in 0..episodes {
        let sc = Scenario::search(peg, 1e-3, (e % 16) as u8, 1000 + e).with_tilt(
            tilt_deg.to_radians(),
            if std::env::var("OBS").is_ok() {
                0.0
            } else {
                e as f64 * 0.7
            },
        );
        r.reset(&sc).unwrap();
        let s = r.poll().unwrap();
        let z0 = r.true_state().tip.z;
        if std::env::var("OBS").is_ok() {
            let o = skills::observe(&spec, &s).unwrap();
            let t = r.true_state();
            println!(
                "start dir {} off [{:+.3} {:+.3}] obs {:?}",
                e % 16,
                t.tip_in_plate.x * 1e3,
                t.tip_in_plate.y * 1e3,
                o.iter()
                    .map(|v| (v * 1000.0).round() / 1000.0)
                    .collect::<Vec<_>>()
            );
            continue;
        }
        let mut ep = Episode::new(spec.clone(), s.last().unwrap());
        let mut outcome = None;
        let mut lowest: f64 = 0.0;
        for k in 0..100 {
            let t = r.true_state();
            let (x, y) = (t.tip_in_plate.x, t.tip_in_plate.y);
            let a = if x.abs() >= y.abs() {
                if x > 0.0 { 1 } else { 0 }
            } else if y > 0.0 {
                3
            } else {
                2
            };
            r.send(&spec.command(a).unwrap()).unwrap();
            let s = r.poll().unwrap();
            let t = r.true_state();
            lowest = lowest.min(t.tip.z - z0);
            if trace {
                println!(
                    "e {e} k {k:3} a {a} tip_plate [{:+.3} {:+.3} {:+.4}] mm fall {:.3} mm",
                    t.tip_in_plate.x * 1e3,
                    t.tip_in_plate.y * 1e3,
                    t.tip_in_plate.z * 1e3,
                    (t.tip.z - z0) * 1e3
                );
            }
            if let Some(o) = ep.step(&s).outcome {
                outcome = Some(o);
                if o == EpisodeOutcome::Success {
                    ok += 1;
                    steps += k + 1;
                }
                break;
            }
        }
        drops.push(lowest * 1e3);
        println!(
            "episode {e} dir {} axis {:.2} {:?} deepest fall {:.3} mm",
            e % 16,
            (e as f64 * 0.7) % std::f64::consts::TAU,
            outcome,
            lowest * 1e3
        );
    }
    println!(
        "tilt {tilt_deg}°: oracle {ok}/{episodes} succeed, mean steps {:.1}",
        steps as f64 / ok.max(1) as f64
    );
}
