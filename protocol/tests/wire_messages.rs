//! Wire messages: round trips, and every kind of bad input refused without a panic.

use protocol::codec::{self, CodecError, MAX_MESSAGE_BYTES};
use protocol::wire::*;

fn chunk() -> ExperienceChunk {
    let shape = NetworkShape::paper(Skill::Search);
    ExperienceChunk {
        schema: SCHEMA_VERSION,
        actor: "sim-0".into(),
        episode: 12,
        chunk: 0,
        weight_version: 3,
        skill: Skill::Search,
        final_observation: [0.0, 0.0, -1.0, 0.1, 0.2, 0.0, 0.0],
        lstm_state: vec![0.25; shape.state_len()],
        steps: (0..40)
            .map(|i| WireStep {
                observation: [0.1, -0.2, -1.0, 0.5, -0.5, 1.0, 0.0],
                action: (i % 4) as u8,
                reward: if i == 39 { 0.61 } else { 0.0 },
                done: i == 39,
            })
            .collect(),
    }
}

fn control(epsilon: f32) -> Control {
    Control {
        schema: SCHEMA_VERSION,
        skill: Skill::Search,
        stage: "search-1mm".into(),
        epsilon,
        episodes: 10,
        weight_version: 3,
        episodes_allowed: 12,
        stop: false,
    }
}

#[test]
fn messages_round_trip_through_the_codec() {
    let c = chunk();
    let bytes = codec::encode(&c).unwrap();
    let back: ExperienceChunk = codec::decode(&bytes).unwrap();
    assert_eq!(back, c);
    back.validate(&NetworkShape::paper(Skill::Search)).unwrap();

    let shape = NetworkShape::paper(Skill::Insertion);
    let w = WeightsMessage::new(Skill::Insertion, 7, shape, vec![1, 2, 3, 4]);
    let back: WeightsMessage = codec::decode(&codec::encode(&w).unwrap()).unwrap();
    assert_eq!(back, w);
    back.validate().unwrap();

    let ctl = control(0.5);
    let back: Control = codec::decode(&codec::encode(&ctl).unwrap()).unwrap();
    assert_eq!(back, ctl);
    back.validate().unwrap();
}

#[test]
fn metrics_are_json_any_subscriber_can_read() {
    let m = EpisodeMetrics {
        schema: SCHEMA_VERSION,
        actor: "sim-1".into(),
        episode: 4,
        skill: Skill::Search,
        stage: "search-1mm".into(),
        epsilon: 0.98,
        steps: 23,
        reward: 0.77,
        success: true,
        duration_s: 0.92,
        weight_version: 2,
        greedy: false,
        failed_cycle: false,
    };
    let bytes = codec::to_json(&m).unwrap();
    let text = std::str::from_utf8(&bytes).unwrap();
    assert!(
        text.contains("\"skill\":\"Search\"") && text.contains("\"reward\":0.77"),
        "{text}"
    );
    let back: EpisodeMetrics = codec::from_json(&bytes).unwrap();
    assert_eq!(back, m);
    assert!(codec::from_json::<EpisodeMetrics>(b"{\"schema\":1}").is_err());
    assert!(codec::from_json::<EpisodeMetrics>(b"\xff\xfe").is_err());
}

type Mutation = Box<dyn Fn(&mut ExperienceChunk)>;

#[test]
fn bad_chunks_are_refused_with_a_reason() {
    let shape = NetworkShape::paper(Skill::Search);
    let cases: Vec<(&str, Mutation)> = vec![
        ("schema", Box::new(|c| c.schema = 99)),
        ("actor", Box::new(|c| c.actor = "a/b*".into())),
        ("empty", Box::new(|c| c.steps.clear())),
        ("state len", Box::new(|c| c.lstm_state.truncate(3))),
        ("nan state", Box::new(|c| c.lstm_state[3] = f32::NAN)),
        (
            "inf obs",
            Box::new(|c| c.steps[5].observation[2] = f32::INFINITY),
        ),
        ("nan reward", Box::new(|c| c.steps[39].reward = f32::NAN)),
        ("reward range", Box::new(|c| c.steps[39].reward = 3.0)),
        ("action", Box::new(|c| c.steps[0].action = 4)),
        ("early done", Box::new(|c| c.steps[10].done = true)),
        ("nan final", Box::new(|c| c.final_observation[0] = f32::NAN)),
        (
            "too long",
            Box::new(|c| c.steps = vec![c.steps[0]; MAX_CHUNK_STEPS + 1]),
        ),
    ];
    for (name, mutate) in cases {
        let mut c = chunk();
        mutate(&mut c);
        assert!(c.validate(&shape).is_err(), "{name} accepted");
    }
    let mut w = WeightsMessage::new(Skill::Search, 1, shape, vec![9; 100]);
    w.safetensors[50] ^= 1;
    assert!(matches!(w.validate(), Err(WireError::Checksum { .. })));
    let mut bad_shape = WeightsMessage::new(Skill::Search, 1, shape, vec![9; 100]);
    bad_shape.shape.h1 = 0;
    assert!(bad_shape.validate().is_err());
    assert!(control(1.5).validate().is_err());
    assert!(control(f32::NAN).validate().is_err());
}

#[test]
fn truncated_oversize_and_trailing_bytes_are_errors() {
    let bytes = codec::encode(&chunk()).unwrap();
    for cut in [0, 1, 7, bytes.len() / 2, bytes.len() - 1] {
        assert!(
            codec::decode::<ExperienceChunk>(&bytes[..cut]).is_err(),
            "cut at {cut}"
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(
        codec::decode::<ExperienceChunk>(&longer),
        Err(CodecError::TrailingBytes { unused: 1 })
    ));
    let huge = vec![0u8; MAX_MESSAGE_BYTES + 1];
    assert!(matches!(
        codec::decode::<ExperienceChunk>(&huge),
        Err(CodecError::TooLarge { .. })
    ));
    // A length prefix claiming a vast vector must be refused, not allocated.
    let mut lie = vec![1u8, 5, b'a', b'b', b'c', b'd', b'e'];
    lie.extend([0xfd, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f]);
    assert!(codec::decode::<ExperienceChunk>(&lie).is_err());
}

/// xorshift64*, so the fuzz inputs are the same on every run.
fn next(state: &mut u64) -> u64 {
    *state ^= *state >> 12;
    *state ^= *state << 25;
    *state ^= *state >> 27;
    state.wrapping_mul(0x2545_f491_4f6c_dd1d)
}

#[test]
fn ten_thousand_random_and_mutated_payloads_are_refused_without_a_panic() {
    let shape = NetworkShape::paper(Skill::Search);
    let good = codec::encode(&chunk()).unwrap();
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let (mut refused, mut accepted, mut random_accepted) = (0, 0, 0);
    for i in 0..10_000 {
        let payload: Vec<u8> = if i % 2 == 0 {
            let len = (next(&mut s) % 600) as usize;
            (0..len).map(|_| next(&mut s) as u8).collect()
        } else {
            let mut p = good.clone();
            for _ in 0..1 + next(&mut s) % 8 {
                let at = (next(&mut s) as usize) % p.len();
                p[at] = next(&mut s) as u8;
            }
            if next(&mut s).is_multiple_of(4) {
                let cut = (next(&mut s) as usize) % p.len();
                p.truncate(cut);
            }
            p
        };
        let checked = codec::decode::<ExperienceChunk>(&payload)
            .map_err(|e| e.to_string())
            .and_then(|c| c.validate(&shape).map_err(|e| e.to_string()).map(|_| c));
        match checked {
            // What passes both gates is well formed (a mutation may land in a free field).
            Ok(c) => {
                assert!(c.steps.iter().all(|st| (st.action as u16) < shape.actions
                    && st.reward.is_finite()
                    && st.observation.iter().all(|v| v.is_finite())));
                accepted += 1;
                if i % 2 == 0 {
                    random_accepted += 1;
                }
            }
            Err(_) => refused += 1,
        }
    }
    assert_eq!(refused + accepted, 10_000);
    // Random bytes never make a chunk; a mutated one passes only where the change kept it well
    // formed (a float that is still finite and in range).
    assert_eq!(random_accepted, 0);
    assert!(refused > 5_000, "only {refused} refused");
}

#[test]
fn keys_live_under_the_run_and_refuse_wildcards() {
    let k = Keys::new("lab-3").unwrap();
    assert_eq!(
        k.experience("sim-0").unwrap(),
        "tenon/lab-3/experience/sim-0"
    );
    assert_eq!(k.experience_all(), "tenon/lab-3/experience/*");
    assert_eq!(k.weights(Skill::Insertion), "tenon/lab-3/weights/insertion");
    assert_eq!(k.control(), "tenon/lab-3/control");
    assert_eq!(k.alive_actor("r2").unwrap(), "tenon/lab-3/alive/actor/r2");
    assert!(Keys::new("a/b").is_err());
    assert!(Keys::new("*").is_err());
    assert!(Keys::new("").is_err());
    assert!(k.experience("x$").is_err());
    assert_eq!("search".parse::<Skill>().unwrap(), Skill::Search);
    assert!("Search".parse::<Skill>().is_err());
}
