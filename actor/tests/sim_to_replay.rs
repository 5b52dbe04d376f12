//! The data path without the network in between: the ε-greedy LSTM policy drives the
//! simulated cell through a skill, the episode is cut into chunks, and the replay pool takes
//! them back whole, with LSTM states that match the observations.

use actor::{EpsilonGreedy, chunk_episode};
use learner::replay::{ReplayConfig, ReplayPool, SequenceSpec, StartState};
use protocol::wire::NetworkShape;
use protocol::{PegPreset, Scenario, Skill};
use sim_robot::{SimConfig, SimRobot};
use skills::network::{LstmState, QNetwork};
use skills::{SkillSpec, run_episode};

#[test]
fn episodes_go_from_the_cell_to_the_replay_pool_with_their_lstm_states() {
    let shape = NetworkShape::paper(Skill::Search);
    let net = QNetwork::random(shape, 5).unwrap();
    let mut policy = EpsilonGreedy::new(net.clone(), 0.5, 11, 16);
    let spec = SkillSpec::search(1e-3);
    let mut robot = SimRobot::new(SimConfig::default()).unwrap();
    let mut pool = ReplayPool::new(ReplayConfig::default(), Skill::Search, shape);
    let mut total = 0;
    for e in 0..3u64 {
        let sc = Scenario::search(PegPreset::S1, 1e-3, (e * 5 % 16) as u8, 100 + e);
        let rec = run_episode(&mut robot, &spec, &mut policy, &sc).unwrap();
        total += rec.steps.len();
        let chunks = chunk_episode(&rec, policy.chunk_states(), "sim-0", e, 1, 16).unwrap();
        assert_eq!(chunks.len(), rec.steps.len().div_ceil(16));
        let mut completed = None;
        for c in chunks {
            c.validate(&shape).unwrap();
            completed = pool.insert(c).unwrap().or(completed);
        }
        assert_eq!(completed, Some(rec.steps.len()));
    }
    assert_eq!(pool.steps(), total);
    assert_eq!(pool.rejected_total(), 0);

    // The stored state at each chunk start is the network run from zero over the episode's
    // own observations: the state really was carried.
    for ep in pool.iter() {
        let mut state = LstmState::zeros(&shape);
        let mut q = vec![0.0; 4];
        for (t, o) in ep.observations.iter().enumerate() {
            if let Some((_, stored)) = ep.states.iter().find(|(i, _)| *i == t) {
                assert_eq!(stored, &state.to_flat(), "episode {} step {t}", ep.episode);
            }
            net.step(&mut state, o, &mut q);
        }
    }

    let seqs = pool.sample(
        &SequenceSpec {
            burn_in: 4,
            length: Some(12),
            start: StartState::Stored,
        },
        8,
        |n| (n / 2).max(1) - 1,
    );
    assert_eq!(seqs.len(), 8);
    assert!(seqs.iter().all(|s| s.observations.len() == 16));
}

#[test]
fn greedy_and_random_policies_behave_as_their_epsilon_says() {
    let shape = NetworkShape::paper(Skill::Insertion);
    let net = QNetwork::random(shape, 2).unwrap();
    let obs = [0.0, 0.0, -1.0, 0.3, -0.2, 0.0, 0.0];
    use skills::Policy;
    let mut greedy = EpsilonGreedy::new(net.clone(), 0.0, 1, 40);
    let mut reference = LstmState::zeros(&shape);
    greedy.begin_episode();
    for _ in 0..50 {
        assert_eq!(greedy.act(&obs), net.greedy(&mut reference, &obs));
    }
    let mut random = EpsilonGreedy::new(net, 1.0, 1, 40);
    random.begin_episode();
    let mut counts = [0usize; 5];
    for _ in 0..5000 {
        counts[random.act(&obs)] += 1;
    }
    assert!(
        counts.iter().all(|&c| (800..1200).contains(&c)),
        "{counts:?}"
    );
    assert_eq!(random.chunk_states().len(), 5000usize.div_ceil(40));
}
