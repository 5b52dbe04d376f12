//! `tenon learner`, `tenon actor` and a watching test session as separate processes on
//! loopback Zenoh: experience flows, a late joiner gets the newest weights by query, and an
//! actor killed with SIGKILL leaves the learner's view within 2 s.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bus::Endpoints;
use bus::zenoh::Wait;
use bus::zenoh::handlers::{FifoChannel, FifoChannelHandler};
use protocol::wire::{Keys, LearnerMetrics, WeightsMessage};

mod common;
use common::{Proc, Scratch, completed_in, emulator, number_after, wait_exit};

fn tenon(args: &[&str]) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start tenon"),
    )
}

/// A learner process, and its checkpoint file (removed when the learner is stopped).
struct Learner {
    proc: Proc,
    checkpoint: std::path::PathBuf,
}

impl Drop for Learner {
    fn drop(&mut self) {
        // The process first (its own drop would come after this), then what it wrote.
        let _ = self.proc.0.kill();
        let _ = self.proc.0.wait();
        let _ = std::fs::remove_file(&self.checkpoint);
    }
}

/// A search learner on a free loopback endpoint for run `run`, metrics every 100 ms, its
/// checkpoint in the temporary directory (not the run directory a user's run would use).
fn search_learner(run: &str) -> (String, Learner) {
    let ep = bus::free_loopback_endpoint().expect("port");
    let checkpoint =
        std::env::temp_dir().join(format!("tenon-test-{run}-{}.ckpt", std::process::id()));
    let _ = std::fs::remove_file(&checkpoint);
    let learner = listening_search_learner(&ep, run, &checkpoint, &[]);
    (
        ep,
        Learner {
            proc: learner,
            checkpoint,
        },
    )
}

/// `tenon learner --skill search` listening on `ep` for run `run`, metrics every 100 ms,
/// checkpointing to `checkpoint`, with `extra` arguments.
fn listening_search_learner(
    ep: &str,
    run: &str,
    checkpoint: &std::path::Path,
    extra: &[&str],
) -> Proc {
    let checkpoint = checkpoint.to_string_lossy();
    let mut args = vec![
        "learner",
        "--skill",
        "search",
        "--listen",
        ep,
        "--run",
        run,
        "--metrics-period-ms",
        "100",
        "--checkpoint",
        &checkpoint,
    ];
    args.extend_from_slice(extra);
    tenon(&args)
}

/// A session watching a run's learner metrics.
struct Watch {
    _session: bus::zenoh::Session,
    metrics: bus::zenoh::pubsub::Subscriber<FifoChannelHandler<bus::zenoh::sample::Sample>>,
}

impl Watch {
    fn new(ep: &str, run: &str) -> Self {
        let session = bus::open(&Endpoints::connect(ep)).expect("watching session");
        let keys = Keys::new(run).expect("keys");
        let metrics = session
            .declare_subscriber(keys.metrics_learner())
            .with(FifoChannel::new(4096))
            .wait()
            .expect("subscribe");
        Self {
            _session: session,
            metrics,
        }
    }

    /// The newest learner metrics, waiting up to 200 ms (not past `deadline`) if none is queued.
    fn newest(&self, deadline: Instant) -> Option<LearnerMetrics> {
        let mut last = None;
        while let Ok(Some(s)) = self.metrics.try_recv() {
            last = protocol::codec::from_json(&s.payload().to_bytes()).ok();
        }
        if last.is_none()
            && Instant::now() < deadline
            && let Ok(Some(s)) = self.metrics.recv_timeout(Duration::from_millis(200))
        {
            last = protocol::codec::from_json(&s.payload().to_bytes()).ok();
        }
        last
    }

    /// Waits up to `seconds` for metrics that satisfy `done`.
    fn until(&self, seconds: u64, what: &str, done: impl Fn(&LearnerMetrics) -> bool) {
        let deadline = Instant::now() + Duration::from_secs(seconds);
        loop {
            if let Some(m) = self.newest(deadline)
                && done(&m)
            {
                return;
            }
            assert!(Instant::now() < deadline, "{what}");
        }
    }
}

#[test]
fn an_actor_drives_the_udp_emulator_and_feeds_the_learner() {
    let (ep, _learner) = search_learner("u1");
    let watch = Watch::new(&ep, "u1");
    // The emulator in lockstep, with faults.
    let (_emulator, addr) = emulator(&["--loss", "0.05", "--duplicate", "0.05"]);
    let _actor = tenon(&[
        "actor",
        "--connect",
        &ep,
        "--run",
        "u1",
        "--id",
        "u1",
        "--no-spool",
        "--robot",
        &addr,
    ]);
    watch.until(90, "no episodes from the actor over UDP", |m| {
        m.actors == 1 && m.replay_episodes >= 2
    });
}

#[test]
fn over_a_lossy_jittery_link_in_real_time_only_whole_episodes_reach_the_pool() {
    let (ep, _learner) = search_learner("u2");
    let watch = Watch::new(&ep, "u2");
    let (_emulator, addr) = emulator(&[
        "--pace",
        "realtime",
        "--loss",
        "0.2",
        "--jitter-ms",
        "10",
        "--duplicate",
        "0.1",
        "--reorder",
        "0.1",
        "--corrupt",
        "0.02",
    ]);
    // Three whole episodes; those that end on a failed cycle do not count, and the actor's
    // last line says how many there were.
    let actor = Command::new(env!("CARGO_BIN_EXE_tenon"))
        .args([
            "actor",
            "--connect",
            &ep,
            "--run",
            "u2",
            "--id",
            "u2",
            "--no-spool",
            "--robot",
            &addr,
            "--episodes",
            "3",
        ])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start tenon actor");
    let out = actor.wait_with_output().expect("the actor's output");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    let stopped = log
        .lines()
        .find(|l| l.contains("actor stopped"))
        .unwrap_or_else(|| panic!("{log}"));
    let count = |field: &str| -> u64 {
        let at = stopped.find(field).unwrap_or_else(|| panic!("{stopped}")) + field.len();
        let digits: String = stopped[at..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        digits.parse().unwrap_or_else(|_| panic!("{stopped}"))
    };
    let (whole, failed) = (count(" episodes="), count("failed_episodes="));
    eprintln!("{whole} whole episodes, {failed} ended on a failed cycle");
    assert_eq!(whole, 3);
    assert_eq!(
        log.matches("episode ended on a failed cycle").count() as u64,
        failed
    );
    // The pool holds the whole episodes, and only them.
    watch.until(20, "the pool never settled at the whole episodes", |m| {
        m.replay_episodes == whole
    });
}

#[test]
fn actor_processes_feed_the_learner_late_joiners_query_and_killed_actors_leave() {
    let (ep, _learner) = search_learner("p1");
    let watch = Watch::new(&ep, "p1");
    let keys = Keys::new("p1").expect("keys");
    let newest = |deadline: Instant| watch.newest(deadline);
    let mut actor = tenon(&[
        "actor",
        "--connect",
        &ep,
        "--run",
        "p1",
        "--id",
        "a1",
        "--no-spool",
    ]);

    // The actor's episodes reach the learner's pool.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(m) = newest(deadline)
            && m.actors == 1
            && m.replay_episodes >= 2
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no episodes from the actor process"
        );
    }

    // A late joiner asks for the newest weights.
    let late = bus::open(&Endpoints::connect(&ep)).expect("late session");
    let deadline = Instant::now() + Duration::from_secs(20);
    let bytes = loop {
        if let Some(b) = bus::get_raw(
            &late,
            &keys.weights(protocol::Skill::Search),
            Duration::from_millis(500),
        )
        .expect("query")
        {
            break b;
        }
        assert!(Instant::now() < deadline, "no weights by query");
    };
    let w: WeightsMessage = protocol::codec::decode(&bytes).expect("decode");
    w.validate().expect("valid weights");
    assert!(w.version >= 1);

    // SIGKILL: no goodbye from the actor; its token must still go within 2 s.
    actor.0.kill().expect("SIGKILL");
    let killed = Instant::now();
    let _ = actor.0.wait();
    let deadline = killed + Duration::from_secs(10);
    loop {
        if let Some(m) = newest(deadline)
            && m.actors == 0
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the killed actor never left the view"
        );
    }
    let gone = killed.elapsed();
    eprintln!("killed actor left the learner's view after {gone:?} (metrics every 100 ms)");
    assert!(
        gone < Duration::from_secs(2),
        "the killed actor left the view after {gone:?}"
    );
}

#[test]
fn services_refuse_bad_arguments_clearly() {
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args(args)
            .output()
            .expect("run tenon")
    };
    let o = run(&["learner", "--skill", "search", "--listen", "127.0.0.1:7447"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad endpoint"));
    let o = run(&[
        "learner",
        "--skill",
        "search",
        "--listen",
        "tcp/127.0.0.1:1",
        "--stage",
        "insertion",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not search"));
    let o = run(&["actor", "--connect", "tcp/127.0.0.1:1", "--robot", "ur5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--robot ur5"));
    let o = run(&["sim-robot", "--bind", "127.0.0.1:0", "--loss", "1.5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--loss 1.5"));
}

#[test]
fn a_learner_killed_and_resumed_continues_from_its_checkpoint() {
    let dir = std::env::temp_dir().join(format!("tenon-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let ckpt = dir.join("learner.ckpt");
    let ckpt_s = ckpt.to_string_lossy().to_string();
    let ep = bus::free_loopback_endpoint().expect("port");
    let learner_args = |resume: bool| {
        let mut a = vec![
            "learner",
            "--skill",
            "search",
            "--listen",
            &ep,
            "--run",
            "p2",
            "--metrics-period-ms",
            "100",
            "--checkpoint",
            &ckpt_s,
            "--checkpoint-period-s",
            "0.2",
        ];
        if resume {
            a.push("--resume");
        }
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let start = |resume: bool| {
        let args = learner_args(resume);
        tenon(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let mut learner = start(false);
    let watch = bus::open(&Endpoints::connect(&ep)).expect("watching session");
    let keys = Keys::new("p2").expect("keys");
    let metrics = watch
        .declare_subscriber(keys.metrics_learner())
        .with(FifoChannel::new(4096))
        .wait()
        .expect("subscribe");
    let next = |deadline: Instant| -> LearnerMetrics {
        loop {
            if let Ok(Some(s)) = metrics.recv_timeout(Duration::from_millis(200))
                && let Ok(m) = protocol::codec::from_json(&s.payload().to_bytes())
            {
                return m;
            }
            assert!(Instant::now() < deadline, "no learner metrics");
        }
    };
    let mut actor = tenon(&[
        "actor",
        "--connect",
        &ep,
        "--run",
        "p2",
        "--id",
        "a2",
        "--no-spool",
    ]);
    // Past E_threshold (10 episodes) and training.
    let deadline = Instant::now() + Duration::from_secs(120);
    while next(deadline).updates == 0 {}
    actor.0.kill().expect("kill actor");
    let _ = actor.0.wait();
    // Let the learner catch up with what it has and checkpoint it, then SIGKILL it. (Its
    // updates take a while when other tests train beside it.)
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut last = next(deadline);
    loop {
        std::thread::sleep(Duration::from_millis(300));
        while let Ok(Some(_)) = metrics.try_recv() {}
        let m = next(deadline);
        if m.updates == last.updates && m.replay_steps == last.replay_steps {
            break;
        }
        last = m;
    }
    std::thread::sleep(Duration::from_millis(500));
    learner.0.kill().expect("SIGKILL learner");
    let _ = learner.0.wait();
    // The kill may land between a checkpoint's renames: read what `--resume` will read.
    let (ck, _) = learner::service::Checkpoint::load_newest(&ckpt).expect("checkpoint");
    assert_eq!(ck.learner.updates, last.updates);
    assert_eq!(ck.pool.steps() as u64, last.replay_steps);

    // A plain restart refuses to overwrite the run; --resume continues it.
    let o = Command::new(env!("CARGO_BIN_EXE_tenon"))
        .args(learner_args(false))
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    while let Ok(Some(_)) = metrics.try_recv() {}
    let _learner = start(true);
    let m = next(Instant::now() + Duration::from_secs(30));
    assert_eq!(m.updates, ck.learner.updates, "update count after resume");
    assert_eq!(
        m.replay_steps,
        ck.pool.steps() as u64,
        "replay steps after resume"
    );
    assert_eq!(
        m.replay_episodes,
        ck.pool.episodes() as u64,
        "replay episodes after resume"
    );
    assert_eq!(m.weight_version, ck.weight_version);
    let _ = std::fs::remove_dir_all(&dir);
}

/// `tenon` with its log (stderr) in `log`, at `RUST_LOG` `filter`.
fn tenon_logged(args: &[&str], log: &std::path::Path, filter: &str) -> Proc {
    Proc(
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args(args)
            .env("RUST_LOG", filter)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).expect("log file"))
            .spawn()
            .expect("start tenon"),
    )
}

#[test]
fn a_learner_and_an_actor_killed_in_turn_lose_no_completed_episode() {
    let Scratch {
        dir,
        ckpt,
        ckpt_s,
        spool_s,
    } = Scratch::new("no-loss");
    let ep = bus::free_loopback_endpoint().expect("port");
    let mut learner_args = vec![
        "learner",
        "--skill",
        "search",
        "--listen",
        &ep,
        "--run",
        "n1",
        "--metrics-period-ms",
        "100",
        "--checkpoint",
        &ckpt_s,
        "--checkpoint-period-s",
        "0.2",
    ];
    let quiet = "info,actor=debug,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn";
    let mut l1 = tenon_logged(&learner_args, &dir.join("l1.log"), quiet);
    let watch = Watch::new(&ep, "n1");
    let actor_args = [
        "actor",
        "--connect",
        &ep,
        "--run",
        "n1",
        "--id",
        "k1",
        "--spool",
        &spool_s,
    ];
    let mut a1 = tenon_logged(&actor_args, &dir.join("a1.log"), quiet);
    // Killed once it trains (past E_threshold), so that its restart's first update measures
    // the restart, not the filling of the pool.
    watch.until(180, "no updates before the learner's kill", |m| {
        m.updates > 0
    });
    l1.0.kill().expect("SIGKILL the learner");
    let _ = l1.0.wait();
    // The kill may land while a checkpoint is written: once its temporary file is whole (the
    // learner spends most of a write in its fsync), the newest is that file, beside `ckpt` or,
    // between the renames, instead of it. Where it lies is what `--resume` finds.
    let (at_kill, newest) =
        learner::service::Checkpoint::load_newest(&ckpt).expect("newest checkpoint");
    // The actor goes on without a learner for a while; then the newest checkpoint is found
    // damaged, and the learner resumes from the one before it.
    std::thread::sleep(Duration::from_secs(2));
    let whole = std::fs::read(&newest).expect("read");
    std::fs::write(&newest, &whole[..whole.len() - 1000]).expect("truncate");
    // What the resumed learner will start from: the checkpoint before the damaged one.
    let (resumed, from) =
        learner::service::Checkpoint::load_newest(&ckpt).expect("the previous checkpoint");
    assert_ne!(from, newest, "the damaged checkpoint was read");
    assert!(resumed.sequence < at_kill.sequence, "{from:?}");
    eprintln!("newest checkpoint at the kill: {newest:?}; resumed from {from:?}");
    learner_args.push("--resume");
    let restarted = Instant::now();
    let mut l2 = tenon_logged(&learner_args, &dir.join("l2.log"), quiet);
    let before = at_kill.pool.inserted_episodes();
    watch.until(120, "the actor's episodes after the restart", |m| {
        m.episodes >= before + 2
    });
    let flowing = restarted.elapsed();
    watch.until(120, "an update after the restart", |m| {
        m.updates > resumed.learner.updates
    });
    eprintln!(
        "learner restart (from {} updates) to episodes flowing again: {:.1} s, to its first update: {:.1} s",
        resumed.learner.updates,
        flowing.as_secs_f64(),
        restarted.elapsed().as_secs_f64()
    );
    a1.0.kill().expect("SIGKILL the actor");
    let _ = a1.0.wait();
    // The same actor again, on the same spool: what the killed one left goes first.
    let mut a2_args = actor_args.to_vec();
    a2_args.extend(["--episodes", "2"]);
    let mut a2 = tenon_logged(&a2_args, &dir.join("a2.log"), quiet);
    let status = wait_exit(&mut a2, 120, "the restarted actor");
    assert!(status.success(), "{status:?}");
    // SIGTERM: the learner stops, writing its last checkpoint.
    let pid = l2.0.id() as libc::pid_t;
    // SAFETY: kill(2) on the pid of a child this test started and has not reaped.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let status = wait_exit(&mut l2, 60, "the learner after SIGTERM");
    assert!(status.success(), "{status:?}");

    let l2_log = std::fs::read_to_string(dir.join("l2.log")).expect("learner log");
    // The damaged file is refused, with its reason; when it was `ckpt` itself, the learner
    // also says it resumes from the one before it.
    assert!(l2_log.contains("checkpoint file refused"), "{l2_log}");
    assert!(
        newest != ckpt || l2_log.contains("resuming from the one before it"),
        "{l2_log}"
    );
    let a2_log = std::fs::read_to_string(dir.join("a2.log")).expect("actor log");
    let logged: std::collections::BTreeSet<u64> = completed_in(&dir.join("a1.log"))
        .into_iter()
        .chain(completed_in(&dir.join("a2.log")))
        .collect();
    let ck = learner::service::Checkpoint::load(&ckpt).expect("final checkpoint");
    let held: std::collections::BTreeSet<u64> = ck
        .pool
        .completed()
        .filter(|(a, _)| *a == "k1")
        .flat_map(|(_, s)| s.iter().collect::<Vec<_>>())
        .collect();
    let duplicates = ck.refused_by_pool.get("Duplicate").copied().unwrap_or(0);
    eprintln!(
        "completed by the actors {}, in the pool {}, counted {}, duplicate chunks refused {duplicates}; spool recovery: {}",
        logged.len(),
        held.len(),
        ck.pool.inserted_episodes(),
        a2_log
            .lines()
            .find(|l| l.contains("earlier run of this actor"))
            .unwrap_or("nothing left")
    );
    let lost: Vec<_> = logged.difference(&held).collect();
    assert!(lost.is_empty(), "episodes lost: {lost:?}");
    // A kill between an episode's spool write and its log line leaves one unlogged.
    assert!(
        held.len() <= logged.len() + 1,
        "{held:?} against {logged:?}"
    );
    assert_eq!(
        ck.pool.inserted_episodes(),
        held.len() as u64,
        "an episode counted twice"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 18's chaos run, shortened: `tenon train --processes` with two actor processes, one
/// of them SIGKILLed at random every half second and the learner once halfway through, each
/// restarted by the supervisor (the learner from its checkpoint, an actor on its spool). The
/// stage still ends, and every episode an actor completed is in the learner's pool exactly
/// once, or was finished after the stage's end and forgotten by its actor.
#[test]
fn tenon_train_through_killed_actors_and_learner_loses_and_doubles_no_episode() {
    let out = std::env::temp_dir().join(format!("tenon-chaos-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_tenon"))
        .args([
            "train",
            "--actors",
            "2",
            "--processes",
            "--chaos-every-s",
            "0.5",
        ])
        .args(["--stages", "search-1mm", "--episodes", "24"])
        .args(["--eval-every", "8", "--eval-episodes", "2"])
        .args(["--updates-per-episode", "2", "--batch", "4"])
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run tenon train");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let summary: serde_json::Value = serde_json::from_str(&text).expect("summary.json is JSON");
    let stage = &summary["stages"][0];
    let a = &stage["accounting"];
    let n = |k: &str| a[k].as_u64().unwrap_or_else(|| panic!("{k} in {a}"));
    let f = |k: &str| {
        a["faults"][k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k} in {a}"))
    };
    eprintln!("accounting: {a}");
    // The stage lasts about 3 s (untrained searches of 100 steps): a kill every 2 s reached
    // one actor in CI, every 0.5 s four on the Xeon. The learner's kill is set by episodes.
    assert!(f("actors_killed") >= 2, "{a}");
    assert_eq!(f("learner_killed"), 1, "{a}");
    assert_eq!(f("crashes"), 0, "nothing died but what was killed: {a}");
    assert_eq!(
        (n("lost"), n("unaccounted"), n("in_spools")),
        (0, 0, 0),
        "{a}"
    );
    assert!(n("ingested") >= 24, "{a}");
    assert_eq!(n("completed"), n("ingested") + n("after_the_end"), "{a}");
    assert_eq!(stage["episodes"].as_u64(), Some(n("ingested")), "{a}");
    assert!(stdout.contains("accounting:"), "{stdout}");
    // The learner came back from its checkpoint, or from the stage's start when it was
    // killed before its first one.
    let log = std::fs::read_to_string(out.join("processes/search-1mm/learner.log"))
        .expect("the learner's log");
    assert_eq!(log.matches("learner listening").count(), 2, "{log}");
    let _ = std::fs::remove_dir_all(&out);
}

/// A learner SIGKILLed and replaced by a fresh one numbers its weights from 1 again: the actor
/// takes them (it acts on the learner in view, not on the highest number it has seen), instead
/// of acting on the dead learner's weights until the new one has caught up with their count.
#[test]
fn an_actor_takes_the_weights_of_a_restarted_learner_whatever_their_version() {
    let run = "p5";
    let ep = bus::free_loopback_endpoint().expect("port");
    let dir = Scratch::new("restarted-learner");
    // Each learner its own checkpoint: the second starts afresh, its weights numbered from 1.
    // The first publishes after every update, the second only at its start (the actor re-sends
    // it every episode not yet durable, so it trains at once): its version stays below the
    // first's for the test's length, and an actor taking only higher versions never acts on it.
    let start = |n: u32, publish_every: &str| {
        let ckpt = dir.dir.join(format!("learner-{n}.ckpt"));
        listening_search_learner(&ep, run, &ckpt, &["--publish-every", publish_every])
    };
    let mut first = start(1, "1");
    // Up once it publishes metrics: the actor's session is then sure to connect.
    let watch = Watch::new(&ep, run);
    watch.until(30, "the learner never published metrics", |_| true);
    let log = dir.dir.join("actor.log");
    let actor = tenon_logged(
        &[
            "actor",
            "--connect",
            &ep,
            "--run",
            run,
            "--id",
            "a5",
            "--no-spool",
        ],
        &log,
        "actor::node=debug",
    );
    // The weight version of the actor's newest completed episode (its log's `weights=`), once
    // `done` holds for it.
    let until = |seconds: u64, what: &str, done: &dyn Fn(u64) -> bool| -> u64 {
        let deadline = Instant::now() + Duration::from_secs(seconds);
        loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            let newest = text
                .lines()
                .rev()
                .filter(|l| l.contains("episode completed"))
                .find_map(|l| number_after(l, "weights="));
            if let Some(v) = newest
                && done(v)
            {
                return v;
            }
            assert!(Instant::now() < deadline, "{what}");
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let held = until(120, "the actor never acted on trained weights", &|v| {
        v >= 50
    });
    first.0.kill().expect("SIGKILL the learner");
    let _ = first.0.wait();
    let second = start(2, "100000");
    let taken = until(
        60,
        &format!("the actor kept the dead learner's weights (version {held} or later)"),
        &|v| v < held,
    );
    eprintln!("held version {held}, then the restarted learner's {taken}");
    assert!(taken >= 1);
    drop((actor, second));
    let _ = std::fs::remove_dir_all(&dir.dir);
}

/// `tenon train --processes` killed outright (SIGKILL: no handler, no drop runs) leaves no
/// child behind: each was started to receive SIGTERM when its parent dies, and stops.
#[test]
fn no_child_outlives_tenon_train_killed_outright() {
    let out = std::env::temp_dir().join(format!("tenon-orphans-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mut train = Proc(
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args(["train", "--actors", "2", "--processes"])
            .args(["--stages", "search-1mm", "--episodes", "100000"])
            .args(["--eval-every", "50000", "--eval-episodes", "1"])
            .arg("--out")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start tenon train"),
    );
    let pid = train.0.id();
    let children = || -> Vec<u32> {
        std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
            .unwrap_or_default()
            .split_whitespace()
            .filter_map(|p| p.parse().ok())
            .collect()
    };
    let deadline = Instant::now() + Duration::from_secs(60);
    let logs =
        ["learner", "sim-0", "sim-1"].map(|n| out.join(format!("processes/search-1mm/{n}.log")));
    while children().len() < 3
        || !logs.iter().all(|l| {
            std::fs::read_to_string(l)
                .is_ok_and(|t| t.contains("started") || t.contains("listening"))
        })
    {
        assert!(Instant::now() < deadline, "the children did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    let kids = children();
    assert_eq!(kids.len(), 3, "a learner and two actors: {kids:?}");
    train.0.kill().expect("SIGKILL tenon train");
    train.0.wait().expect("reap tenon train");
    let alive = |p: &u32| {
        std::fs::read_to_string(format!("/proc/{p}/stat")).is_ok_and(|s| {
            s.rsplit(')')
                .next()
                .is_some_and(|r| !r.trim_start().starts_with('Z'))
        })
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while kids.iter().any(alive) {
        assert!(
            Instant::now() < deadline,
            "children still running 30 s after tenon train died: {:?}",
            kids.iter().filter(|p| alive(p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = std::fs::remove_dir_all(&out);
}
