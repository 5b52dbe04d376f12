//! A study of the search → insertion hand-over ("with the search skill already in place"):
//! a trained search network runs greedily, and where it succeeds, a scripted insertion
//! (push only, or `ComplyWithMoment`) continues from where it left the peg, without a reset.
//! Separates "the insertion policy fails" from "the search hands over a peg no insertion can
//! finish". `cargo run --release -p skills --example handover_study -- SEARCH.safetensors [episodes]`.
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use protocol::{PegPreset, Robot, Scenario, Skill};
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::ComplyWithMoment;
use skills::network::{GreedyPolicy, QNetwork};
use skills::{EpisodeOutcome, Observation, Policy, SkillSpec, continue_episode, run_episode};

struct Push;
impl Policy for Push {
    fn act(&mut self, _: &Observation) -> usize {
        0
    }
}

/// Uniformly random insertion actions (the exploration an insertion learner starts from).
struct Random(SplitMix64);
impl Policy for Random {
    fn act(&mut self, _: &Observation) -> usize {
        self.0.below(5)
    }
}

fn main() {
    let path = std::env::args().nth(1).expect("search weights");
    let episodes: u64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(32);
    let bytes = std::fs::read(&path).expect("read weights");
    let net = QNetwork::from_safetensors(NetworkShape::paper(Skill::Search), &bytes).expect("net");
    let cfg = SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        ..SimConfig::default()
    };
    let search = SkillSpec {
        moment_reference_m: cfg.sensor_height_mm * 1e-3,
        ..SkillSpec::search(1e-3)
    };
    let insertion = SkillSpec::insertion();
    let mut r = SimRobot::new(cfg).expect("cell");
    let mut rng = SplitMix64::new(7, 1);
    for (name, peg, tilt_deg) in [
        ("flat", PegPreset::S1, 0.0f64),
        ("tilted", PegPreset::S2, 1.6),
    ] {
        let (mut found, mut push_ok, mut comply_ok, mut fresh_ok) = (0, 0, 0, 0);
        let (mut random_ok, mut random_n) = (0, 0);
        for e in 0..episodes {
            let axis = rng.uniform() * std::f64::consts::TAU;
            let sc = Scenario::search(peg, 1e-3, (e % 16) as u8, 3000 + e)
                .with_tilt(tilt_deg.to_radians(), axis);
            let mut g = GreedyPolicy::new(net.clone());
            // The search step by step, for the deepest penetration on its way.
            r.reset(&sc).expect("reset");
            let s0 = r.poll().expect("poll");
            let z0 = r.true_state().tip_in_plate.z;
            let mut ep = skills::Episode::new(search.clone(), s0.last().expect("sample"));
            let mut o = skills::observe(&search, &s0).expect("state");
            g.begin_episode();
            let mut deepest: f64 = 0.0;
            let mut outcome = None;
            for _ in 0..search.k_max {
                let a = g.act(&o);
                r.send(&search.command(a).expect("command")).expect("send");
                let s = r.poll().expect("poll");
                o = skills::observe(&search, &s).expect("state");
                let ts = r.true_state();
                deepest = deepest.max(ts.max_penetration);
                if std::env::var("TRACE")
                    .ok()
                    .and_then(|v| v.parse::<u64>().ok())
                    == Some(e)
                    && name == "tilted"
                {
                    let c = r.contacts(0.5e-6);
                    let d = c.iter().min_by(|a, b| a.dist.total_cmp(&b.dist));
                    println!(
                        "  a {a} tip [{:+.3} {:+.3} {:+.4}] mm pen {:6.2} µm deepest {}",
                        ts.tip_in_plate.x * 1e3,
                        ts.tip_in_plate.y * 1e3,
                        ts.tip_in_plate.z * 1e3,
                        ts.max_penetration * 1e6,
                        d.map(|d| format!(
                            "at rho {:.4} z {:+.4} mm n [{:+.2} {:+.2} {:+.2}] of {}",
                            d.on_plate.x.hypot(d.on_plate.y) * 1e3,
                            d.on_plate.z * 1e3,
                            d.normal.x,
                            d.normal.y,
                            d.normal.z,
                            c.len()
                        ))
                        .unwrap_or_default()
                    );
                    if ts.max_penetration > 20e-6 {
                        for m in r.solver_manifolds() {
                            println!(
                                "    solver manifold n [{:+.3} {:+.3} {:+.3}] {} solver contacts, points (dist µm, impulse mN·s) {:?}",
                                m.normal.x,
                                m.normal.y,
                                m.normal.z,
                                m.solver_contacts,
                                m.points
                                    .iter()
                                    .map(|(d, i)| (
                                        (d * 1e8).round() / 100.0,
                                        (i * 1e5).round() / 100.0
                                    ))
                                    .collect::<Vec<_>>()
                            );
                        }
                        for c in r.contacts(100e-6) {
                            println!(
                                "      dist {:+8.2} µm  plate (rho {:.4} z {:+.4}) mm  peg z {:+.4} mm  n [{:+.3} {:+.3} {:+.3}]",
                                c.dist * 1e6,
                                c.on_plate.x.hypot(c.on_plate.y) * 1e3,
                                c.on_plate.z * 1e3,
                                c.on_peg.z * 1e3,
                                c.normal.x,
                                c.normal.y,
                                c.normal.z
                            );
                        }
                    }
                }
                if let Some(out) = ep.step(&s).outcome {
                    outcome = Some(out);
                    break;
                }
            }
            let t = r.true_state();
            println!(
                "{name} e {e}: search {outcome:?}, deepest penetration {:.2} µm, tip fell {:.3} mm (plate frame), {:.3} mm off the axis",
                deepest * 1e6,
                (z0 - t.tip_in_plate.z) * 1e3,
                t.tip_in_plate.x.hypot(t.tip_in_plate.y) * 1e3
            );
            let rec = run_episode(&mut r, &search, &mut g, &sc).expect("search");
            if rec.outcome != EpisodeOutcome::Success {
                continue;
            }
            found += 1;
            let t = r.true_state();
            let off = t.tip_in_plate.x.hypot(t.tip_in_plate.y) * 1e3;
            let pushed = continue_episode(&mut r, &insertion, &mut Push, &rec).expect("push");
            push_ok += (pushed.outcome == EpisodeOutcome::Success) as usize;
            // The same hand-over again for the compliant policy.
            let rec = run_episode(&mut r, &search, &mut g, &sc).expect("search");
            let comply = if rec.outcome == EpisodeOutcome::Success {
                let ins = continue_episode(
                    &mut r,
                    &insertion,
                    &mut ComplyWithMoment { threshold: 0.2 },
                    &rec,
                )
                .expect("comply");
                ins.outcome == EpisodeOutcome::Success
            } else {
                false
            };
            comply_ok += comply as usize;
            // And for random actions, three tries from the same hand-over.
            for t in 0..3 {
                let rec = run_episode(&mut r, &search, &mut g, &sc).expect("search");
                if rec.outcome == EpisodeOutcome::Success {
                    let ins = continue_episode(
                        &mut r,
                        &insertion,
                        &mut Random(SplitMix64::new(e, t)),
                        &rec,
                    )
                    .expect("random");
                    random_ok += (ins.outcome == EpisodeOutcome::Success) as usize;
                    random_n += 1;
                }
            }
            let fresh = Scenario::insertion(peg, tilt_deg.to_radians(), axis, 3000 + e);
            let ins = run_episode(
                &mut r,
                &insertion,
                &mut ComplyWithMoment { threshold: 0.2 },
                &fresh,
            )
            .expect("fresh");
            fresh_ok += (ins.outcome == EpisodeOutcome::Success) as usize;
            println!(
                "{name} e {e}: handed over {off:.3} mm off the axis, tip {:.3} mm below the mouth, tilt {:.2}°; push {:?}, comply {comply}",
                -t.tip_in_plate.z * 1e3,
                t.axis_in_plate.z.acos().to_degrees(),
                pushed.outcome
            );
        }
        println!(
            "{name}: search found {found}/{episodes}; from its hand-over push inserts {push_ok}, comply {comply_ok}, random actions {random_ok} of {random_n} tries; from the simulator's placement comply {fresh_ok}"
        );
    }
}
