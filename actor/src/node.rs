//! One robot's actor over Zenoh (Algorithm 1 as a process): it follows the learner's
//! `control` (stage, ε, stop) and `weights`, runs episodes on its robot, and publishes their
//! experience chunks (reliably: congestion control Block) and episode metrics. Its liveliness
//! token `alive/actor/<id>` tells the learner it is there.
//!
//! The newest weights are taken at each episode's start (Algorithm 1); a late joiner asks the
//! learner's queryables for the newest weights and control instead of waiting for the next
//! publication. The stop signal, or the caller's stop flag, ends the loop after the current
//! episode, whose chunks are all published first.
//!
//! Completed episodes go through the [`Outbox`]: kept (on disk, with a spool directory) until
//! the learner's receipt on `ack/<actor>` says a checkpoint holds them, re-sent until it has
//! them and whenever a learner appears (`alive/learner`). At the end the actor waits up to
//! `linger` for the learner to have everything it sent.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use bus::zenoh::Wait;
use bus::zenoh::handlers::{FifoChannel, FifoChannelHandler};
use bus::zenoh::pubsub::Subscriber;
use bus::zenoh::sample::Sample;
use bus::{BusError, Session, zerr};
use protocol::codec;
use protocol::rng::SplitMix64;
use protocol::wire::{Control, EpisodeMetrics, Keys, SCHEMA_VERSION, WeightsMessage};
use protocol::{Robot, RobotError};
use skills::network::QNetwork;
use skills::{EpisodeError, EpisodeOutcome, Override, SkillFlags, SkillSettings};

use crate::curriculum::{STAGE_NAMES, SearchInPlace, SkillParams, stage};
use crate::outbox::{Outbox, OutboxConfig, OutboxError, OutboxStats};
use crate::{ChunkError, EpsilonGreedy, chunk_episode};

/// How one actor runs.
#[derive(Clone, Debug)]
pub struct NodeConfig {
    pub run: String,
    /// This actor's id (its experience key and liveliness token).
    pub actor: String,
    pub seed: u64,
    /// Steps per experience chunk.
    pub chunk_len: usize,
    /// What the paper leaves open in the skills (Rd, the moment's reference point): the
    /// actor's own, used where the learner's weights say nothing of their settings.
    pub skill_params: SkillParams,
    /// Take the skill's settings from the learner's weights (their `SkillMetadata`), these
    /// flags over them, each flag that differs reported; the moment's reference point stays
    /// `skill_params`' (the robot's own). `None`: `skill_params` always.
    pub skill_flags: Option<SkillFlags>,
    /// How long to wait for a learner before giving up.
    pub wait_for_learner: Duration,
    /// Stop after this many episodes of this actor (None: until the learner says stop).
    pub max_episodes: Option<u64>,
    /// Before each episode, wait until the learner has counted this actor's episodes and
    /// published the weights trained on them (the learner's `lockstep`): one actor and one
    /// learner then alternate as the paper's two threads did, reproducibly.
    pub lockstep: bool,
    /// Insertion episodes start where this search skill, run greedily, leaves the peg.
    pub search_in_place: Option<SearchInPlace>,
    /// Where completed episodes wait for the learner's receipts, and how they are re-sent.
    pub outbox: OutboxConfig,
    /// At the end, how long to wait for the learner to have every episode sent.
    pub linger: Duration,
}

impl NodeConfig {
    pub fn new(run: &str, actor: &str, seed: u64) -> Self {
        Self {
            run: run.to_string(),
            actor: actor.to_string(),
            seed,
            chunk_len: 40,
            skill_params: SkillParams::default(),
            skill_flags: None,
            wait_for_learner: Duration::from_secs(30),
            max_episodes: None,
            lockstep: false,
            search_in_place: None,
            outbox: OutboxConfig::default(),
            linger: Duration::from_secs(5),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("bad run or actor name: {0}")]
    Wire(#[from] protocol::wire::WireError),
    #[error("no learner answered within {0:?} (is `tenon learner` running on that endpoint?)")]
    NoLearner(Duration),
    #[error("the learner names stage {0:?}, which this actor does not know ({STAGE_NAMES})")]
    UnknownStage(String),
    #[error("robot: {0}")]
    Robot(#[from] RobotError),
    #[error("episode: {0}")]
    Episode(#[from] EpisodeError),
    #[error("chunking: {0}")]
    Chunk(#[from] ChunkError),
    #[error(transparent)]
    Outbox(#[from] OutboxError),
    #[error("the skill settings: {0}")]
    Settings(String),
}

/// What an actor did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ActorReport {
    pub episodes: u64,
    pub successes: u64,
    pub chunks: u64,
    /// Weight messages that failed validation or did not fit, ignored.
    pub bad_weights: u64,
    /// Insertion episodes that started where the greedy search succeeded, and those whose
    /// search failed and that started from the simulator's placement instead.
    pub handovers: u64,
    pub search_failures: u64,
    /// Episodes that ended on a failed cycle of the robot's link (`RobotError::Link`): kept
    /// out of the experience, reported in the episode metrics, and the next episode begun.
    pub failed_episodes: u64,
    /// The ids of the episodes completed and published, in order.
    pub completed: Vec<u64>,
    /// What the outbox did (re-sent, received, durable, recovered from the spool).
    pub outbox: OutboxStats,
    /// Episodes the learner had not said it received when the actor ended (kept in the
    /// spool, when there is one, for the next run).
    pub unreceived_at_exit: u64,
    /// Receipts that failed to decode or validate, or named another actor: ignored.
    pub bad_acks: u64,
    /// The skill settings of the last episode, where they came from the learner's weights
    /// (`NodeConfig::skill_flags`), and the flags given that overrode them.
    pub settings: Option<SkillSettings>,
    pub overrides: Vec<Override>,
}

type Fifo = Subscriber<FifoChannelHandler<Sample>>;

/// The newest valid control and weights seen.
struct Follow {
    control: Option<Control>,
    weights: Option<(u64, protocol::Skill, QNetwork)>,
    /// The settings the held weights' skill file says it is trained with.
    settings: Option<SkillSettings>,
    bad_weights: u64,
    /// A learner appeared since the last weights were taken: the next valid weights count
    /// whatever their version. A learner restarted from its checkpoint numbers its weights from
    /// the checkpoint's version, one restarted afresh from 1: both below what the actor held,
    /// which newer-only would ignore until the new learner had caught up with the old count.
    any_version: bool,
}

impl Follow {
    fn take_control(&mut self, bytes: &[u8]) {
        match codec::decode::<Control>(bytes)
            .map_err(|e| e.to_string())
            .and_then(|c| {
                c.validate().map_err(|e| e.to_string())?;
                Ok(c)
            }) {
            Ok(c) => self.control = Some(c),
            Err(e) => tracing::warn!(error = %e, "control message ignored"),
        }
    }

    fn take_weights(&mut self, bytes: &[u8]) {
        let msg = match codec::decode::<WeightsMessage>(bytes) {
            Ok(m) => m,
            Err(e) => {
                self.bad_weights += 1;
                tracing::warn!(error = %e, "undecodable weights ignored");
                return;
            }
        };
        if let Err(e) = msg.validate() {
            self.bad_weights += 1;
            tracing::warn!(error = %e, "invalid weights ignored");
            return;
        }
        if !self.any_version
            && self
                .weights
                .as_ref()
                .is_some_and(|(v, skill, _)| *skill == msg.skill && *v >= msg.version)
        {
            return;
        }
        let metadata = match QNetwork::read_metadata(&msg.safetensors) {
            Ok(m) => m,
            Err(e) => {
                self.bad_weights += 1;
                tracing::warn!(error = %e, "weights whose metadata does not read ignored");
                return;
            }
        };
        match QNetwork::from_safetensors(msg.shape, &msg.safetensors) {
            Ok(net) => {
                if let Some((v, skill, _)) = &self.weights
                    && *skill == msg.skill
                    && *v > msg.version
                {
                    tracing::info!(
                        held = *v,
                        taken = msg.version,
                        "weights of a restarted learner taken in place of the newer-numbered ones held"
                    );
                }
                self.any_version = false;
                self.weights = Some((msg.version, msg.skill, net));
                self.settings = metadata.map(|m| m.settings);
            }
            Err(e) => {
                self.bad_weights += 1;
                tracing::warn!(error = %e, "weights that do not load ignored");
            }
        }
    }

    fn drain(&mut self, control: &Fifo, weights: &Fifo) {
        while let Ok(Some(s)) = control.try_recv() {
            self.take_control(&s.payload().to_bytes());
        }
        while let Ok(Some(s)) = weights.try_recv() {
            self.take_weights(&s.payload().to_bytes());
        }
    }
}

/// The outbox and what feeds it: the learner's receipts and its liveliness.
struct Delivery<'a> {
    outbox: Outbox,
    acks: Fifo,
    learner_alive: Fifo,
    experience: bus::zenoh::pubsub::Publisher<'a>,
    actor: String,
    bad_acks: u64,
    /// A learner's token appeared since the actor's loop last looked.
    learner_appeared: bool,
}

impl Delivery<'_> {
    /// Takes receipts and learner appearances, then sends what is due.
    fn service(&mut self) -> Result<(), NodeError> {
        while let Ok(Some(s)) = self.learner_alive.try_recv() {
            if s.kind() == bus::zenoh::sample::SampleKind::Put {
                tracing::info!("a learner is in view: sending every episode not yet durable");
                self.outbox.learner_appeared();
                self.learner_appeared = true;
            } else {
                tracing::warn!("the learner left: episodes wait in the outbox");
            }
        }
        while let Ok(Some(s)) = self.acks.try_recv() {
            match codec::decode::<protocol::wire::Ack>(&s.payload().to_bytes()) {
                Ok(a) if a.validate().is_ok() && a.actor == self.actor => self.outbox.take_ack(&a),
                Ok(a) => {
                    self.bad_acks += 1;
                    tracing::warn!(actor = %a.actor, "receipt not for this actor, or invalid: ignored");
                }
                Err(e) => {
                    self.bad_acks += 1;
                    tracing::warn!(error = %e, "undecodable receipt ignored");
                }
            }
        }
        for chunks in self.outbox.due(Instant::now()) {
            for c in chunks {
                bus::put_bin(&self.experience, c)?;
            }
        }
        Ok(())
    }
}

/// Episode ids start from the wall clock in microseconds, so an actor restarted under the
/// same id never repeats an id the learner has seen (it would refuse them as stale).
fn first_episode_id() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// The actor's links to the learner: its receipts, control, weights and metrics, and what it
/// last took from them.
struct Links<'a> {
    session: &'a Session,
    keys: Keys,
    delivery: Delivery<'a>,
    control: Fifo,
    weights: Fifo,
    metrics: bus::zenoh::pubsub::Publisher<'a>,
    follow: Follow,
}

impl<'a> Links<'a> {
    /// Declares the actor's publishers and subscribers (its liveliness token is the caller's).
    fn open(session: &'a Session, keys: Keys, config: &NodeConfig) -> Result<Self, NodeError> {
        let experience = bus::reliable_publisher(session, keys.experience(&config.actor)?)?;
        let metrics = bus::reliable_publisher(session, keys.metrics_episode())?;
        let delivery = Delivery {
            outbox: Outbox::open(config.outbox.clone(), &config.actor)?,
            acks: session
                .declare_subscriber(keys.ack(&config.actor)?)
                .with(FifoChannel::new(1024))
                .wait()
                .map_err(zerr("declaring the receipt subscriber"))?,
            learner_alive: session
                .liveliness()
                .declare_subscriber(keys.alive_learner())
                .history(true)
                .with(FifoChannel::new(64))
                .wait()
                .map_err(zerr("declaring the learner's liveliness subscriber"))?,
            experience,
            actor: config.actor.clone(),
            bad_acks: 0,
            learner_appeared: false,
        };
        let control = session
            .declare_subscriber(keys.control())
            .with(FifoChannel::new(256))
            .wait()
            .map_err(zerr("declaring the control subscriber"))?;
        let weights = session
            .declare_subscriber(keys.weights_all())
            .with(FifoChannel::new(64))
            .wait()
            .map_err(zerr("declaring the weights subscriber"))?;
        Ok(Self {
            session,
            keys,
            delivery,
            control,
            weights,
            metrics,
            follow: Follow {
                control: None,
                weights: None,
                settings: None,
                bad_weights: 0,
                any_version: false,
            },
        })
    }

    /// The newest value of `key` from its queryable, if one answers within 300 ms.
    fn ask(&self, key: &str) -> Result<Option<Vec<u8>>, NodeError> {
        Ok(bus::get_raw(self.session, key, Duration::from_millis(300))?)
    }

    /// Waits for the learner's control, asking for it as a late joiner would; false when
    /// `stop` came first.
    fn wait_for_control(
        &mut self,
        config: &NodeConfig,
        stop: &AtomicBool,
        start: Instant,
    ) -> Result<bool, NodeError> {
        while self.follow.control.is_none() {
            if stop.load(Ordering::Relaxed) {
                return Ok(false);
            }
            if start.elapsed() > config.wait_for_learner {
                return Err(NodeError::NoLearner(config.wait_for_learner));
            }
            self.follow.drain(&self.control, &self.weights);
            if self.follow.control.is_none()
                && let Some(bytes) = self.ask(&self.keys.control())?
            {
                self.follow.take_control(&bytes);
            }
        }
        Ok(true)
    }

    /// Receipts, control and weights taken; after a learner appeared, its newest weights asked
    /// for at once (whatever the old learner sent has been drained first: from here on the
    /// weights are the new learner's).
    fn take_news(&mut self) -> Result<(), NodeError> {
        self.delivery.service()?;
        self.follow.drain(&self.control, &self.weights);
        if std::mem::take(&mut self.delivery.learner_appeared) {
            self.follow.any_version = true;
            if let Some(skill) = self.follow.weights.as_ref().map(|w| w.1)
                && let Some(bytes) = self.ask(&self.keys.weights(skill))?
            {
                self.follow.take_weights(&bytes);
            }
        }
        Ok(())
    }

    /// At the end, gives the learner up to `linger` to say it has what was sent (and, at a
    /// stage's end, that its last checkpoints hold it); then forgets what a finished stage's
    /// learner never received, or leaves it in the spool for the next run.
    fn linger(
        &mut self,
        report: &mut ActorReport,
        config: &NodeConfig,
        stage_over: bool,
    ) -> Result<(), NodeError> {
        let outbox = |d: &Delivery| (d.outbox.unreceived(), d.outbox.is_empty());
        let end = Instant::now();
        loop {
            let (unreceived, empty) = outbox(&self.delivery);
            if !(unreceived > 0 || (stage_over && !empty)) || end.elapsed() >= config.linger {
                break;
            }
            self.delivery.service()?;
            std::thread::sleep(Duration::from_millis(1));
        }
        report.unreceived_at_exit = self.delivery.outbox.unreceived() as u64;
        if stage_over && report.unreceived_at_exit > 0 {
            let n = self.delivery.outbox.discard_unreceived();
            tracing::info!(
                episodes = n,
                "episodes finished after the learner ended the stage: forgotten, not kept for the next stage"
            );
        } else if report.unreceived_at_exit > 0 {
            tracing::warn!(
                episodes = report.unreceived_at_exit,
                spool = ?config.outbox.spool,
                "episodes the learner has not acknowledged (a spool keeps them for the next run)"
            );
        }
        report.bad_weights = self.follow.bad_weights;
        report.outbox = self.delivery.outbox.stats.clone();
        report.bad_acks = self.delivery.bad_acks;
        Ok(())
    }
}

/// What one turn of the actor's loop decided.
enum Turn {
    /// Go round again (an episode ran, or the actor waits).
    Again,
    /// The loop is over; `stage_over`: the learner said stop.
    End { stage_over: bool },
}

/// The actor's own state across its episodes.
struct Episodes {
    rng: SplitMix64,
    report: ActorReport,
    episode_id: u64,
    policy: Option<EpsilonGreedy>,
    /// (the control's episode count, this actor's episodes when that count was first seen):
    /// the episodes this actor finished since are not in the count yet, as far as it knows.
    counted: (u64, u64),
    paused: bool,
}

impl Episodes {
    /// One turn: the news taken, then the episode the control allows, or a wait.
    fn turn<R: Robot + ?Sized>(
        &mut self,
        links: &mut Links,
        robot: &mut R,
        (config, stop, start): (&NodeConfig, &AtomicBool, Instant),
    ) -> Result<Turn, NodeError> {
        links.take_news()?;
        let Some(control) = links.follow.control.clone() else {
            return Ok(Turn::End { stage_over: false });
        };
        if control.episodes != self.counted.0 {
            self.counted = (control.episodes, self.report.episodes);
        }
        if control.stop || stop.load(Ordering::Relaxed) {
            return Ok(Turn::End {
                stage_over: control.stop,
            });
        }
        if config
            .max_episodes
            .is_some_and(|m| self.report.episodes >= m)
        {
            return Ok(Turn::End { stage_over: false });
        }
        let params = self.params(config, links.follow.settings.as_ref())?;
        let st = stage(&control.stage, &params)
            .ok_or_else(|| NodeError::UnknownStage(control.stage.clone()))?;
        let have_weights = links.follow.weights.as_ref().is_some_and(|(_, skill, n)| {
            *skill == control.skill && n.shape().actions as usize == st.spec.actions()
        });
        if !have_weights {
            links.follow.weights = None;
            if let Some(bytes) = links.ask(&links.keys.weights(control.skill))? {
                links.follow.take_weights(&bytes);
            }
            if start.elapsed() > config.wait_for_learner && links.follow.weights.is_none() {
                return Err(NodeError::NoLearner(config.wait_for_learner));
            }
            return Ok(Turn::Again);
        }
        let Some((version, _, net)) = links.follow.weights.clone() else {
            return Ok(Turn::Again);
        };
        if self.held(links, config, &control, version) {
            std::thread::sleep(Duration::from_micros(200));
            return Ok(Turn::Again);
        }
        self.episode(links, robot, config, (&control, &st, version, net))?;
        Ok(Turn::Again)
    }

    /// The skills' parameters for the next episode: with `skill_flags`, the learner's settings
    /// (`learned`, from its weights) with the flags over them, a change of settings logged with
    /// the flags that override them; otherwise, or where the weights say nothing, the actor's
    /// own.
    fn params(
        &mut self,
        config: &NodeConfig,
        learned: Option<&SkillSettings>,
    ) -> Result<SkillParams, NodeError> {
        let (Some(flags), Some(learned)) = (&config.skill_flags, learned) else {
            return Ok(config.skill_params);
        };
        let (settings, overrides) = flags.over(learned).map_err(NodeError::Settings)?;
        if self.report.settings != Some(settings) {
            tracing::info!(?settings, "skill settings from the learner's weights");
            for o in &overrides {
                tracing::warn!("{}", o.line());
            }
            self.report.settings = Some(settings);
            self.report.overrides = overrides;
        }
        Ok(settings.params(config.skill_params.moment_reference_m))
    }

    /// Whether the next episode must wait: for the learner's turn (lockstep), for the episodes
    /// the learner allows (samples per insert), or for room in the outbox.
    fn held(
        &mut self,
        links: &mut Links,
        config: &NodeConfig,
        control: &Control,
        version: u64,
    ) -> bool {
        let held = if config.lockstep {
            control.episodes < self.report.episodes || version < control.weight_version
        } else {
            let finished = control.episodes + (self.report.episodes - self.counted.1);
            finished >= control.episodes_allowed
        };
        let outbox = &mut links.delivery.outbox;
        let full = outbox.is_full();
        if full && !self.paused {
            outbox.stats.pauses += 1;
            tracing::warn!(
                held = outbox.len(),
                bound = outbox.config().max_episodes,
                "outbox full: pausing until the learner acknowledges episodes"
            );
        } else if !full && self.paused {
            tracing::info!("outbox has room again: resuming");
        }
        self.paused = full;
        held || full
    }

    /// Runs one episode of the stage with the weights `net` (version `version`), keeps it in
    /// the outbox and publishes its metrics; an episode that ended on a failed cycle is only
    /// reported.
    fn episode<R: Robot + ?Sized>(
        &mut self,
        links: &mut Links,
        robot: &mut R,
        config: &NodeConfig,
        (control, st, version, net): (&Control, &crate::curriculum::Stage, u64, QNetwork),
    ) -> Result<(), NodeError> {
        let rng = &mut self.rng;
        let p = self.policy.get_or_insert_with(|| {
            EpsilonGreedy::new(
                net.clone(),
                control.epsilon as f64,
                rng.next_u64(),
                config.chunk_len,
            )
        });
        p.update(net, control.epsilon as f64);
        let episode_id = self.episode_id;
        // This episode's metrics from its steps, reward, success and duration.
        let metrics_of = |steps: u32, reward: f64, success: bool, duration_s: f64| EpisodeMetrics {
            schema: SCHEMA_VERSION,
            actor: config.actor.clone(),
            episode: episode_id,
            skill: control.skill,
            stage: control.stage.clone(),
            epsilon: control.epsilon,
            steps,
            reward,
            success,
            duration_s,
            weight_version: version,
            greedy: control.epsilon == 0.0,
            failed_cycle: false,
        };
        let ep = match st.run(robot, config.search_in_place.as_ref(), p, &mut self.rng) {
            Ok(ep) => ep,
            // A failed cycle: the robot gave no valid samples in time. Nothing of the
            // episode is trained on; it is reported, and the next episode starts with a reset.
            Err(skills::EpisodeError::Robot(protocol::RobotError::Link(why))) => {
                tracing::warn!(episode = episode_id, %why, "episode ended on a failed cycle: not published as experience");
                self.report.failed_episodes += 1;
                let m = EpisodeMetrics {
                    failed_cycle: true,
                    ..metrics_of(0, 0.0, false, 0.0)
                };
                bus::put_json(&links.metrics, &m)?;
                self.episode_id += 1;
                return Ok(());
            }
            Err(e) => return Err(e.into()),
        };
        let report = &mut self.report;
        if let Some(handed) = ep.handed_over {
            report.handovers += handed as u64;
            report.search_failures += !handed as u64;
        }
        let rec = ep.record;
        let chunks = chunk_episode(
            &rec,
            p.chunk_states(),
            &config.actor,
            episode_id,
            version,
            config.chunk_len,
        )?;
        report.chunks += chunks.len() as u64;
        links.delivery.outbox.add(episode_id, chunks)?;
        // Logged once the outbox (its spool) holds the episode and before anything is sent:
        // every episode the learner can receive was logged here first, or recovered from a
        // spool (logged there), which is what an accounting of a run counts.
        tracing::debug!(
            episode = episode_id,
            steps = rec.steps.len(),
            weights = version,
            "episode completed"
        );
        links.delivery.service()?;
        report.completed.push(episode_id);
        let success = rec.outcome == EpisodeOutcome::Success;
        let m = metrics_of(rec.steps.len() as u32, rec.reward, success, rec.duration_s);
        bus::put_json(&links.metrics, &m)?;
        report.episodes += 1;
        report.successes += success as u64;
        self.episode_id += 1;
        Ok(())
    }
}

/// Runs episodes on `robot` until the learner's stop, `stop`, or `max_episodes`.
pub fn run_actor<R: Robot + ?Sized>(
    session: &Session,
    robot: &mut R,
    config: &NodeConfig,
    stop: &AtomicBool,
) -> Result<ActorReport, NodeError> {
    let keys = Keys::new(&config.run)?;
    let _token = session
        .liveliness()
        .declare_token(keys.alive_actor(&config.actor)?)
        .wait()
        .map_err(zerr("declaring the actor's token"))?;
    let mut links = Links::open(session, keys, config)?;
    // A late joiner asks for what it missed.
    let start = Instant::now();
    if !links.wait_for_control(config, stop, start)? {
        return Ok(ActorReport::default());
    }
    let mut episodes = Episodes {
        rng: SplitMix64::new(config.seed, 0xac70),
        report: ActorReport::default(),
        episode_id: first_episode_id(),
        policy: None,
        counted: (u64::MAX, 0),
        paused: false,
    };
    let stage_over = loop {
        if let Turn::End { stage_over } = episodes.turn(&mut links, robot, (config, stop, start))? {
            break stage_over;
        }
    };
    links.linger(&mut episodes.report, config, stage_over)?;
    Ok(episodes.report)
}
