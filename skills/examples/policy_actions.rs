//! Which actions a trained search network takes greedily (a study): action counts and the
//! final distance from the hole over 16 episodes, one per direction.
//! `cargo run --release -p skills --example policy_actions -- WEIGHTS.safetensors [lateral_gain]`.
//! TILT=deg runs the S2 peg on a plate tilted that much, about axis 0.7·direction rad.
use protocol::Robot;
use protocol::wire::NetworkShape;
use protocol::{PegPreset, Scenario, Skill};
use sim_robot::{SimConfig, SimRobot};
use skills::network::{LstmState, QNetwork, argmax};
use skills::{Observation, Policy, SkillSpec, run_episode};

struct Greedy {
    net: QNetwork,
    state: LstmState,
    q: Vec<f32>,
    counts: [usize; 4],
}

impl Policy for Greedy {
    fn begin_episode(&mut self) {
        self.state = LstmState::zeros(&self.net.shape());
    }
    fn act(&mut self, o: &Observation) -> usize {
        self.net.step(&mut self.state, o, &mut self.q);
        let best = argmax(&self.q);
        self.counts[best] += 1;
        best
    }
}

fn main() {
    let path = std::env::args().nth(1).expect("weights file");
    let lateral: f64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.25e-4);
    let bytes = std::fs::read(&path).expect("read weights");
    let shape = NetworkShape::paper(Skill::Search);
    let net = QNetwork::from_safetensors(shape, &bytes).expect("weights");
    let cfg = SimConfig {
        lateral_admittance_m_s_n: lateral,
        ..SimConfig::default()
    };
    let spec = SkillSpec {
        moment_reference_m: cfg.sensor_height_mm * 1e-3,
        ..SkillSpec::search(1e-3)
    };
    let mut r = SimRobot::new(cfg).expect("cell");
    let mut p = Greedy {
        state: LstmState::zeros(&shape),
        q: vec![0.0; 4],
        net,
        counts: [0; 4],
    };
    let tilt_deg: f64 = std::env::var("TILT")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let scenario = |dir: u8| {
        if tilt_deg > 0.0 {
            Scenario::search(PegPreset::S2, 1e-3, dir, 500 + dir as u64)
                .with_tilt(tilt_deg.to_radians(), dir as f64 * 0.7)
        } else {
            Scenario::search(PegPreset::S1, 1e-3, dir, 500 + dir as u64)
        }
    };
    // TRACE=d: the positions, moments and actions of direction d's episode, step by step.
    if let Some(dir) = std::env::var("TRACE")
        .ok()
        .and_then(|v| v.parse::<u8>().ok())
    {
        let sc = scenario(dir);
        r.reset(&sc).expect("reset");
        let s0 = r.poll().expect("poll");
        let mut ep = skills::Episode::new(spec.clone(), s0.last().expect("a sample"));
        let mut o = skills::observe(&spec, &s0).expect("state");
        p.begin_episode();
        for k in 0..spec.k_max {
            let a = p.act(&o);
            r.send(&spec.command(a).expect("command")).expect("send");
            let s = r.poll().expect("poll");
            o = skills::observe(&spec, &s).expect("state");
            let t = r.true_state();
            println!(
                "k {k:3} a {a} tip [{:+.3} {:+.3}] mm  q {:?}  o [{:+.2} {:+.2} {:+.2} {:+.2}]",
                t.tip_in_plate.x * 1e3,
                t.tip_in_plate.y * 1e3,
                p.q.iter()
                    .map(|v| (v * 1000.0).round() / 1000.0)
                    .collect::<Vec<_>>(),
                o[0],
                o[1],
                o[3],
                o[4]
            );
            if ep.step(&s).outcome.is_some() {
                break;
            }
        }
        return;
    }
    for dir in 0..16u8 {
        p.counts = [0; 4];
        let sc = scenario(dir);
        let rec = run_episode(&mut r, &spec, &mut p, &sc).expect("episode");
        let t = r.true_state();
        println!(
            "direction {dir:2}: {:?} in {:3} steps, actions +x {} -x {} +y {} -y {}, ends {:.2} mm from the axis",
            rec.outcome,
            rec.steps.len(),
            p.counts[0],
            p.counts[1],
            p.counts[2],
            p.counts[3],
            (t.tip_in_plate.x.hypot(t.tip_in_plate.y)) * 1e3
        );
    }
}
