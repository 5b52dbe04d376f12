//! `tenon bench transport`: experience ingest from 8 actor sessions into the learner's replay
//! pool over loopback TCP, and the latency from publishing weights to all 8 actors holding
//! them (decoded, checksummed and loaded into the acting network).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use bus::Endpoints;
use learner::service::{LearnerService, ServiceConfig};
use protocol::Skill;
use protocol::rng::SplitMix64;
use protocol::wire::{
    ExperienceChunk, Keys, NetworkShape, OBSERVATION_DIM, SCHEMA_VERSION, WeightsMessage, WireStep,
};
use serde::Serialize;
use skills::network::QNetwork;

#[derive(Serialize)]
pub struct TransportReport {
    pub bench: &'static str,
    pub actors: usize,
    pub episodes_per_actor: usize,
    pub steps_per_episode: usize,
    pub chunk_steps: usize,
    /// Steps taken into the pool per second, from the first chunk sent to the last one taken.
    pub ingest_steps_per_s: f64,
    pub ingest_chunks_per_s: f64,
    /// Payloads refused (must be 0: every chunk is valid).
    pub refused: u64,
    pub weights_rounds: usize,
    pub weights_bytes: usize,
    pub weights_latency_ms_p50: f64,
    pub weights_latency_ms_p99: f64,
    pub weights_latency_ms_max: f64,
}

/// Synthetic but valid episodes: random states, actions and the paper's end-of-episode reward.
fn episode_chunks(
    actor: &str,
    episode: u64,
    steps: usize,
    chunk: usize,
    rng: &mut SplitMix64,
) -> Vec<ExperienceChunk> {
    let shape = NetworkShape::paper(Skill::Search);
    let state_len = shape.state_len();
    let mut out = Vec::new();
    let mut start = 0;
    let mut index = 0u32;
    while start < steps {
        let n = chunk.min(steps - start);
        let wire: Vec<WireStep> = (0..n)
            .map(|i| {
                let last = start + i + 1 == steps;
                WireStep {
                    observation: std::array::from_fn::<f32, OBSERVATION_DIM, _>(|_| {
                        rng.symmetric(1.0) as f32
                    }),
                    action: rng.below(shape.actions as usize) as u8,
                    reward: if last { 0.5 } else { 0.0 },
                    done: last,
                }
            })
            .collect();
        out.push(ExperienceChunk {
            schema: SCHEMA_VERSION,
            actor: actor.to_string(),
            episode,
            chunk: index,
            weight_version: 1,
            skill: Skill::Search,
            final_observation: [0.0; OBSERVATION_DIM],
            lstm_state: vec![0.0; state_len],
            steps: wire,
        });
        start += n;
        index += 1;
    }
    out
}

/// Per actor session: (weights version, when it was loaded).
type Held = Mutex<Vec<(u64, Instant)>>;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// What the ingest measured: steps taken into the pool, chunks sent, seconds from the first
/// send to the last chunk in, chunks refused.
struct Ingest {
    taken: u64,
    chunks: u64,
    secs: f64,
    refused: u64,
}

/// Experience from `actors` sessions of their own into the learner's pool, and the actors'
/// sessions, which the weights' timing reuses.
fn ingest(
    session: &bus::Session,
    (ep, cfg): (&str, ServiceConfig),
    (actors, episodes, steps, chunk): (usize, usize, usize, usize),
) -> Result<(Ingest, Vec<bus::Session>)> {
    let keys = Keys::new("bench")?;
    let init = QNetwork::random(cfg.shape, 1)?.to_flat();
    let mut svc = LearnerService::start(session, cfg, init)?;

    // Actor sessions, each with its chunks ready before the clock starts.
    let go = Arc::new(Barrier::new(actors + 1));
    let t0: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let mut handles = Vec::new();
    let mut total_chunks = 0u64;
    let mut actor_sessions = Vec::new();
    for a in 0..actors {
        let s = bus::open(&Endpoints::connect(ep))?;
        let id = format!("bench-{a}");
        let publisher = bus::reliable_publisher(&s, keys.experience(&id)?)?;
        bus::wait_matching(&publisher, Duration::from_secs(20))?;
        let mut rng = SplitMix64::new(a as u64, 0xbe7c);
        let payloads: Vec<Vec<u8>> = (0..episodes)
            .flat_map(|e| episode_chunks(&id, e as u64 + 1, steps, chunk, &mut rng))
            .map(|c| protocol::codec::encode(&c))
            .collect::<Result<_, _>>()?;
        total_chunks += payloads.len() as u64;
        let go = go.clone();
        let t0 = t0.clone();
        handles.push(std::thread::spawn(move || -> Result<()> {
            go.wait();
            if let Ok(mut g) = t0.lock() {
                g.get_or_insert_with(Instant::now);
            }
            for p in payloads {
                bus::put_raw(&publisher, p)?;
            }
            Ok(())
        }));
        actor_sessions.push(s);
    }
    go.wait();
    let deadline = Instant::now() + Duration::from_secs(120);
    while svc.received() < total_chunks {
        svc.poll(Duration::from_millis(1))?;
        if Instant::now() > deadline {
            bail!(
                "only {} of {total_chunks} chunks arrived within 120 s",
                svc.received()
            );
        }
    }
    let end = Instant::now();
    for h in handles {
        h.join()
            .map_err(|_| anyhow::anyhow!("a sender panicked"))??;
    }
    let start = t0
        .lock()
        .ok()
        .and_then(|g| *g)
        .context("no sender started")?;
    let secs = (end - start).as_secs_f64().max(1e-9);
    let refused = svc.refusals().total();
    let taken = svc.pool().inserted_steps();
    drop(svc);

    let measured = Ingest {
        taken,
        chunks: total_chunks,
        secs,
        refused,
    };
    Ok((measured, actor_sessions))
}

/// The latency from publishing weights to every actor session holding them decoded, checked
/// and loaded, `rounds` times (ms, sorted); and the weights' size in bytes.
fn weights_latency(
    session: &bus::Session,
    actor_sessions: &[bus::Session],
    rounds: usize,
) -> Result<(Vec<f64>, usize)> {
    let keys = Keys::new("bench")?;
    let actors = actor_sessions.len();
    let shape = NetworkShape::paper(Skill::Insertion);
    let publisher = bus::reliable_publisher(session, keys.weights(Skill::Insertion))?;
    let held: Arc<Vec<Held>> = Arc::new((0..actors).map(|_| Mutex::new(Vec::new())).collect());
    let failed = Arc::new(AtomicBool::new(false));
    let mut subs = Vec::new();
    for (a, s) in actor_sessions.iter().enumerate() {
        let held = held.clone();
        let failed = failed.clone();
        let sub = bus::on_sample(s, keys.weights(Skill::Insertion), move |payload| {
            let ok = protocol::codec::decode::<WeightsMessage>(payload)
                .ok()
                .filter(|m| m.validate().is_ok())
                .and_then(|m| {
                    QNetwork::from_safetensors(m.shape, &m.safetensors)
                        .ok()
                        .map(|_| m.version)
                });
            match ok {
                Some(v) => {
                    if let Ok(mut g) = held[a].lock() {
                        g.push((v, Instant::now()));
                    }
                }
                None => failed.store(true, Ordering::Relaxed),
            }
        })?;
        subs.push(sub);
    }
    let net = QNetwork::random(shape, 2)?;
    let bytes = net.to_safetensors()?;
    let weights_bytes = bytes.len();
    let deadline = Instant::now() + Duration::from_secs(20);
    // Every subscriber must hold a warm-up version before timing starts.
    let mut version = 0u64;
    loop {
        version += 1;
        bus::put_bin(
            &publisher,
            &WeightsMessage::new(Skill::Insertion, version, shape, bytes.clone()),
        )?;
        std::thread::sleep(Duration::from_millis(20));
        if held
            .iter()
            .all(|h| h.lock().map(|g| !g.is_empty()).unwrap_or(false))
        {
            break;
        }
        if Instant::now() > deadline {
            bail!("not every actor session subscribed to weights within 20 s");
        }
    }
    let mut latencies = Vec::with_capacity(rounds);
    for _ in 0..rounds {
        version += 1;
        let msg = WeightsMessage::new(Skill::Insertion, version, shape, bytes.clone());
        let sent = Instant::now();
        bus::put_bin(&publisher, &msg)?;
        let deadline = sent + Duration::from_secs(5);
        let last = loop {
            let times: Vec<Option<Instant>> = held
                .iter()
                .map(|h| {
                    h.lock()
                        .ok()
                        .and_then(|g| g.iter().find(|(v, _)| *v == version).map(|(_, t)| *t))
                })
                .collect();
            if times.iter().all(|t| t.is_some()) {
                break times.into_iter().flatten().max();
            }
            if Instant::now() > deadline {
                bail!("weights version {version} did not reach every actor within 5 s");
            }
            std::hint::spin_loop();
        };
        if let Some(t) = last {
            latencies.push((t - sent).as_secs_f64() * 1e3);
        }
    }
    if failed.load(Ordering::Relaxed) {
        bail!("an actor session could not load published weights");
    }
    latencies.sort_by(f64::total_cmp);
    Ok((latencies, weights_bytes))
}

pub fn run(actors: usize, episodes: usize, rounds: usize) -> Result<TransportReport> {
    if actors == 0 || actors > 64 || episodes == 0 || rounds == 0 {
        bail!("--actors must be 1 to 64, --episodes and --rounds at least 1");
    }
    let (steps, chunk) = (100usize, 40usize);
    let ep = bus::free_loopback_endpoint()?;
    let session = bus::open(&Endpoints::listen(&ep))?;
    let mut cfg = ServiceConfig::paper("bench", Skill::Search, "search-1mm");
    cfg.train.updates_per_episode = 0.0; // ingest only: no training competes for the core
    cfg.train.replay.max_pending_episodes = 4096;
    let (
        Ingest {
            taken,
            chunks: total_chunks,
            secs,
            refused,
        },
        actor_sessions,
    ) = ingest(&session, (&ep, cfg), (actors, episodes, steps, chunk))?;
    let (latencies, weights_bytes) = weights_latency(&session, &actor_sessions, rounds)?;
    Ok(TransportReport {
        bench: "transport",
        actors,
        episodes_per_actor: episodes,
        steps_per_episode: steps,
        chunk_steps: chunk,
        ingest_steps_per_s: taken as f64 / secs,
        ingest_chunks_per_s: total_chunks as f64 / secs,
        refused,
        weights_rounds: rounds,
        weights_bytes,
        weights_latency_ms_p50: percentile(&latencies, 0.5),
        weights_latency_ms_p99: percentile(&latencies, 0.99),
        weights_latency_ms_max: latencies.last().copied().unwrap_or(f64::NAN),
    })
}
