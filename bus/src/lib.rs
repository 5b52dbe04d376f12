//! tenon's Zenoh sessions, in one place: how a process opens its session (peer mode, no
//! multicast scouting, fast reconnects), and the few typed operations every service uses
//! (publish a protocol message reliably, fetch the newest value of a key from its queryable,
//! wait until a publisher has a subscriber). Everything else of zenoh is re-exported as is.
//!
//! Peers need no router: the learner listens, actors connect (docs/STACK.md). All calls here are
//! synchronous (`zenoh::Wait`), so callers need no async runtime of their own.

use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

pub use zenoh;
pub use zenoh::Session;

pub mod secure;

/// What can go wrong opening or using a session.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("bad endpoint {endpoint:?}: expected tcp/<ip>:<port> or unixsock-stream/<path>")]
    BadEndpoint { endpoint: String },
    #[error("zenoh configuration {key}: {why}")]
    Config { key: &'static str, why: String },
    #[error("opening the zenoh session: {0}")]
    Open(String),
    #[error("zenoh {what}: {why}")]
    Zenoh { what: &'static str, why: String },
    #[error(transparent)]
    Codec(#[from] protocol::codec::CodecError),
    #[error("timed out after {0:?} waiting for {1}")]
    Timeout(Duration, &'static str),
}

/// Maps a zenoh error to [`BusError::Zenoh`] naming what was being done:
/// `.wait().map_err(bus::zerr("declaring a subscriber"))`.
pub fn zerr(what: &'static str) -> impl FnOnce(zenoh::Error) -> BusError {
    move |e| BusError::Zenoh {
        what,
        why: e.to_string(),
    }
}

/// Checks an endpoint's shape before zenoh sees it, so a typo is a clear error.
pub fn check_endpoint(endpoint: &str) -> Result<(), BusError> {
    let bad = || BusError::BadEndpoint {
        endpoint: endpoint.to_string(),
    };
    if let Some(addr) = endpoint.strip_prefix("tcp/") {
        addr.parse::<std::net::SocketAddr>().map_err(|_| bad())?;
        Ok(())
    } else if let Some(path) = endpoint.strip_prefix("unixsock-stream/") {
        if path.is_empty() { Err(bad()) } else { Ok(()) }
    } else {
        Err(bad())
    }
}

/// How a process joins: endpoints it listens on and endpoints it connects to.
#[derive(Clone, Debug, Default)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
}

impl Endpoints {
    pub fn listen(endpoint: &str) -> Self {
        Self {
            listen: vec![endpoint.to_string()],
            connect: Vec::new(),
        }
    }

    pub fn connect(endpoint: &str) -> Self {
        Self {
            listen: Vec::new(),
            connect: vec![endpoint.to_string()],
        }
    }
}

/// What a session is in Zenoh's terms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// A session that listens (the learner): others connect to it directly.
    Peer,
    /// A session that only connects, to a learner or to a router that routes for it (Zenoh's
    /// routers route for their clients, not between the peers connected to them, which are
    /// expected to reach one another). Reconnects when its link is lost.
    Client,
    /// A Zenoh router (`tenon router`): routes between the peers connected to it, across
    /// hosts and networks.
    Router,
}

impl Mode {
    fn json(self) -> &'static str {
        match self {
            Mode::Peer => "\"peer\"",
            Mode::Client => "\"client\"",
            Mode::Router => "\"router\"",
        }
    }
}

/// Opens a peer session on these endpoints: multicast scouting off (these machines have none,
/// and parallel tests must not find each other), reconnects every 100–200 ms instead of the
/// default back-off (3.5 s measured), short open timeouts so a teardown never hangs, and no
/// wait in `open` itself (callers poll for what they need).
pub fn open(endpoints: &Endpoints) -> Result<Session, BusError> {
    open_as(Mode::Peer, endpoints, None)
}

/// Opens a session in `mode`. Without a file, on tenon's settings ([`open`]'s). With a Zenoh
/// configuration file (JSON5, as Zenoh documents it: links, TLS, access control, routers), the
/// file is the configuration and tenon adds only the endpoints given here to its own, and,
/// for a router, the mode.
pub fn open_as(
    mode: Mode,
    endpoints: &Endpoints,
    file: Option<&std::path::Path>,
) -> Result<Session, BusError> {
    let config = configure(mode, endpoints, file)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| BusError::Open(e.to_string()))
}

/// The configuration [`open_as`] opens.
pub fn configure(
    mode: Mode,
    endpoints: &Endpoints,
    file: Option<&std::path::Path>,
) -> Result<zenoh::Config, BusError> {
    match file {
        None => tenon_config(mode, endpoints),
        Some(path) => file_config(mode, endpoints, path),
    }
}

fn file_config(
    mode: Mode,
    endpoints: &Endpoints,
    path: &std::path::Path,
) -> Result<zenoh::Config, BusError> {
    for e in endpoints.listen.iter().chain(&endpoints.connect) {
        check_endpoint_or_tls(e)?;
    }
    let mut config = zenoh::Config::from_file(path).map_err(|e| BusError::Config {
        key: "file",
        why: format!("{}: {e}", path.display()),
    })?;
    let mut add = |key: &'static str, extra: &[String]| -> Result<(), BusError> {
        if extra.is_empty() {
            return Ok(());
        }
        let mut all: Vec<String> = config
            .get_json(key)
            .ok()
            .and_then(|j| serde_json::from_str::<Vec<String>>(&j).ok())
            .unwrap_or_default();
        for e in extra {
            if !all.contains(e) {
                all.push(e.clone());
            }
        }
        config
            .insert_json5(key, &serde_json::to_string(&all).unwrap_or_default())
            .map_err(|e| BusError::Config {
                key,
                why: e.to_string(),
            })
    };
    add("listen/endpoints", &endpoints.listen)?;
    add("connect/endpoints", &endpoints.connect)?;
    if mode == Mode::Router {
        config
            .insert_json5("mode", mode.json())
            .map_err(|e| BusError::Config {
                key: "mode",
                why: e.to_string(),
            })?;
    }
    Ok(config)
}

/// Like [`check_endpoint`], and `tls/<host>:<port>` (a configuration file can enable TLS).
fn check_endpoint_or_tls(endpoint: &str) -> Result<(), BusError> {
    match endpoint.strip_prefix("tls/") {
        Some(rest)
            if rest
                .rsplit_once(':')
                .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok()) =>
        {
            Ok(())
        }
        Some(_) => Err(BusError::BadEndpoint {
            endpoint: endpoint.to_string(),
        }),
        None => check_endpoint(endpoint),
    }
}

fn tenon_config(mode: Mode, endpoints: &Endpoints) -> Result<zenoh::Config, BusError> {
    for e in endpoints.listen.iter().chain(&endpoints.connect) {
        check_endpoint(e)?;
    }
    let mut config = zenoh::Config::default();
    let mut set = |key: &'static str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| BusError::Config {
                key,
                why: e.to_string(),
            })
    };
    set("mode", mode.json().into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set(
        "listen/endpoints",
        serde_json::to_string(&endpoints.listen).unwrap_or_default(),
    )?;
    set(
        "connect/endpoints",
        serde_json::to_string(&endpoints.connect).unwrap_or_default(),
    )?;
    set(
        "connect/retry",
        "{period_init_ms: 100, period_max_ms: 200, period_increase_factor: 2}".into(),
    )?;
    set("transport/unicast/open_timeout", "2000".into())?;
    if mode == Mode::Client {
        // A client's first connection: retried for up to 30 s (Zenoh's default for a client
        // is one attempt), then `open` fails naming the endpoint.
        set("connect/timeout_ms", "30000".into())?;
    }
    // Return from `open` at once instead of waiting out the 500 ms scouting delay for start
    // conditions that, with multicast off, are never signalled (zenoh then warns). Links come
    // up in the background; everything here polls for them (matching status, query retries).
    set("open/return_conditions/connect_scouted", "false".into())?;
    Ok(config)
}

/// A free TCP port on the loopback, as an endpoint (bind port 0, read it, release it).
pub fn free_loopback_endpoint() -> Result<String, BusError> {
    let l =
        std::net::TcpListener::bind("127.0.0.1:0").map_err(|e| BusError::Open(e.to_string()))?;
    let port = l
        .local_addr()
        .map_err(|e| BusError::Open(e.to_string()))?
        .port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

/// A publisher that never drops: congestion control `Block` (zenoh's default for put drops
/// under load, which would lose experience).
pub fn reliable_publisher(
    session: &Session,
    key: String,
) -> Result<zenoh::pubsub::Publisher<'static>, BusError> {
    session
        .declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr("declaring a publisher"))
}

/// Publishes bytes already encoded.
pub fn put_raw(publisher: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>) -> Result<(), BusError> {
    publisher.put(bytes).wait().map_err(zerr("publishing"))
}

/// Encodes with the protocol codec and publishes.
pub fn put_bin<T: Serialize>(
    publisher: &zenoh::pubsub::Publisher<'_>,
    value: &T,
) -> Result<usize, BusError> {
    let bytes = protocol::codec::encode(value)?;
    let n = bytes.len();
    put_raw(publisher, bytes)?;
    Ok(n)
}

/// Publishes JSON (metrics: any zenoh client can read them).
pub fn put_json<T: Serialize>(
    publisher: &zenoh::pubsub::Publisher<'_>,
    value: &T,
) -> Result<(), BusError> {
    put_raw(publisher, protocol::codec::to_json(value)?)
}

/// Asks a key's queryable for its value: the first reply's bytes, `None` when nobody answered
/// within `timeout`.
pub fn get_raw(
    session: &Session,
    key: &str,
    timeout: Duration,
) -> Result<Option<Vec<u8>>, BusError> {
    let replies = session
        .get(key)
        .timeout(timeout)
        .wait()
        .map_err(zerr("querying"))?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            return Ok(Some(sample.payload().to_bytes().into_owned()));
        }
    }
    Ok(None)
}

/// A subscriber whose samples wait in a FIFO of fixed capacity, read without blocking: what
/// the orchestrator, the monitor and the benchmarks use to take topics without touching zenoh.
pub struct Inbox {
    subscriber:
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

/// Subscribes to `key` (a key expression, wildcards allowed) with room for `capacity` samples.
pub fn subscribe(session: &Session, key: String, capacity: usize) -> Result<Inbox, BusError> {
    let subscriber = session
        .declare_subscriber(key)
        .with(zenoh::handlers::FifoChannel::new(capacity))
        .wait()
        .map_err(zerr("declaring a subscriber"))?;
    Ok(Inbox { subscriber })
}

impl Inbox {
    /// The next sample's payload, if one has arrived.
    pub fn try_recv(&self) -> Option<Vec<u8>> {
        match self.subscriber.try_recv() {
            Ok(Some(s)) => Some(s.payload().to_bytes().into_owned()),
            _ => None,
        }
    }

    /// The next sample's payload, waiting up to `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Vec<u8>> {
        match self.subscriber.recv_timeout(timeout) {
            Ok(Some(s)) => Some(s.payload().to_bytes().into_owned()),
            _ => None,
        }
    }

    /// The next sample decoded from JSON: `None` when nothing has arrived, `Some(Err)` for a
    /// payload that is not the message (garbage on a metrics topic is the caller's to count).
    pub fn try_recv_json<T: serde::de::DeserializeOwned>(
        &self,
    ) -> Option<Result<T, protocol::codec::CodecError>> {
        self.try_recv().map(|b| protocol::codec::from_json(&b))
    }
}

/// A subscriber that calls a function on each sample as it arrives (on zenoh's thread), until
/// dropped: for timing an arrival where it happens.
pub struct Callback {
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

/// Calls `f` with each sample's payload on `key`.
pub fn on_sample(
    session: &Session,
    key: String,
    f: impl Fn(&[u8]) + Send + Sync + 'static,
) -> Result<Callback, BusError> {
    let subscriber = session
        .declare_subscriber(key)
        .callback(move |sample| f(&sample.payload().to_bytes()))
        .wait()
        .map_err(zerr("declaring a subscriber"))?;
    Ok(Callback {
        _subscriber: subscriber,
    })
}

/// Polls until the publisher has at least one matching subscriber (declarations propagate
/// asynchronously; docs/STACK.md: poll, don't sleep a fixed time).
pub fn wait_matching(
    publisher: &zenoh::pubsub::Publisher<'_>,
    timeout: Duration,
) -> Result<(), BusError> {
    let start = Instant::now();
    loop {
        let status = publisher
            .matching_status()
            .wait()
            .map_err(zerr("matching status"))?;
        if status.matching() {
            return Ok(());
        }
        if start.elapsed() > timeout {
            return Err(BusError::Timeout(timeout, "a matching subscriber"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked_before_zenoh_sees_them() {
        assert!(check_endpoint("tcp/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("tcp/[::1]:7447").is_ok());
        assert!(check_endpoint("unixsock-stream//tmp/x.sock").is_ok());
        for bad in [
            "",
            "127.0.0.1:7447",
            "tcp/localhost",
            "tcp/1.2.3.4",
            "udp/1.2.3.4:1",
            "unixsock-stream/",
        ] {
            assert!(check_endpoint(bad).is_err(), "{bad} accepted");
        }
        assert!(matches!(
            open(&Endpoints::connect("tcp/nonsense")),
            Err(BusError::BadEndpoint { .. })
        ));
    }

    #[test]
    fn a_configuration_file_is_the_configuration_and_the_flags_add_endpoints() {
        let dir = std::env::temp_dir().join(format!("tenon-bus-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let file = dir.join("z.json5");
        std::fs::write(
            &file,
            "{ mode: 'client', connect: { endpoints: ['tcp/10.0.0.1:7447'] }, // a comment\n }",
        )
        .expect("write");
        let both = Endpoints {
            listen: Vec::new(),
            connect: vec!["tcp/10.0.0.1:7447".into(), "tls/10.0.0.2:7447".into()],
        };
        let c = configure(Mode::Peer, &both, Some(&file)).expect("config");
        assert_eq!(c.get_json("mode").expect("mode"), "\"client\"");
        let eps: Vec<String> =
            serde_json::from_str(&c.get_json("connect/endpoints").expect("endpoints"))
                .expect("list");
        assert_eq!(
            eps,
            vec!["tcp/10.0.0.1:7447", "tls/10.0.0.2:7447"],
            "no duplicate"
        );
        // A router is a router whatever the file says.
        let r = configure(Mode::Router, &Endpoints::default(), Some(&file)).expect("config");
        assert_eq!(r.get_json("mode").expect("mode"), "\"router\"");
        // A file that does not parse, or is missing, is an error naming it.
        std::fs::write(&file, "{ mode: ").expect("write");
        let e = configure(Mode::Peer, &Endpoints::default(), Some(&file)).expect_err("bad");
        assert!(e.to_string().contains("z.json5"), "{e}");
        let e = configure(
            Mode::Peer,
            &Endpoints::default(),
            Some(&dir.join("none.json5")),
        )
        .expect_err("missing");
        assert!(e.to_string().contains("none.json5"), "{e}");
        assert!(matches!(
            configure(Mode::Peer, &Endpoints::connect("tls/nohost"), Some(&file)),
            Err(BusError::BadEndpoint { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn publish_subscribe_and_query_on_loopback() {
        let ep = free_loopback_endpoint().expect("port");
        let a = open(&Endpoints::listen(&ep)).expect("listener");
        let b = open(&Endpoints::connect(&ep)).expect("connector");
        let sub = b
            .declare_subscriber("tenon/test/x")
            .wait()
            .expect("subscriber");
        let p = reliable_publisher(&a, "tenon/test/x".into()).expect("publisher");
        wait_matching(&p, Duration::from_secs(10)).expect("matching");
        put_bin(&p, &vec![1u32, 2, 3]).expect("put");
        let s = sub
            .recv_timeout(Duration::from_secs(10))
            .expect("recv")
            .expect("a sample");
        let v: Vec<u32> = protocol::codec::decode(&s.payload().to_bytes()).expect("decode");
        assert_eq!(v, vec![1, 2, 3]);

        let bytes = protocol::codec::encode(&42u64).expect("encode");
        let _q = a
            .declare_queryable("tenon/test/latest")
            .callback(move |q| {
                let _ = q.reply(q.key_expr().clone(), bytes.clone()).wait();
            })
            .wait()
            .expect("queryable");
        let start = Instant::now();
        let got = loop {
            if let Some(bytes) =
                get_raw(&b, "tenon/test/latest", Duration::from_millis(500)).expect("get")
            {
                break protocol::codec::decode::<u64>(&bytes).expect("decode");
            }
            assert!(start.elapsed() < Duration::from_secs(10), "no reply");
        };
        assert_eq!(got, 42);
        // Nobody serves this key: None, not a hang.
        assert_eq!(
            get_raw(&b, "tenon/test/nobody", Duration::from_millis(200)).expect("get"),
            None
        );
    }
}
