//! The actor's outbox: every completed episode is kept until the learner says a checkpoint
//! holds it, and re-sent until the learner has it.
//!
//! An episode on a real arm costs seconds of a production cell; losing one to a learner
//! restart or a cut link is losing that time. So:
//! - an episode enters the outbox (and, with a spool directory, a checksummed file there,
//!   flushed to the disk) before its chunks are published;
//! - the learner's [`Ack`] marks it *received* (it is complete in the pool: no more
//!   re-sending) and later *durable* (two checkpoints hold it, the newest and the one kept
//!   before it: the outbox forgets it and deletes its file);
//! - an episode not received within `resend_after` of its sending is sent again; when a
//!   learner appears (its liveliness token: a restart, or a link restored), everything not
//!   durable is sent again, since that learner may have lost what it had not checkpointed;
//! - the learner refuses what it already has as duplicates (and acknowledges it again), so
//!   sending twice is harmless, and the pool takes episodes out of order;
//! - with a spool directory, an actor restarted under the same id and directory sends what
//!   its predecessor left: a SIGKILL loses no completed episode.
//!
//! Zenoh's own recovery (zenoh-ext's advanced publisher and subscriber: a publisher cache,
//! sequence numbers, miss detection) repairs samples a live subscriber missed. It does not
//! cover what this must: a learner that received an episode and crashed before checkpointing
//! it (the subscriber saw every sample), nor an actor that restarts (its cache was in memory).
//! The receipts name what the learner holds, durably; a home-made outbox over them is the
//! smaller mechanism that covers both.
//!
//! The bound: at most `max_episodes` episodes wait in the outbox. At the bound the actor
//! pauses (starts no episode) until receipts free room, and says so in its log: on a real
//! cell a paused robot costs less than experience thrown away.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use protocol::codec;
use protocol::wire::{Ack, ExperienceChunk};

/// The kind of a spool file (the `durable` crate's header).
pub const SPOOL_MAGIC: &[u8; 8] = b"TNSPOOL1";

/// How an outbox keeps and re-sends episodes.
#[derive(Clone, Debug)]
pub struct OutboxConfig {
    /// Where completed episodes are kept until durable (one file each); None keeps them in
    /// memory only (they survive a learner restart or a cut link, not an actor crash).
    pub spool: Option<PathBuf>,
    /// Episodes held at most; at the bound the actor pauses.
    pub max_episodes: usize,
    /// An episode sent and not received within this is sent again.
    pub resend_after: Duration,
}

impl Default for OutboxConfig {
    fn default() -> Self {
        Self {
            spool: None,
            max_episodes: 1000,
            resend_after: Duration::from_secs(5),
        }
    }
}

/// Counts of what the outbox did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct OutboxStats {
    /// Episodes taken in.
    pub added: u64,
    /// Episodes sent again (after a silence, or for a new learner).
    pub resent: u64,
    /// Episodes the learner said it received, and that a checkpoint holds.
    pub received: u64,
    pub durable: u64,
    /// Episodes found in the spool at start (left by an earlier run of this actor).
    pub recovered: u64,
    /// Spool files refused at start (damaged: set aside as `<file>.refused`).
    pub refused_files: u64,
    /// Times the outbox was full and the actor paused.
    pub pauses: u64,
    /// Episodes the learner refused for good (another skill's, invalid): forgotten.
    pub refused: u64,
    /// Episodes left when the learner ended the stage (sent after its end): forgotten.
    pub discarded: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum OutboxError {
    #[error("spool {path}: {why}")]
    Spool { path: String, why: String },
}

struct Entry {
    chunks: Vec<ExperienceChunk>,
    /// When it was last sent (None: not yet, or to be sent again now).
    sent: Option<Instant>,
    received: bool,
}

/// The episodes not yet durable at the learner.
pub struct Outbox {
    config: OutboxConfig,
    entries: BTreeMap<u64, Entry>,
    pub stats: OutboxStats,
}

impl Outbox {
    /// Opens the outbox, taking in what the spool holds (refusing damaged files: set aside,
    /// counted, logged).
    pub fn open(config: OutboxConfig, actor: &str) -> Result<Self, OutboxError> {
        let mut o = Self {
            config,
            entries: BTreeMap::new(),
            stats: OutboxStats::default(),
        };
        let Some(dir) = o.config.spool.clone() else {
            return Ok(o);
        };
        let fail = |why: String| OutboxError::Spool {
            path: dir.display().to_string(),
            why,
        };
        std::fs::create_dir_all(&dir).map_err(|e| fail(e.to_string()))?;
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map_err(|e| fail(e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "ep"))
            .collect();
        files.sort();
        for p in files {
            match read_spooled(&p, actor) {
                Ok((episode, chunks)) => {
                    o.entries.insert(
                        episode,
                        Entry {
                            chunks,
                            sent: None,
                            received: false,
                        },
                    );
                    o.stats.recovered += 1;
                    tracing::debug!(episode, "episode recovered from the spool");
                }
                Err(why) => {
                    o.stats.refused_files += 1;
                    let aside = p.with_extension("ep.refused");
                    tracing::warn!(file = %p.display(), %why, aside = %aside.display(), "spool file refused");
                    let _ = std::fs::rename(&p, &aside);
                }
            }
        }
        if o.stats.recovered > 0 {
            tracing::info!(
                episodes = o.stats.recovered,
                spool = %dir.display(),
                "episodes left by an earlier run of this actor: sending them"
            );
        }
        Ok(o)
    }

    fn file(&self, episode: u64) -> Option<PathBuf> {
        self.config
            .spool
            .as_ref()
            .map(|d| d.join(format!("{episode:020}.ep")))
    }

    /// Takes a completed episode in (to the spool first, flushed to the disk).
    pub fn add(&mut self, episode: u64, chunks: Vec<ExperienceChunk>) -> Result<(), OutboxError> {
        if let Some(path) = self.file(episode) {
            let fail = |why: String| OutboxError::Spool {
                path: path.display().to_string(),
                why,
            };
            let bytes = codec::encode_file(&chunks).map_err(|e| fail(e.to_string()))?;
            durable::write(&path, SPOOL_MAGIC, 1, &bytes).map_err(|e| fail(e.to_string()))?;
        }
        self.entries.insert(
            episode,
            Entry {
                chunks,
                sent: None,
                received: false,
            },
        );
        self.stats.added += 1;
        Ok(())
    }

    /// Takes a receipt (one already validated, for this actor).
    pub fn take_ack(&mut self, ack: &Ack) {
        for e in &ack.received {
            if let Some(entry) = self.entries.get_mut(e)
                && !entry.received
            {
                entry.received = true;
                self.stats.received += 1;
            }
        }
        for e in &ack.durable {
            if self.forget(*e) {
                self.stats.durable += 1;
            }
        }
        for e in &ack.refused {
            if self.forget(*e) {
                self.stats.refused += 1;
                tracing::warn!(
                    episode = e,
                    "the learner refuses this episode for good (another skill's, or invalid): forgotten"
                );
            }
        }
    }

    /// Drops an episode and its spool file; whether it was held.
    fn forget(&mut self, episode: u64) -> bool {
        if self.entries.remove(&episode).is_none() {
            return false;
        }
        if let Some(p) = self.file(episode)
            && let Err(err) = std::fs::remove_file(&p)
        {
            tracing::warn!(file = %p.display(), error = %err, "removing an episode's spool file");
        }
        true
    }

    /// The learner ended the stage: what it has not received was sent after its end and
    /// belongs to no stage; forgotten (and counted) rather than sent to the next stage's
    /// learner.
    pub fn discard_unreceived(&mut self) -> u64 {
        let late: Vec<u64> = self
            .entries
            .iter()
            .filter(|(_, e)| !e.received)
            .map(|(&id, _)| id)
            .collect();
        for id in &late {
            self.forget(*id);
            tracing::debug!(episode = id, "episode forgotten after the stage's end");
        }
        self.stats.discarded += late.len() as u64;
        late.len() as u64
    }

    /// A learner appeared (first seen, restarted, or back after a cut link): everything not
    /// durable goes again.
    pub fn learner_appeared(&mut self) {
        for entry in self.entries.values_mut() {
            if entry.sent.is_some() {
                self.stats.resent += 1;
            }
            entry.sent = None;
            entry.received = false;
        }
    }

    /// The episodes to send now, oldest first: never sent, or sent and not received within
    /// `resend_after`. Marks them sent at `now`.
    pub fn due(&mut self, now: Instant) -> Vec<&[ExperienceChunk]> {
        let after = self.config.resend_after;
        let mut out = Vec::new();
        for entry in self.entries.values_mut() {
            let due = match entry.sent {
                None => true,
                Some(t) => !entry.received && now.duration_since(t) >= after,
            };
            if due {
                if entry.sent.is_some() {
                    self.stats.resent += 1;
                }
                entry.sent = Some(now);
                out.push(entry.chunks.as_slice());
            }
        }
        out
    }

    /// Episodes held (not durable yet).
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Episodes held that the learner has not said it received.
    pub fn unreceived(&self) -> usize {
        self.entries.values().filter(|e| !e.received).count()
    }

    /// At the bound: the actor must pause.
    pub fn is_full(&self) -> bool {
        self.entries.len() >= self.config.max_episodes
    }

    pub fn config(&self) -> &OutboxConfig {
        &self.config
    }
}

/// Reads one spool file: checksummed, decoded, every chunk of this actor's one episode.
fn read_spooled(path: &Path, actor: &str) -> Result<(u64, Vec<ExperienceChunk>), String> {
    let (_, payload) = durable::read(path, SPOOL_MAGIC, codec::MAX_FILE_BYTES)?;
    let chunks: Vec<ExperienceChunk> = codec::decode_file(&payload).map_err(|e| e.to_string())?;
    let Some(first) = chunks.first() else {
        return Err("no chunks".into());
    };
    let episode = first.episode;
    if chunks
        .iter()
        .any(|c| c.episode != episode || c.actor != actor)
    {
        return Err(format!(
            "chunks of another episode or actor than {actor}'s episode {episode}"
        ));
    }
    Ok((episode, chunks))
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::wire::{SCHEMA_VERSION, WireStep};

    fn episode(actor: &str, id: u64) -> Vec<ExperienceChunk> {
        (0..2)
            .map(|c| ExperienceChunk {
                schema: SCHEMA_VERSION,
                actor: actor.into(),
                episode: id,
                chunk: c,
                weight_version: 1,
                skill: protocol::Skill::Search,
                final_observation: [0.0; protocol::wire::OBSERVATION_DIM],
                lstm_state: vec![0.0; 4],
                steps: vec![
                    WireStep {
                        observation: [0.5; protocol::wire::OBSERVATION_DIM],
                        action: 1,
                        reward: 0.0,
                        done: c == 1,
                    };
                    3
                ],
            })
            .collect()
    }

    fn ack(received: &[u64], durable: &[u64]) -> Ack {
        Ack {
            schema: SCHEMA_VERSION,
            actor: "a".into(),
            received: received.to_vec(),
            durable: durable.to_vec(),
            refused: Vec::new(),
        }
    }

    #[test]
    fn refused_and_late_episodes_are_forgotten_with_their_files() {
        let dir = spool("forget");
        let cfg = OutboxConfig {
            spool: Some(dir.clone()),
            ..Default::default()
        };
        let mut o = Outbox::open(cfg, "a").expect("open");
        for e in 1..=3 {
            o.add(e, episode("a", e)).expect("add");
        }
        let _ = o.due(Instant::now());
        o.take_ack(&Ack {
            refused: vec![1],
            ..ack(&[2], &[])
        });
        assert_eq!((o.len(), o.stats.refused), (2, 1));
        assert!(!dir.join(format!("{:020}.ep", 1)).exists());
        // The stage ended: 3 was never received, 2 was (kept until durable).
        assert_eq!(o.discard_unreceived(), 1);
        assert_eq!((o.len(), o.stats.discarded), (1, 1));
        assert!(!dir.join(format!("{:020}.ep", 3)).exists());
        assert!(dir.join(format!("{:020}.ep", 2)).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn ids(due: &[&[ExperienceChunk]]) -> Vec<u64> {
        due.iter().map(|c| c[0].episode).collect()
    }

    fn spool(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("tenon-spool-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn an_episode_is_sent_again_until_received_and_kept_until_durable() {
        let cfg = OutboxConfig {
            resend_after: Duration::from_secs(5),
            ..Default::default()
        };
        let mut o = Outbox::open(cfg, "a").expect("open");
        let t0 = Instant::now();
        o.add(1, episode("a", 1)).expect("add");
        o.add(2, episode("a", 2)).expect("add");
        assert_eq!(ids(&o.due(t0)), vec![1, 2]);
        assert!(o.due(t0 + Duration::from_secs(1)).is_empty(), "not yet");
        // Episode 1's receipt arrives; 2's is lost: only 2 goes again.
        o.take_ack(&ack(&[1], &[]));
        assert_eq!(ids(&o.due(t0 + Duration::from_secs(5))), vec![2]);
        assert_eq!(o.stats.resent, 1);
        assert_eq!((o.len(), o.unreceived()), (2, 1));
        // A new learner may have lost both: both go again, received or not.
        o.learner_appeared();
        assert_eq!(ids(&o.due(t0 + Duration::from_secs(6))), vec![1, 2]);
        assert_eq!(o.stats.resent, 3);
        // Durable: forgotten. Receipts for unknown episodes change nothing.
        o.take_ack(&ack(&[1, 2, 99], &[1, 99]));
        assert_eq!((o.len(), o.unreceived()), (1, 0));
        assert_eq!((o.stats.received, o.stats.durable), (3, 1));
    }

    #[test]
    fn at_the_bound_the_outbox_is_full_until_receipts_make_room() {
        let cfg = OutboxConfig {
            max_episodes: 2,
            ..Default::default()
        };
        let mut o = Outbox::open(cfg, "a").expect("open");
        o.add(1, episode("a", 1)).expect("add");
        assert!(!o.is_full());
        o.add(2, episode("a", 2)).expect("add");
        assert!(o.is_full());
        o.take_ack(&ack(&[1, 2], &[]));
        assert!(o.is_full(), "received is not durable: both are still held");
        o.take_ack(&ack(&[], &[2]));
        assert!(!o.is_full());
    }

    #[test]
    fn a_restarted_actor_sends_what_its_spool_holds_and_sets_damaged_files_aside() {
        let dir = spool("restart");
        let cfg = OutboxConfig {
            spool: Some(dir.clone()),
            ..Default::default()
        };
        {
            let mut o = Outbox::open(cfg.clone(), "a").expect("open");
            for e in 1..=4 {
                o.add(e, episode("a", e)).expect("add");
            }
            let _ = o.due(Instant::now());
            o.take_ack(&ack(&[1, 2, 3], &[1]));
            assert!(
                !dir.join(format!("{:020}.ep", 1)).exists(),
                "durable: file removed"
            );
            // Dropped as a SIGKILL would leave it: 2, 3 and 4 on disk.
        }
        // One file damaged on the disk, one of another actor.
        let f3 = dir.join(format!("{:020}.ep", 3));
        let mut bytes = std::fs::read(&f3).expect("read");
        let n = bytes.len();
        bytes[n - 5] ^= 0xff;
        std::fs::write(&f3, &bytes).expect("damage");
        durable::write(
            &dir.join("x.ep"),
            SPOOL_MAGIC,
            1,
            &codec::encode_file(&episode("b", 7)).expect("encode"),
        )
        .expect("write");
        let mut o = Outbox::open(cfg, "a").expect("reopen");
        assert_eq!((o.stats.recovered, o.stats.refused_files), (2, 2));
        assert!(dir.join(format!("{:020}.ep.refused", 3)).exists());
        let due = o.due(Instant::now());
        assert_eq!(ids(&due), vec![2, 4]);
        assert_eq!(
            due[0],
            episode("a", 2).as_slice(),
            "the chunks as they were"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
