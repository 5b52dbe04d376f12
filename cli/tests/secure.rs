//! The secured deployment profile (`bus::secure`, `tenon secure-profile`): mutual TLS on every
//! link and the learner's access control. Certificates are made by the tests with the
//! `openssl` command: a CA, the learner's, two actors' (`cell-1`, `cell-2`), and one from a CA
//! the deployment does not trust. On loopback only.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use actor::node::{NodeConfig, run_actor};
use bus::Endpoints;
use bus::secure::{Members, TlsFiles, learner_config, member_config};
use bus::zenoh::Wait;
use bus::zenoh::handlers::FifoChannel;
use learner::service::{LearnerService, ServiceConfig};
use protocol::Skill;
use protocol::wire::{Keys, NetworkShape, WeightsMessage};
use sim_robot::{SimConfig, SimRobot};
use skills::network::QNetwork;

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the openssl command");
    assert!(
        out.status.success(),
        "openssl {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A CA named `ca` in `dir` (ca.pem, ca.key).
fn make_ca(dir: &Path, ca: &str) {
    openssl(
        dir,
        &[
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-days",
            "2",
            "-subj",
            &format!("/CN={ca}"),
            "-keyout",
            &format!("{ca}.key"),
            "-out",
            &format!("{ca}.pem"),
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ],
    );
}

/// A certificate with common name `name` signed by CA `ca`, valid for 127.0.0.1.
fn make_cert(dir: &Path, ca: &str, name: &str) -> TlsFiles {
    openssl(
        dir,
        &[
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-subj",
            &format!("/CN={name}"),
            "-keyout",
            &format!("{name}.key"),
            "-out",
            &format!("{name}.csr"),
        ],
    );
    std::fs::write(
        dir.join(format!("{name}.ext")),
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\n\
         keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n",
    )
    .expect("extensions");
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            &format!("{name}.csr"),
            "-CA",
            &format!("{ca}.pem"),
            "-CAkey",
            &format!("{ca}.key"),
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            &format!("{name}.ext"),
            "-out",
            &format!("{name}.pem"),
        ],
    );
    TlsFiles {
        ca: dir.join(format!("{ca}.pem")),
        certificate: dir.join(format!("{name}.pem")),
        key: dir.join(format!("{name}.key")),
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("config file");
    p
}

/// Opens a session from a configuration file, as `--zenoh-config` does.
fn session(file: &Path) -> bus::Session {
    bus::open_as(bus::Mode::Peer, &Endpoints::default(), Some(file)).expect("session")
}

/// Counts what a session's subscriber on everything of the run receives.
struct Eavesdrop {
    session: bus::Session,
    sub: bus::zenoh::pubsub::Subscriber<
        bus::zenoh::handlers::FifoChannelHandler<bus::zenoh::sample::Sample>,
    >,
}

impl Eavesdrop {
    fn new(session: bus::Session, run: &str) -> Self {
        let sub = session
            .declare_subscriber(format!("tenon/{run}/**"))
            .with(FifoChannel::new(65_536))
            .wait()
            .expect("subscribe");
        Self { session, sub }
    }

    /// Samples received that are not in `own` (a session's subscriber also gets what the
    /// session itself published).
    fn count_foreign(&self, own: &[&[u8]]) -> usize {
        let mut n = 0;
        while let Ok(Some(s)) = self.sub.try_recv() {
            let p = s.payload().to_bytes();
            n += usize::from(!own.contains(&p.as_ref()));
        }
        n
    }
}

#[test]
fn only_certified_members_get_in_and_each_publishes_only_its_own_part() {
    let dir = std::env::temp_dir().join(format!("tenon-secure-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    make_ca(&dir, "ca");
    make_ca(&dir, "other-ca");
    let learner_tls = make_cert(&dir, "ca", "learner");
    let cell1 = make_cert(&dir, "ca", "cell-1");
    let cell2 = make_cert(&dir, "ca", "cell-2");
    let stranger = make_cert(&dir, "other-ca", "cell-3");

    let port = bus::free_loopback_endpoint().expect("port");
    let ep = port.replacen("tcp/", "tls/", 1);
    let run = "s1";
    let members = Members {
        actors: vec!["cell-1".into(), "cell-2".into()],
        monitors: Vec::new(),
    };
    let lf = write(
        &dir,
        "learner.json5",
        &learner_config(run, &ep, &learner_tls, &members).expect("learner config"),
    );
    let ls = session(&lf);
    let mut cfg = ServiceConfig::paper(run, Skill::Search, "search-1mm");
    cfg.train.replay.min_episodes = 2;
    cfg.train.batch = 4;
    cfg.max_episodes = Some(3);
    let init = QNetwork::random(NetworkShape::paper(Skill::Search), 3)
        .expect("net")
        .to_flat();
    let mut svc = LearnerService::start(&ls, cfg, init).expect("service");
    let poll_until =
        |svc: &mut LearnerService, what: &str, done: &dyn Fn(&LearnerService) -> bool| {
            let start = Instant::now();
            while !done(svc) {
                svc.poll(Duration::from_millis(5)).expect("poll");
                assert!(
                    start.elapsed() < Duration::from_secs(90),
                    "timed out: {what}"
                );
            }
        };

    // Outsiders first: a session with no certificate, and one whose certificate another CA
    // signed. Each listens to everything of the run and publishes weights and experience.
    let mut no_cert = member_config(&ep, &cell1);
    no_cert = no_cert
        .lines()
        .filter(|l| !l.contains("connect_private_key") && !l.contains("connect_certificate"))
        .collect::<Vec<_>>()
        .join("\n");
    // A peer, so that the session opens (and keeps trying) even though no link comes up.
    let no_cert = write(
        &dir,
        "no-cert.json5",
        &no_cert.replace("\"client\"", "\"peer\""),
    );
    let strange = write(
        &dir,
        "stranger.json5",
        &member_config(&ep, &stranger).replace("\"client\"", "\"peer\""),
    );
    let outsiders: Vec<Eavesdrop> = [no_cert, strange]
        .iter()
        .map(|f| Eavesdrop::new(session(f), run))
        .collect();
    let keys = Keys::new(run).expect("keys");
    let forged = WeightsMessage::new(
        Skill::Search,
        1_000_000,
        NetworkShape::paper(Skill::Search),
        QNetwork::random(NetworkShape::paper(Skill::Search), 99)
            .expect("net")
            .to_safetensors()
            .expect("bytes"),
    );
    let bytes = protocol::codec::encode(&forged).expect("encode");
    for o in &outsiders {
        for _ in 0..20 {
            o.session
                .put(keys.weights(Skill::Search), bytes.clone())
                .wait()
                .expect("put");
            o.session
                .put(keys.experience("cell-1").expect("key"), b"x".to_vec())
                .wait()
                .expect("put");
        }
    }

    // The certified actor learns through all of it.
    let cell1_file = write(&dir, "cell-1.json5", &member_config(&ep, &cell1));
    let actor = std::thread::spawn(move || {
        let s = bus::open_as(bus::Mode::Client, &Endpoints::default(), Some(&cell1_file))
            .expect("actor session");
        let mut robot = SimRobot::new(SimConfig::default()).expect("robot");
        let cfg = NodeConfig::new("s1", "cell-1", 7);
        run_actor(&s, &mut robot, &cfg, &AtomicBool::new(false)).expect("actor")
    });
    poll_until(&mut svc, "the stage's episodes", &|s| s.stopping());
    poll_until(&mut svc, "the actor's end", &|_| actor.is_finished());
    let report = actor.join().expect("actor thread");
    // (An episode begun before the stop arrived is finished and delivered too.)
    assert!(report.episodes >= 3, "{report:?}");
    assert_eq!(report.bad_weights, 0);
    assert_eq!(svc.episodes(), report.episodes);
    let from_cell1 = svc.received();
    assert_eq!(
        from_cell1, report.chunks,
        "only cell-1's chunks were received"
    );

    // cell-2 is a member: its own experience gets through; experience under cell-1's key,
    // weights and control from it do not. cell-1 watches weights and control meanwhile.
    let cell1_watch = bus::open_as(
        bus::Mode::Client,
        &Endpoints::default(),
        Some(&dir.join("cell-1.json5")),
    )
    .expect("cell-1's watching session");
    // (What an actor may subscribe to: a subscription on all of the run would be refused.)
    let watch = |key: String| {
        cell1_watch
            .declare_subscriber(key)
            .with(FifoChannel::new(65_536))
            .wait()
            .expect("subscribe")
    };
    let watched = [watch(keys.control()), watch(keys.weights_all())];
    // Its subscription is in place once the learner's control reaches it.
    let start = Instant::now();
    let mut legit = 0;
    while legit == 0 {
        svc.poll(Duration::from_millis(5)).expect("poll");
        while let Ok(Some(_)) = watched[0].try_recv() {
            legit += 1;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "cell-1's watch got nothing"
        );
    }
    let cell2_file = write(&dir, "cell-2.json5", &member_config(&ep, &cell2));
    let c2 = bus::open_as(bus::Mode::Client, &Endpoints::default(), Some(&cell2_file))
        .expect("cell-2 session");
    let own = bus::reliable_publisher(&c2, keys.experience("cell-2").expect("key")).expect("pub");
    bus::wait_matching(&own, Duration::from_secs(20)).expect("cell-2 reaches the learner");
    let mut forged_experience = 0u64;
    let start = Instant::now();
    let mut own_sent = 0u64;
    while svc.received() < from_cell1 + 1 {
        bus::put_raw(&own, b"cell-2's own".to_vec()).expect("put");
        own_sent += 1;
        for key in [
            keys.experience("cell-1").expect("key"),
            keys.weights(Skill::Search),
            keys.control(),
        ] {
            c2.put(key, bytes.clone()).wait().expect("put");
            forged_experience += 1;
        }
        for _ in 0..50 {
            svc.poll(Duration::from_millis(2)).expect("poll");
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "cell-2's own put never arrived"
        );
    }
    // Give anything forged the time to arrive too.
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_secs(1) {
        svc.poll(Duration::from_millis(5)).expect("poll");
    }
    let received_from_cell2 = svc.received() - from_cell1;
    // What cell-1 received: the learner's weights and control, never cell-2's forgeries.
    let mut forged_seen = 0;
    for sub in &watched {
        while let Ok(Some(sample)) = sub.try_recv() {
            if sample.payload().to_bytes().as_ref() == bytes.as_slice() {
                forged_seen += 1;
            } else {
                legit += 1;
            }
        }
    }
    assert!(legit > 0, "cell-1 saw nothing from the learner");
    assert_eq!(forged_seen, 0, "a forgery reached cell-1");
    let seen: Vec<usize> = outsiders
        .iter()
        .map(|o| o.count_foreign(&[bytes.as_slice(), b"x"]))
        .collect();
    eprintln!(
        "cell-1: {} episodes, {} chunks received; cell-2: {own_sent} own puts and {forged_experience} forged (another's experience, weights, control), {received_from_cell2} received; \
         cell-1 saw {legit} of the learner's messages and {forged_seen} forged; outsiders (no certificate, another CA's) saw {seen:?} samples of the run and got nothing in",
        report.episodes, from_cell1
    );
    assert_eq!(
        received_from_cell2, own_sent,
        "only cell-2's own experience was accepted"
    );
    assert_eq!(seen, vec![0, 0], "an outsider saw the run");
    let undecodable = svc.refusals().undecodable;
    assert_eq!(undecodable, own_sent, "{:?}", svc.refusals());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tenon_writes_the_profile_and_its_services_run_on_it() {
    let dir = std::env::temp_dir().join(format!("tenon-secure-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    make_ca(&dir, "ca");
    for name in ["learner", "cell-1"] {
        make_cert(&dir, "ca", name);
    }
    let port = bus::free_loopback_endpoint().expect("port");
    let ep = port.replacen("tcp/", "tls/", 1);
    let tenon = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_tenon"))
            .args(args)
            .output()
            .expect("tenon")
    };
    let dir_s = dir.to_string_lossy().to_string();
    let profile = |actors: &str| {
        tenon(&[
            "secure-profile",
            "--run",
            "s2",
            "--listen",
            &ep,
            "--connect",
            &ep,
            "--actors",
            actors,
            "--certs",
            &dir_s,
            "--out",
            &dir_s,
        ])
    };
    // A member without its certificate, and a name used twice, are refused clearly.
    let o = profile("cell-1,cell-9");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("cell-9.pem is missing"));
    let o = profile("cell-1,learner");
    assert!(String::from_utf8_lossy(&o.stderr).contains("named twice"));
    let o = profile("cell-1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let cfg = |name: &str| {
        dir.join(format!("{name}.json5"))
            .to_string_lossy()
            .to_string()
    };
    let ckpt = dir.join("learner.ckpt").to_string_lossy().to_string();
    let mut learner = Command::new(env!("CARGO_BIN_EXE_tenon"))
        .args([
            "learner",
            "--skill",
            "search",
            "--run",
            "s2",
            "--zenoh-config",
            &cfg("learner"),
            "--checkpoint",
            &ckpt,
            "--episodes",
            "2",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("learner");
    let actor = Command::new(env!("CARGO_BIN_EXE_tenon"))
        .args([
            "actor",
            "--connect",
            &ep,
            "--run",
            "s2",
            "--id",
            "cell-1",
            "--zenoh-config",
            &cfg("cell-1"),
            "--no-spool",
            "--episodes",
            "2",
        ])
        .env("RUST_LOG", "info")
        .output()
        .expect("actor");
    let _ = learner.kill();
    let _ = learner.wait();
    let log = String::from_utf8_lossy(&actor.stderr);
    assert!(actor.status.success(), "{log}");
    let stopped = log
        .lines()
        .find(|l| l.contains("actor stopped"))
        .unwrap_or_else(|| panic!("{log}"));
    assert!(stopped.contains(" episodes=2 "), "{stopped}");
    assert!(stopped.contains("unacknowledged=0"), "{stopped}");
    let _ = std::fs::remove_dir_all(&dir);
}
