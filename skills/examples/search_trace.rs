//! One scripted search episode, step by step (a study): true tip offset from the bore axis,
//! the state's force and moment, the action.
//! `cargo run --release -p skills --example search_trace -- [direction] [lateral_admittance] [chamfer_mm]`.
use protocol::{PegPreset, Robot, Scenario};
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::FollowMoment;
use skills::{Episode, Policy, SkillSpec, observe};

fn main() {
    let arg = |i: usize, d: f64| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let dir = arg(1, 0.0) as u8;
    let cfg = SimConfig {
        lateral_admittance_m_s_n: arg(2, 1.25e-4),
        bore_chamfer_mm: arg(3, 0.5),
        ..SimConfig::default()
    };
    let mut r = SimRobot::new(cfg).unwrap();
    let spec = SkillSpec::search(1e-3);
    let sc = Scenario::search(PegPreset::S1, 1e-3, dir, 1000);
    r.reset(&sc).unwrap();
    let s = r.poll().unwrap();
    let mut ep = Episode::new(spec.clone(), s.last().unwrap());
    let mut o = observe(&spec, &s).unwrap();
    let mut p = FollowMoment;
    for k in 0..100 {
        let a = p.act(&o);
        r.send(&spec.command(a).unwrap()).unwrap();
        let s = r.poll().unwrap();
        o = observe(&spec, &s).unwrap();
        let t = r.true_state();
        let res = ep.step(&s);
        println!(
            "k {k:3} a {a} tip_plate [{:+.3} {:+.3} {:+.4}] mm  F [{:+.2} {:+.2} {:+.2}] M [{:+.3} {:+.3}]",
            t.tip_in_plate.x * 1e3,
            t.tip_in_plate.y * 1e3,
            t.tip_in_plate.z * 1e3,
            o[0],
            o[1],
            o[2],
            o[3],
            o[4]
        );
        if res.outcome.is_some() {
            println!("{:?}", res.outcome);
            break;
        }
    }
}
