//! Several hosts on one machine: a `tenon router`, a learner and an actor, each in its own
//! network namespace, joined by veth pairs to the router's (addresses only inside those
//! namespaces). The actor's link is cut for 10 s and restored; the actor reconnects through the
//! router, and every episode it completed arrives at the learner exactly once.
//!
//! Needs `ip` (iproute2) and the right to create network namespaces: root, or `sudo -n`. The
//! namespaces and links are the test's own and are removed when it ends, pass or fail.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bus::Endpoints;
use bus::zenoh::Wait;
use bus::zenoh::handlers::FifoChannel;
use protocol::wire::{Keys, LearnerMetrics};

mod common;
use common::{Proc, Scratch, completed_in, wait_exit};

/// `ip` as root, or through `sudo -n`.
fn ip_command(sudo: bool) -> Command {
    if sudo {
        let mut c = Command::new("sudo");
        c.args(["-n", "ip"]);
        c
    } else {
        Command::new("ip")
    }
}

/// The test's namespaces: router `r`, learner `l`, actor `a`, with veth pairs r–l, r–a and
/// r–this test's own namespace (for its watching session).
struct Net {
    sudo: bool,
    names: Vec<String>,
    /// The actor's end of its link to the router.
    actor_link: String,
    /// The third octet base: 10.<net>.{1,2,3}.x.
    net: u32,
}

impl Net {
    fn ip(&self, args: &[&str]) {
        let out = ip_command(self.sudo)
            .args(args)
            .output()
            .expect("running ip");
        assert!(
            out.status.success(),
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    fn create() -> Self {
        let root = unsafe { libc::geteuid() } == 0;
        let pid = std::process::id();
        let net = 100 + pid % 100;
        let n = |role: &str| format!("tn{role}{pid}");
        let mut me = Net {
            sudo: !root,
            names: Vec::new(),
            actor_link: format!("va{}", pid % 100_000),
            net,
        };
        for role in ["r", "l", "a"] {
            me.ip(&["netns", "add", &n(role)]);
            me.names.push(n(role));
        }
        let (r, l, a) = (n("r"), n("l"), n("a"));
        let short = pid % 100_000;
        // Router–learner, router–actor, router–this test.
        let pairs = [
            (format!("rl{short}"), format!("vl{short}"), Some(&l), 1),
            (format!("ra{short}"), me.actor_link.clone(), Some(&a), 2),
            (format!("rt{short}"), format!("vt{short}"), None, 3),
        ];
        for (rside, other, ns, subnet) in &pairs {
            let mut args = vec!["link", "add", rside, "netns", &r, "type", "veth", "peer"];
            args.extend(["name", other]);
            if let Some(ns) = ns {
                args.extend(["netns", ns.as_str()]);
            }
            me.ip(&args);
            let router_addr = format!("10.{net}.{subnet}.1/24");
            let other_addr = format!("10.{net}.{subnet}.2/24");
            me.ip(&["-n", &r, "addr", "add", &router_addr, "dev", rside]);
            me.ip(&["-n", &r, "link", "set", rside, "up"]);
            match ns {
                Some(ns) => {
                    me.ip(&["-n", ns, "addr", "add", &other_addr, "dev", other]);
                    me.ip(&["-n", ns, "link", "set", other, "up"]);
                }
                None => {
                    me.ip(&["addr", "add", &other_addr, "dev", other]);
                    me.ip(&["link", "set", other, "up"]);
                }
            }
        }
        for ns in [&r, &l, &a] {
            me.ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        me
    }

    /// `tenon args` inside namespace `role`, its log in `log`.
    fn tenon(&self, role: usize, args: &[&str], log: &std::path::Path) -> Proc {
        let mut c = ip_command(self.sudo);
        c.args([
            "netns",
            "exec",
            &self.names[role],
            env!("CARGO_BIN_EXE_tenon"),
        ])
        .args(args)
        .env(
            "RUST_LOG",
            "info,actor=debug,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn",
        )
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).expect("log file"));
        Proc(c.spawn().expect("start tenon in a namespace"))
    }

    /// The router's address on subnet `subnet` (1 learner, 2 actor, 3 this test).
    fn router(&self, subnet: u32) -> String {
        format!("tcp/10.{}.{subnet}.1:7447", self.net)
    }

    fn set_actor_link(&self, up: bool) {
        let ns = self.names[2].clone();
        let link = self.actor_link.clone();
        self.ip(&[
            "-n",
            &ns,
            "link",
            "set",
            &link,
            if up { "up" } else { "down" },
        ]);
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        // Removing a namespace removes its links (and their peers).
        for ns in &self.names {
            let _ = ip_command(self.sudo)
                .args(["netns", "del", ns])
                .stderr(Stdio::null())
                .status();
        }
    }
}

/// Seconds since midnight UTC.
fn seconds_of_day(t: std::time::SystemTime) -> f64 {
    let s = t
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0);
    s % 86_400.0
}

/// Seconds since midnight UTC of a log line's timestamp (`2026-12-18T00:00:54.359886Z ...`).
fn log_seconds_of_day(line: &str) -> Option<f64> {
    let time = line.split('T').nth(1)?.split('Z').next()?;
    let mut parts = time.split(':');
    let h: f64 = parts.next()?.parse().ok()?;
    let m: f64 = parts.next()?.parse().ok()?;
    let s: f64 = parts.next()?.parse().ok()?;
    Some(h * 3600.0 + m * 60.0 + s)
}

/// A difference of times of day, across midnight.
fn wrap_day(dt: f64) -> f64 {
    if dt < -43_200.0 { dt + 86_400.0 } else { dt }
}

#[test]
fn an_actor_behind_a_router_outlives_a_10_s_cut_of_its_link_and_loses_no_episode() {
    let Scratch {
        dir,
        ckpt,
        ckpt_s,
        spool_s,
    } = Scratch::new("netns");
    let net = Net::create();
    let _router = net.tenon(
        0,
        &["router", "--listen", "tcp/0.0.0.0:7447"],
        &dir.join("router.log"),
    );
    let up = Instant::now();
    while !std::fs::read_to_string(dir.join("router.log"))
        .unwrap_or_default()
        .contains("router running")
    {
        assert!(
            up.elapsed() < Duration::from_secs(20),
            "the router did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let learner_ep = net.router(1);
    let mut learner = net.tenon(
        1,
        &[
            "learner",
            "--skill",
            "search",
            "--connect",
            &learner_ep,
            "--run",
            "nn",
            "--metrics-period-ms",
            "100",
            "--checkpoint",
            &ckpt_s,
            "--checkpoint-period-s",
            "0.5",
        ],
        &dir.join("learner.log"),
    );
    let actor_ep = net.router(2);
    let mut actor = net.tenon(
        2,
        &[
            "actor",
            "--connect",
            &actor_ep,
            "--run",
            "nn",
            "--id",
            "n1",
            "--spool",
            &spool_s,
            "--episodes",
            "12",
        ],
        &dir.join("actor.log"),
    );
    // This test watches the learner's metrics through the router too.
    let watch = bus::open_as(bus::Mode::Client, &Endpoints::connect(&net.router(3)), None)
        .expect("watching session");
    let metrics = watch
        .declare_subscriber(Keys::new("nn").expect("keys").metrics_learner())
        .with(FifoChannel::new(4096))
        .wait()
        .expect("subscribe");
    let newest = |deadline: Instant| -> LearnerMetrics {
        loop {
            let mut last = None;
            while let Ok(Some(s)) = metrics.try_recv() {
                last = protocol::codec::from_json(&s.payload().to_bytes()).ok();
            }
            if let Some(m) = last {
                return m;
            }
            if let Ok(Some(s)) = metrics.recv_timeout(Duration::from_millis(200))
                && let Ok(m) = protocol::codec::from_json(&s.payload().to_bytes())
            {
                return m;
            }
            assert!(
                Instant::now() < deadline,
                "no learner metrics through the router"
            );
        }
    };
    let deadline = Instant::now() + Duration::from_secs(180);
    while newest(deadline).episodes < 3 {}
    net.set_actor_link(false);
    let cut = newest(deadline);
    std::thread::sleep(Duration::from_secs(10));
    net.set_actor_link(true);
    let restored = Instant::now();
    let restored_at = seconds_of_day(std::time::SystemTime::now());
    let (mut saw_actor_leave, mut first_episode) = (cut.actors == 0, None);
    loop {
        let m = newest(deadline);
        saw_actor_leave |= m.actors == 0;
        if first_episode.is_none() && m.episodes > cut.episodes {
            first_episode = Some(restored.elapsed());
            break;
        }
    }
    let first = first_episode.expect("an episode after the restore");
    // The actor ends after its 12 episodes, once the learner has them all.
    let status = wait_exit(&mut actor, 240, "the actor");
    assert!(status.success(), "{status:?}");
    // SIGTERM (through `ip netns exec`, which ran tenon in its own process): the learner
    // writes its last checkpoint.
    // SAFETY: kill(2) on the pid of a child this test started and has not reaped.
    assert_eq!(
        unsafe { libc::kill(learner.0.id() as libc::pid_t, libc::SIGTERM) },
        0
    );
    wait_exit(&mut learner, 60, "the learner after SIGTERM");
    let logged = completed_in(&dir.join("actor.log"));
    let ck = learner::service::Checkpoint::load(&ckpt).expect("final checkpoint");
    let held: Vec<u64> = ck
        .pool
        .completed()
        .filter(|(a, _)| *a == "n1")
        .flat_map(|(_, s)| s.iter().collect::<Vec<_>>())
        .collect();
    let actor_log = std::fs::read_to_string(dir.join("actor.log")).unwrap_or_default();
    // The actor's view: when its session saw the learner again after the restore.
    let back = actor_log
        .lines()
        .filter(|l| l.contains("a learner is in view"))
        .filter_map(|l| log_seconds_of_day(l).map(|t| wrap_day(t - restored_at)))
        .filter(|&dt| dt >= 0.0)
        .reduce(f64::min);
    eprintln!(
        "cut at {} episodes; after the restore the actor saw the learner again in {} and the first episode arrived in {:.1} s; the learner {} the actor leave; \
         completed {}, held {}, counted {}, duplicate chunks refused {}; actor: {}",
        cut.episodes,
        back.map_or("(no log line)".to_string(), |t| format!("{t:.2} s")),
        first.as_secs_f64(),
        if saw_actor_leave {
            "saw"
        } else {
            "did not see"
        },
        logged.len(),
        held.len(),
        ck.pool.inserted_episodes(),
        ck.refused_by_pool.get("Duplicate").copied().unwrap_or(0),
        actor_log
            .lines()
            .rfind(|l| l.contains("actor stopped"))
            .unwrap_or("no summary")
    );
    assert_eq!(logged.len(), 12, "{actor_log}");
    assert_eq!(held, logged, "episodes lost or unknown");
    assert_eq!(ck.pool.inserted_episodes(), 12, "an episode counted twice");
    let _ = std::fs::remove_dir_all(&dir);
}
