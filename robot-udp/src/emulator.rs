//! The controller side of docs/robot-udp.md over any [`Robot`]: `tenon sim-robot` serves the
//! simulated cell through it, in lockstep (20 cycles per poll, as fast as the host polls), with
//! faults injected from a seeded stream. It keeps the controller's duties: commands apply once
//! and in order, out-of-bounds ones are refused with their reason, a poll is answered once per
//! request (a retry gets the same reply, not another step), and the watchdog holds the cell at
//! zero force after 100 ms without a valid command.

use std::collections::BTreeMap;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use protocol::rng::SplitMix64;
use protocol::{Command, MAX_COMMAND_FORCE_N, MAX_COMMAND_ROTATION_RAD, Robot, SAMPLES_PER_STEP};

use crate::wire::{
    CommandStatus, ControllerState, Datagram, HelloReply, MAX_DATAGRAM, Message, PollReply,
    ResetStatus, StampedSample, VERSION, capability, decode, encode,
};

/// Faults the emulator injects, each a probability per datagram, in both directions.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Faults {
    /// A datagram is dropped.
    pub loss: f64,
    /// A reply is sent twice.
    pub duplicate: f64,
    /// One byte of a reply is changed.
    pub corrupt: f64,
    /// The seed of the faults' stream.
    pub seed: u64,
}

/// How the emulator runs.
#[derive(Clone, Debug)]
pub struct EmulatorConfig {
    pub faults: Faults,
    /// Cycles without a valid command before the cell holds at zero force (50: 100 ms).
    pub watchdog_cycles: u64,
    pub name: String,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            faults: Faults::default(),
            watchdog_cycles: 50,
            name: "tenon sim-robot".into(),
        }
    }
}

/// What the emulator saw.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EmulatorStats {
    pub received: u64,
    /// Datagrams refused, by reason (`wire::Reject::reason`, and `other_session`, `stale`).
    pub rejected: BTreeMap<&'static str, u64>,
    pub commands_applied: u64,
    pub commands_refused: u64,
    pub steps: u64,
    pub watchdog_holds: u64,
    /// Datagrams the injected faults dropped, duplicated or corrupted.
    pub faults: BTreeMap<&'static str, u64>,
}

/// The controller's memory between datagrams.
struct Controller {
    session: Option<u32>,
    last_command: u32,
    command_status: CommandStatus,
    state: ControllerState,
    /// The last poll's sequence and its reply, sent again to a retry.
    last_poll: Option<(u32, Vec<u8>)>,
    last_reset: Option<(u32, Vec<u8>)>,
    cycle: u64,
    cycles_since_command: u64,
}

/// Serves `robot` on `socket` until `stop` is set; checks `stop` every 50 ms.
pub fn serve<R: Robot + ?Sized>(
    socket: &UdpSocket,
    robot: &mut R,
    config: &EmulatorConfig,
    stop: &AtomicBool,
) -> std::io::Result<EmulatorStats> {
    socket.set_read_timeout(Some(Duration::from_millis(50)))?;
    let mut stats = EmulatorStats::default();
    let mut rng = SplitMix64::new(config.faults.seed, 0x5e_4d);
    let mut c = Controller {
        session: None,
        last_command: 0,
        command_status: CommandStatus::Applied,
        state: ControllerState::NotReady,
        last_poll: None,
        last_reset: None,
        cycle: 0,
        cycles_since_command: 0,
    };
    let mut buf = vec![0u8; MAX_DATAGRAM + 1];
    while !stop.load(Ordering::Relaxed) {
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e) if crate::timed_out(&e) => continue,
            // A peer's port unreachable (ICMP) surfaces here on some systems: not ours to end on.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => continue,
            Err(e) => return Err(e),
        };
        stats.received += 1;
        if rng.uniform() < config.faults.loss {
            *stats.faults.entry("inbound_lost").or_default() += 1;
            continue;
        }
        let d = match decode(&buf[..n]) {
            Ok(d) => d,
            Err(e) => {
                *stats.rejected.entry(e.reason()).or_default() += 1;
                tracing::debug!(%from, error = %e, "datagram refused");
                continue;
            }
        };
        if let Some(reply) = handle(&mut c, robot, config, &mut stats, d) {
            send(socket, from, reply, &config.faults, &mut rng, &mut stats)?;
        }
    }
    Ok(stats)
}

/// Sends `bytes` to `to` through the injected faults.
fn send(
    socket: &UdpSocket,
    to: SocketAddr,
    mut bytes: Vec<u8>,
    faults: &Faults,
    rng: &mut SplitMix64,
    stats: &mut EmulatorStats,
) -> std::io::Result<()> {
    if rng.uniform() < faults.loss {
        *stats.faults.entry("outbound_lost").or_default() += 1;
        return Ok(());
    }
    if rng.uniform() < faults.corrupt {
        let at = rng.below(bytes.len());
        bytes[at] ^= 1 + rng.below(255) as u8;
        *stats.faults.entry("corrupted").or_default() += 1;
    }
    let copies = if rng.uniform() < faults.duplicate {
        *stats.faults.entry("duplicated").or_default() += 1;
        2
    } else {
        1
    };
    for _ in 0..copies {
        socket.send_to(&bytes, to)?;
    }
    Ok(())
}

fn reply(session: u32, sequence: u32, message: Message) -> Vec<u8> {
    encode(&Datagram {
        session,
        sequence,
        message,
    })
}

/// One datagram's effect, and the reply to send (if any).
fn handle<R: Robot + ?Sized>(
    c: &mut Controller,
    robot: &mut R,
    config: &EmulatorConfig,
    stats: &mut EmulatorStats,
    d: Datagram,
) -> Option<Vec<u8>> {
    let count = |stats: &mut EmulatorStats, reason| *stats.rejected.entry(reason).or_default() += 1;
    if let Message::Hello {
        min_version,
        max_version,
    } = d.message
    {
        if !(min_version..=max_version).contains(&VERSION) {
            count(stats, "bad_version");
            return None;
        }
        // A new host: its session, nothing carried over from the last one.
        c.session = Some(d.session);
        c.last_command = 0;
        c.last_poll = None;
        c.last_reset = None;
        return Some(reply(
            d.session,
            d.sequence,
            Message::HelloReply(HelloReply {
                version: VERSION,
                capabilities: capability::RESET | capability::LOCKSTEP,
                cycle_us: 2_000,
                samples_per_poll: SAMPLES_PER_STEP as u16,
                watchdog_ms: (config.watchdog_cycles * 2) as u16,
                max_force_n: MAX_COMMAND_FORCE_N,
                max_rotation_rad: MAX_COMMAND_ROTATION_RAD,
                name: config.name.clone(),
            }),
        ));
    }
    if c.session != Some(d.session) {
        count(stats, "other_session");
        return None;
    }
    match d.message {
        Message::Reset(scenario) => {
            if let Some((seq, bytes)) = &c.last_reset
                && *seq == d.sequence
            {
                return Some(bytes.clone());
            }
            let (status, reason) = match robot.reset(&scenario) {
                Ok(()) => {
                    c.state = ControllerState::Running;
                    c.cycles_since_command = 0;
                    (ResetStatus::Done, String::new())
                }
                Err(e) => (ResetStatus::BadScenario, e.to_string()),
            };
            let bytes = reply(
                d.session,
                d.sequence,
                Message::ResetReply { status, reason },
            );
            c.last_reset = Some((d.sequence, bytes.clone()));
            Some(bytes)
        }
        Message::Command(command) => {
            if d.sequence <= c.last_command {
                count(stats, "stale");
                return None;
            }
            // A non-finite command never gets here: the decoder refuses its datagram.
            let status = if command.validate().is_err() {
                CommandStatus::OutOfBounds
            } else if c.state == ControllerState::ProtectiveStop {
                CommandStatus::Stopped
            } else {
                match robot.send(&command) {
                    Ok(()) => CommandStatus::Applied,
                    Err(_) => CommandStatus::OutOfBounds,
                }
            };
            c.last_command = d.sequence;
            c.command_status = status;
            if status == CommandStatus::Applied {
                stats.commands_applied += 1;
                c.cycles_since_command = 0;
                if c.state == ControllerState::Holding {
                    c.state = ControllerState::Running;
                }
            } else {
                stats.commands_refused += 1;
            }
            None
        }
        Message::Poll { samples, command } => {
            if let Some((seq, bytes)) = &c.last_poll {
                if *seq == d.sequence {
                    return Some(bytes.clone());
                }
                if d.sequence < *seq {
                    count(stats, "stale");
                    return None;
                }
            }
            let mut out = Vec::new();
            let status = if command > c.last_command {
                CommandStatus::Missing
            } else if samples as usize != SAMPLES_PER_STEP {
                count(stats, "bad_sample_count");
                return None;
            } else {
                if c.cycles_since_command >= config.watchdog_cycles
                    && c.state == ControllerState::Running
                {
                    // The watchdog: hold position at zero force.
                    if robot.send(&Command::new([0.0; 3], [0.0; 2])).is_ok() {
                        c.state = ControllerState::Holding;
                        stats.watchdog_holds += 1;
                    }
                }
                match robot.poll() {
                    Ok(batch) => {
                        stats.steps += 1;
                        for s in batch {
                            c.cycle += 1;
                            out.push(StampedSample {
                                cycle: c.cycle,
                                sample: s,
                            });
                        }
                        c.cycles_since_command += SAMPLES_PER_STEP as u64;
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "the cell failed a step");
                        c.state = ControllerState::NotReady;
                    }
                }
                c.command_status
            };
            let bytes = reply(
                d.session,
                d.sequence,
                Message::PollReply(PollReply {
                    last_command: c.last_command,
                    command_status: status,
                    state: c.state,
                    samples: out,
                }),
            );
            c.last_poll = Some((d.sequence, bytes.clone()));
            Some(bytes)
        }
        Message::Stop => {
            let _ = robot.send(&Command::new([0.0; 3], [0.0; 2]));
            c.state = ControllerState::Holding;
            Some(reply(
                d.session,
                d.sequence,
                Message::StopReply { state: c.state },
            ))
        }
        // Replies are the controller's to send, not to receive.
        _ => {
            count(stats, "not_a_request");
            None
        }
    }
}
