//! A study of learning the search skill, in one process without Zenoh (the same replay pool
//! and update as the learner service): does the Q-network learn when exploration follows a
//! scripted policy instead of uniform random actions? Separates "the data lacks the
//! behaviour" from "the learner cannot learn it".
//! Set STUDY_SAVE=FILE to keep the final weights; STUDY_REPEAT=N holds each exploring action
//! for a zeta-distributed number of steps up to N (temporally extended ε-greedy).
//! `cargo run --release -p tenon --example search_study -- [explore: random|baseline] [episodes] [gamma] [n_step] [updates_per_episode] [seed] [advantage_alpha] [plain|augment] [learning_rate] [target_period] [learning_rate_final]`
use actor::curriculum::{SkillParams, stage};
use learner::replay::{ReplayConfig, ReplayPool, SequenceSpec, StartState};
use learner::update::{QLearner, UpdateConfig};
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::NetworkShape;
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::FollowTipMoment;
use skills::network::{GreedyPolicy, QNetwork};
use skills::{EpisodeOutcome, EpsilonSchedule, Observation, Policy, run_episode};

/// ε-greedy on the network, where the exploring action comes from the baseline (with
/// probability `scripted`) or uniformly at random.
struct Explorer {
    greedy: GreedyPolicy,
    rng: SplitMix64,
    epsilon: f64,
    scripted: f64,
    /// STUDY_REPEAT=N: an exploring action is held for a duration drawn from a zeta
    /// distribution (exponent 2) capped at N steps (ez-greedy, Dabney et al. 2020); 0: one step.
    repeat_max: usize,
    held: Option<(usize, usize)>,
}

impl Explorer {
    fn duration(&mut self) -> usize {
        // zeta(2) by inversion over 1..=max: P(n) ∝ n^-2.
        let max = self.repeat_max.max(1);
        let z: f64 = (1..=max).map(|n| 1.0 / (n * n) as f64).sum();
        let mut u = self.rng.uniform() * z;
        for n in 1..=max {
            u -= 1.0 / (n * n) as f64;
            if u <= 0.0 {
                return n;
            }
        }
        max
    }
}

impl Policy for Explorer {
    fn begin_episode(&mut self) {
        self.greedy.begin_episode();
        self.held = None;
    }
    fn act(&mut self, o: &Observation) -> usize {
        let g = self.greedy.act(o); // keeps the LSTM state moving
        if let Some((a, n)) = self.held {
            self.held = (n > 1).then_some((a, n - 1));
            return a;
        }
        if self.repeat_max > 0 && self.rng.uniform() < self.epsilon {
            let a = self.rng.below(4);
            let n = self.duration();
            self.held = (n > 1).then_some((a, n - 1));
            return a;
        }
        if self.rng.uniform() < self.epsilon {
            if self.rng.uniform() < self.scripted {
                FollowTipMoment {
                    sensor_height_m: 0.0,
                }
                .act(o)
            } else {
                self.rng.below(4)
            }
        } else {
            g
        }
    }
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let arg = |i: usize, d: &str| a.get(i).cloned().unwrap_or_else(|| d.to_string());
    let scripted = if arg(1, "random") == "baseline" {
        0.5
    } else {
        0.0
    };
    let episodes: usize = arg(2, "230").parse()?;
    let gamma: f32 = arg(3, "0.95").parse()?;
    let n_step: usize = arg(4, "5").parse()?;
    let upe: usize = arg(5, "32").parse()?;
    let seed: u64 = arg(6, "1").parse()?;
    let advantage_alpha: f32 = arg(7, "0").parse()?;
    let augment = arg(8, "plain") == "augment";
    let learning_rate: f32 = arg(9, "1e-3").parse()?;
    let target_period: u64 = arg(10, "100").parse()?;
    let learning_rate_final: Option<f32> = a.get(11).map(|v| v.parse()).transpose()?;
    let scripted = if arg(1, "random") == "baseline" {
        0.5
    } else {
        scripted
    };
    let sim = SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        ..SimConfig::default()
    };
    // STUDY_DROP=mm: the search's success drop Δzs (the paper's 0.5 mm by default).
    let params = SkillParams {
        moment_reference_m: sim.sensor_height_mm * 1e-3,
        search_drop_m: std::env::var("STUDY_DROP")
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(0.5e-3, |mm| mm * 1e-3),
        ..SkillParams::default()
    };
    // STUDY_STAGE picks another search stage (e.g. paper-B_search-1mm); STUDY_H1/STUDY_H2 the
    // hidden sizes (the paper's 20 and 15 by default).
    let stage_name = std::env::var("STUDY_STAGE").unwrap_or_else(|_| "search-1mm".into());
    let st = stage(&stage_name, &params).expect("stage");
    let mut shape = NetworkShape::paper(Skill::Search);
    if let Some(h) = std::env::var("STUDY_H1").ok().and_then(|v| v.parse().ok()) {
        shape.h1 = h;
    }
    if let Some(h) = std::env::var("STUDY_H2").ok().and_then(|v| v.parse().ok()) {
        shape.h2 = h;
    }
    let mut robot = SimRobot::new(sim.clone())?;
    let mut eval_robot = SimRobot::new(sim)?;
    let mut learner = QLearner::new(
        shape,
        QNetwork::random(shape, seed)?.to_flat(),
        UpdateConfig {
            gamma,
            n_step,
            advantage_alpha,
            learning_rate,
            target_period,
            learning_rate_final,
            lr_decay_updates: (episodes * upe) as u64,
            ..UpdateConfig::default()
        },
    )
    .expect("learner");
    let mut pool = ReplayPool::new(ReplayConfig::default(), Skill::Search, shape);
    let seq = SequenceSpec {
        burn_in: 0,
        length: None,
        start: StartState::Zero,
    };
    let schedule = EpsilonSchedule::paper();
    let mut rng = SplitMix64::new(seed, 77);
    let mut successes = 0;
    for e in 0..episodes {
        let net = QNetwork::from_flat(shape, &learner.params)?;
        let eps = schedule.epsilon(e as u64);
        let mut p = Explorer {
            greedy: {
                rng.next_u64(); // the draw an ε-greedy policy's seed took: same study streams
                GreedyPolicy::new(net)
            },
            rng: SplitMix64::new(rng.next_u64(), 1),
            epsilon: eps,
            scripted,
            repeat_max: std::env::var("STUDY_REPEAT")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0),
            held: None,
        };
        let sc = st.scenario(&mut rng);
        let rec = run_episode(&mut robot, &st.spec, &mut p, &sc)?;
        successes += (rec.outcome == EpisodeOutcome::Success) as usize;
        let n = rec.steps.len().div_ceil(40);
        let states = vec![vec![0.0; shape.state_len()]; n];
        for c in actor::chunk_episode(&rec, &states, "study", e as u64 + 1, 0, 40)? {
            pool.insert(c).map_err(|r| anyhow::anyhow!("{r:?}"))?;
        }
        if pool.ready() {
            for _ in 0..upe {
                let mut b = pool.sample(&seq, 64, |n| rng.below(n));
                if augment {
                    for s in &mut b {
                        s.transform(Skill::Search, rng.below(skills::symmetry::SYMMETRIES));
                    }
                }
                learner.update(&b)?;
            }
        }
        if (e + 1) % 23 == 0 {
            let net = QNetwork::from_flat(shape, &learner.params)?;
            // Greedy success per case: flat (S1, 0°) and tilted (S2, 1.6°).
            let (mut flat, mut tilted, mut nf, mut nt) = (0, 0, 0, 0);
            let mut erng = SplitMix64::new(999, 1);
            for _ in 0..48 {
                let mut g = GreedyPolicy::new(net.clone());
                let d = st.draw(&mut erng);
                let sc = st.scenario_of(&d);
                let r = run_episode(&mut eval_robot, &st.spec, &mut g, &sc)?;
                let ok = (r.outcome == EpisodeOutcome::Success) as usize;
                if d.plate_tilt_rad > 0.0 {
                    tilted += ok;
                    nt += 1;
                } else {
                    flat += ok;
                    nf += 1;
                }
            }
            println!(
                "episode {:3}  ε {:.2}  training successes so far {:3}  greedy flat {flat:2}/{nf}  tilted {tilted:2}/{nt}",
                e + 1,
                eps,
                successes
            );
        }
    }
    if let Ok(path) = std::env::var("STUDY_SAVE") {
        let net = QNetwork::from_flat(shape, &learner.params)?;
        std::fs::write(&path, net.to_safetensors()?)?;
        println!("weights written to {path}");
    }
    Ok(())
}
