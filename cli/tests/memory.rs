//! The learner's credit assignment through the LSTM, before any robot: `tenon learner`, as
//! its own process, trained over loopback Zenoh by a test actor process on a task no
//! memoryless policy can solve, reaches ≥ 95 % greedy success; the same learner with the
//! LSTM's memory taken away (sequences of one step from a zero state, the actor resetting
//! its state every step: a feed-forward network) does not.
//!
//! The task: a cue of ±1 is shown at step 0 but, like the robot's readings, seen two steps
//! late (at step 2 only); a clock counts the steps. Only the last action pays: +1 for
//! action 0 after cue +1 or action 1 after cue −1, −1 otherwise (actions 2 and 3 never pay).
//!
//! The test actor is this test executable run again as a child process (role chosen by an
//! environment variable): it follows the learner's control (ε, stop) and newest weights in
//! lockstep as `tenon actor` does, publishes each episode as an experience chunk, and every
//! 10 episodes measures greedy success on 200 episodes of its own.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bus::Endpoints;
use bus::zenoh::Wait;
use bus::zenoh::handlers::FifoChannel;
use protocol::Skill;
use protocol::codec;
use protocol::rng::SplitMix64;
use protocol::wire::{Control, ExperienceChunk, Keys, SCHEMA_VERSION, WeightsMessage, WireStep};
use skills::network::{LstmState, QNetwork};

const ROLE: &str = "TENON_MEMORY_ACTOR";
const LEN: usize = 8;
const MAX_EPISODES: u64 = 800;

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn observe(cue: f32, t: usize) -> [f32; 7] {
    let mut o = [0.0; 7];
    if t == 2 {
        o[0] = cue;
    }
    o[1] = t as f32 / LEN as f32;
    o
}

/// One episode; `memory: false` clears the LSTM state before every step.
fn episode(
    net: &QNetwork,
    cue: f32,
    eps: f64,
    rng: &mut SplitMix64,
    memory: bool,
) -> (bool, Vec<WireStep>) {
    let shape = net.shape();
    let mut st = LstmState::zeros(&shape);
    let mut q = vec![0.0; shape.actions as usize];
    let mut steps = Vec::with_capacity(LEN);
    let mut ok = false;
    for t in 0..LEN {
        if !memory {
            st = LstmState::zeros(&shape);
        }
        let o = observe(cue, t);
        net.step(&mut st, &o, &mut q);
        let a = if rng.uniform() < eps {
            rng.below(q.len())
        } else {
            skills::network::argmax(&q)
        };
        let last = t + 1 == LEN;
        if last {
            ok = a == if cue > 0.0 { 0 } else { 1 };
        }
        steps.push(WireStep {
            observation: o,
            action: a as u8,
            reward: match (last, ok) {
                (false, _) => 0.0,
                (true, true) => 1.0,
                (true, false) => -1.0,
            },
            done: last,
        });
    }
    (ok, steps)
}

fn greedy_success(net: &QNetwork, rng: &mut SplitMix64, memory: bool) -> f64 {
    let ok = (0..200)
        .filter(|i| episode(net, if i % 2 == 0 { 1.0 } else { -1.0 }, 0.0, rng, memory).0)
        .count();
    ok as f64 / 200.0
}

/// The test actor's role: runs until the learner's stop, 95 % greedy success or
/// `MAX_EPISODES`, then prints `MEMORY-RESULT best <rate> episodes <n>`.
fn actor_role(endpoint: &str, memory: bool) {
    let session = bus::open(&Endpoints::connect(endpoint)).expect("actor session");
    let keys = Keys::new("mem").expect("keys");
    let _token = session
        .liveliness()
        .declare_token(keys.alive_actor("mem-0").expect("key"))
        .wait()
        .expect("token");
    let experience =
        bus::reliable_publisher(&session, keys.experience("mem-0").expect("key")).expect("pub");
    let control_sub = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(256))
        .wait()
        .expect("control sub");
    let weights_sub = session
        .declare_subscriber(keys.weights_all())
        .with(FifoChannel::new(64))
        .wait()
        .expect("weights sub");
    let mut control: Option<Control> = None;
    let mut weights: Option<(u64, QNetwork)> = None;
    let take_weights = |bytes: &[u8], weights: &mut Option<(u64, QNetwork)>| {
        if let Ok(m) = codec::decode::<WeightsMessage>(bytes)
            && m.validate().is_ok()
            && weights.as_ref().is_none_or(|(v, _)| m.version > *v)
            && let Ok(net) = QNetwork::from_safetensors(m.shape, &m.safetensors)
        {
            *weights = Some((m.version, net));
        }
    };
    let mut rng = SplitMix64::new(11, 3);
    let mut eval_rng = SplitMix64::new(12, 4);
    let (mut episodes, mut best) = (0u64, 0.0f64);
    let start = Instant::now();
    let mut id = 1u64;
    let mut history = Vec::new();
    while episodes < MAX_EPISODES && best < 0.95 {
        assert!(
            start.elapsed() < Duration::from_secs(240),
            "actor ran too long"
        );
        while let Ok(Some(s)) = control_sub.try_recv() {
            if let Ok(c) = codec::decode::<Control>(&s.payload().to_bytes()) {
                control = Some(c);
            }
        }
        while let Ok(Some(s)) = weights_sub.try_recv() {
            take_weights(&s.payload().to_bytes(), &mut weights);
        }
        if control.is_none()
            && let Ok(Some(b)) = bus::get_raw(&session, &keys.control(), Duration::from_millis(300))
        {
            control = codec::decode::<Control>(&b).ok();
        }
        if weights.is_none()
            && let Ok(Some(b)) = bus::get_raw(
                &session,
                &keys.weights(Skill::Search),
                Duration::from_millis(300),
            )
        {
            take_weights(&b, &mut weights);
        }
        let (Some(c), Some((version, net))) = (&control, &weights) else {
            continue;
        };
        if c.stop {
            break;
        }
        // Lockstep: the learner has counted this actor's episodes and published the weights
        // trained on them.
        if c.episodes < episodes || *version < c.weight_version {
            std::thread::sleep(Duration::from_micros(200));
            continue;
        }
        let cue = if rng.uniform() < 0.5 { 1.0 } else { -1.0 };
        let (_, steps) = episode(net, cue, c.epsilon as f64, &mut rng, memory);
        let shape = net.shape();
        let chunk = ExperienceChunk {
            schema: SCHEMA_VERSION,
            actor: "mem-0".into(),
            episode: id,
            chunk: 0,
            weight_version: *version,
            skill: Skill::Search,
            final_observation: observe(cue, LEN),
            lstm_state: vec![0.0; shape.state_len()],
            steps,
        };
        bus::put_bin(&experience, &chunk).expect("publish");
        id += 1;
        episodes += 1;
        if episodes % 10 == 0 {
            let rate = greedy_success(net, &mut eval_rng, memory);
            history.push(format!("{episodes}:v{version}:{rate}"));
            best = best.max(rate);
        }
    }
    eprintln!(
        "greedy success by episode and weight version: {}",
        history.join(" ")
    );
    println!("\nMEMORY-RESULT best {best} episodes {episodes}");
}

/// Starts `tenon learner` with the preset and a test actor process; returns the actor's
/// best greedy success and its episode count.
fn train(memory: bool) -> (f64, u64) {
    let dir = std::env::temp_dir().join(format!(
        "tenon-memory-{}-{}",
        std::process::id(),
        if memory { "lstm" } else { "ff" }
    ));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let preset = dir.join("learner.toml");
    // The in-process memory test's settings; without memory, single-step sequences from
    // zeros and a batch holding as many steps as the whole-episode one.
    let sequences = if memory {
        "sequence_length = 0\nbatch = 32\n"
    } else {
        "sequence_length = 1\nbatch = 256\n"
    };
    std::fs::write(
        &preset,
        format!(
            "gamma = 0.95\nlearning_rate = 3e-3\ntarget_period = 50\nupdates_per_episode = 2\n\
             publish_every = 2\nreplay_capacity_steps = 8000\nmin_episodes = 10\n\
             start_state = \"zero\"\nlockstep = true\n{sequences}"
        ),
    )
    .expect("write preset");
    let ep = bus::free_loopback_endpoint().expect("port");
    let ck = dir.join("learner.ckpt");
    let _ = std::fs::remove_file(&ck);
    let _learner = Proc(
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args([
                "learner", "--skill", "search", "--listen", &ep, "--run", "mem",
            ])
            .args([
                "--metrics-period-ms",
                "100",
                "--checkpoint-period-s",
                "3600",
            ])
            .arg("--config")
            .arg(&preset)
            .arg("--checkpoint")
            .arg(&ck)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start tenon learner"),
    );
    let exe = std::env::current_exe().expect("this test's executable");
    let actor = Command::new(exe)
        .args([
            "--exact",
            "memory_actor_role",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env(ROLE, format!("{ep} {}", if memory { "lstm" } else { "ff" }))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start the test actor");
    let out = actor.wait_with_output().expect("test actor's output");
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .find_map(|l| l.split("MEMORY-RESULT ").nth(1))
        .unwrap_or_else(|| panic!("the test actor reported nothing: {text}"));
    let mut w = line.split_whitespace();
    let best = w.nth(1).and_then(|v| v.parse().ok()).expect("best");
    let episodes = w.nth(1).and_then(|v| v.parse().ok()).expect("episodes");
    let _ = std::fs::remove_dir_all(&dir);
    (best, episodes)
}

/// The actor's role when run as the child process; a no-op as an ordinary test.
#[test]
fn memory_actor_role() {
    if let Ok(v) = std::env::var(ROLE) {
        let mut w = v.split_whitespace();
        let ep = w.next().expect("endpoint");
        let memory = w.next() != Some("ff");
        actor_role(ep, memory);
    }
}

#[test]
fn the_learner_over_zenoh_solves_a_memory_task_that_a_feed_forward_network_cannot() {
    let (with, e1) = train(true);
    let (without, e2) = train(false);
    eprintln!(
        "memory task over Zenoh, best greedy success: LSTM {with} ({e1} episodes), feed-forward {without} ({e2} episodes)"
    );
    assert!(with >= 0.95, "with the LSTM: greedy success {with}");
    assert!(without < 0.75, "feed-forward: greedy success {without}");
}
