//! The bridge: a [`Robot`] over docs/robot-udp.md. Each request carries the session and a
//! sequence number; a reply counts only if it answers the request just sent (another session's,
//! an earlier request's or a second copy is dropped and counted), and a poll's samples only if
//! their cycle counters run on, without gap or repeat, from the last ones passed on. A lost
//! request or reply is retried; when the retries run out the call fails (`RobotError::Link`)
//! rather than pass stale samples on.
//!
//! This is the lockstep client (the emulator's mode: every poll is one step); the real-time
//! pacing of a controller's clock is not built yet.

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use protocol::{Command, Robot, RobotError, SAMPLES_PER_STEP, Scenario, SensorSample};

use crate::wire::{
    CommandStatus, ControllerState, Datagram, HelloReply, MAX_DATAGRAM, Message, ResetStatus,
    VERSION, decode, encode,
};

/// How long the bridge waits for each reply, and how often it asks.
#[derive(Clone, Copy, Debug)]
pub struct Patience {
    pub reply_timeout: Duration,
    pub attempts: usize,
}

impl Default for Patience {
    /// 20 ms per reply, 25 attempts: half a second of silence before a call fails.
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(20),
            attempts: 25,
        }
    }
}

/// What the bridge saw: replies dropped by reason, requests sent again.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BridgeStats {
    pub requests: u64,
    pub retries: u64,
    pub dropped: BTreeMap<&'static str, u64>,
    /// Polls a lockstep controller answered with "missing": the command was sent again.
    pub commands_resent: u64,
}

/// A robot controller behind UDP.
pub struct UdpRobot {
    socket: UdpSocket,
    session: u32,
    sequence: u32,
    patience: Patience,
    /// The last command sent, and its sequence (sent again when a controller misses it).
    last_command: Option<(u32, Command)>,
    last_cycle: Option<u64>,
    pub hello: HelloReply,
    pub stats: BridgeStats,
}

fn link(e: impl std::fmt::Display) -> RobotError {
    RobotError::Link(e.to_string())
}

impl UdpRobot {
    /// Says hello to the controller at `addr` from an ephemeral port; `session` tells this
    /// host's datagrams from any earlier one's (a restarted host picks another).
    pub fn connect(addr: SocketAddr, session: u32, patience: Patience) -> Result<Self, RobotError> {
        let bind: SocketAddr = if addr.is_ipv4() {
            "0.0.0.0:0".parse().map_err(link)?
        } else {
            "[::]:0".parse().map_err(link)?
        };
        let socket = UdpSocket::bind(bind).map_err(link)?;
        socket.connect(addr).map_err(link)?;
        let mut r = Self {
            socket,
            session,
            sequence: 0,
            patience,
            last_command: None,
            last_cycle: None,
            hello: HelloReply {
                version: 0,
                capabilities: 0,
                cycle_us: 0,
                samples_per_poll: 0,
                watchdog_ms: 0,
                max_force_n: 0.0,
                max_rotation_rad: 0.0,
                name: String::new(),
            },
            stats: BridgeStats::default(),
        };
        match r.request(Message::Hello {
            min_version: VERSION,
            max_version: VERSION,
        })? {
            Message::HelloReply(h) if h.samples_per_poll as usize == SAMPLES_PER_STEP => {
                r.hello = h;
                Ok(r)
            }
            Message::HelloReply(h) => Err(RobotError::Link(format!(
                "the controller serves {} samples per poll; the skills need {SAMPLES_PER_STEP}",
                h.samples_per_poll
            ))),
            other => Err(RobotError::Link(format!("hello answered with {other:?}"))),
        }
    }

    fn drop_reply(&mut self, reason: &'static str) {
        *self.stats.dropped.entry(reason).or_default() += 1;
    }

    fn send_datagram(&mut self, sequence: u32, message: Message) -> Result<(), RobotError> {
        let bytes = encode(&Datagram {
            session: self.session,
            sequence,
            message,
        });
        self.socket.send(&bytes).map_err(link)?;
        Ok(())
    }

    /// Sends `message` as a new request and waits for its answer, asking again on silence.
    fn request(&mut self, message: Message) -> Result<Message, RobotError> {
        self.sequence += 1;
        let sequence = self.sequence;
        let kind = message.kind();
        self.stats.requests += 1;
        let mut buf = vec![0u8; MAX_DATAGRAM + 1];
        for attempt in 0..self.patience.attempts {
            if attempt > 0 {
                self.stats.retries += 1;
            }
            self.send_datagram(sequence, message.clone())?;
            let deadline = Instant::now() + self.patience.reply_timeout;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                self.socket.set_read_timeout(Some(left)).map_err(link)?;
                let n = match self.socket.recv(&mut buf) {
                    Ok(n) => n,
                    Err(e) if crate::timed_out(&e) => break,
                    // Nobody at the port yet (ICMP unreachable): as good as silence.
                    Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                        std::thread::sleep(left.min(Duration::from_millis(5)));
                        break;
                    }
                    Err(e) => return Err(link(e)),
                };
                let d = match decode(&buf[..n]) {
                    Ok(d) => d,
                    Err(e) => {
                        self.drop_reply(e.reason());
                        continue;
                    }
                };
                if d.session != self.session {
                    self.drop_reply("other_session");
                } else if d.sequence < sequence {
                    // An answer to an earlier request (late, or a second copy).
                    self.drop_reply("stale");
                } else if d.sequence > sequence {
                    self.drop_reply("from_the_future");
                } else if d.message.kind() != kind + 1 {
                    self.drop_reply("wrong_kind");
                } else {
                    return Ok(d.message);
                }
            }
        }
        Err(RobotError::Link(format!(
            "no answer to request {sequence} (kind {kind}) after {} attempts of {} ms",
            self.patience.attempts,
            self.patience.reply_timeout.as_millis()
        )))
    }
}

impl Robot for UdpRobot {
    fn reset(&mut self, scenario: &Scenario) -> Result<(), RobotError> {
        match self.request(Message::Reset(*scenario))? {
            Message::ResetReply {
                status: ResetStatus::Done,
                ..
            } => {
                self.last_command = None;
                self.last_cycle = None;
                Ok(())
            }
            Message::ResetReply {
                status: ResetStatus::BadScenario,
                reason,
            } => Err(RobotError::BadScenario(reason)),
            Message::ResetReply { reason, .. } => Err(RobotError::NotReady(format!(
                "the controller does not reset to scenarios: {reason}"
            ))),
            other => Err(RobotError::Link(format!("reset answered with {other:?}"))),
        }
    }

    fn send(&mut self, command: &Command) -> Result<(), RobotError> {
        command.validate()?;
        self.sequence += 1;
        let sequence = self.sequence;
        self.last_command = Some((sequence, *command));
        self.send_datagram(sequence, Message::Command(*command))
    }

    fn poll(&mut self) -> Result<[SensorSample; SAMPLES_PER_STEP], RobotError> {
        let command = self.last_command.map_or(0, |(s, _)| s);
        for _ in 0..self.patience.attempts {
            let reply = self.request(Message::Poll {
                samples: SAMPLES_PER_STEP as u16,
                command,
            })?;
            let Message::PollReply(r) = reply else {
                return Err(RobotError::Link(format!("poll answered with {reply:?}")));
            };
            if r.command_status == CommandStatus::Missing {
                // The command was lost on its way: send it again, with its own sequence.
                if let Some((s, c)) = self.last_command {
                    self.stats.commands_resent += 1;
                    self.send_datagram(s, Message::Command(c))?;
                }
                continue;
            }
            match r.command_status {
                CommandStatus::Applied | CommandStatus::Stale => {}
                s => {
                    return Err(RobotError::BadCommand(format!(
                        "the controller refused command {}: {s:?}",
                        r.last_command
                    )));
                }
            }
            if matches!(
                r.state,
                ControllerState::ProtectiveStop | ControllerState::NotReady
            ) {
                return Err(RobotError::NotReady(format!(
                    "controller state {:?}",
                    r.state
                )));
            }
            if r.samples.len() != SAMPLES_PER_STEP {
                return Err(RobotError::Link(format!(
                    "{} samples in a poll reply, not {SAMPLES_PER_STEP}",
                    r.samples.len()
                )));
            }
            // Cycle counters must run on from the last sample passed on, without gap or repeat.
            let first = r.samples[0].cycle;
            let consecutive = r
                .samples
                .iter()
                .enumerate()
                .all(|(i, s)| s.cycle == first + i as u64);
            let follows = self.last_cycle.is_none_or(|last| first == last + 1);
            if !consecutive || !follows {
                return Err(RobotError::Link(format!(
                    "samples of cycles {first}.. after cycle {:?}: a gap or a repeat",
                    self.last_cycle
                )));
            }
            self.last_cycle = Some(first + SAMPLES_PER_STEP as u64 - 1);
            let mut out = [SensorSample::default(); SAMPLES_PER_STEP];
            for (o, s) in out.iter_mut().zip(&r.samples) {
                *o = s.sample;
            }
            return Ok(out);
        }
        Err(RobotError::Link(format!(
            "the controller kept missing command {command}"
        )))
    }
}
