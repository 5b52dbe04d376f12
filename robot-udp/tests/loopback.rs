//! The bridge against the emulator on loopback: an episode over UDP in lockstep is the
//! in-process episode sample for sample, with or without loss, duplicates and corruption
//! injected (a lost poll or command is asked for again; a stale or repeated reply is dropped).

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use protocol::{PegPreset, Scenario};
use robot_udp::client::{Patience, UdpRobot};
use robot_udp::emulator::{EmulatorConfig, EmulatorStats, Faults, serve};
use sim_robot::{SimConfig, SimRobot};
use skills::baseline::{ComplyWithMoment, FollowMoment};
use skills::{EpisodeRecord, SkillSpec, continue_episode, run_episode};

/// `tenon train`'s cell.
fn cell() -> SimConfig {
    SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        ..SimConfig::default()
    }
}

struct Emulator {
    addr: std::net::SocketAddr,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<EmulatorStats>,
}

impl Emulator {
    fn start(faults: Faults) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("a loopback port");
        let addr = socket.local_addr().expect("its address");
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut robot = SimRobot::new(cell()).expect("cell");
            let config = EmulatorConfig {
                faults,
                ..EmulatorConfig::default()
            };
            serve(&socket, &mut robot, &config, &flag).expect("the emulator's socket")
        });
        Self { addr, stop, thread }
    }

    fn stop(self) -> EmulatorStats {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().expect("the emulator's thread")
    }
}

/// The calibrated search on the 1.6° plate (touch, rotations, the tilted start), then the
/// compliant insertion from where it left the peg: every message kind the skills use.
fn episode(robot: &mut dyn protocol::Robot) -> (EpisodeRecord, EpisodeRecord) {
    let search = SkillSpec {
        moment_reference_m: cell().sensor_height_mm * 1e-3,
        calibrate_orientation: true,
        ..SkillSpec::search(1e-3)
    };
    let sc = Scenario::search(PegPreset::S2, 1e-3, 2, 3002).with_tilt(1.6f64.to_radians(), 2.5);
    let found = run_episode(robot, &search, &mut FollowMoment, &sc).expect("the search");
    let insertion = SkillSpec::insertion();
    let mut comply = ComplyWithMoment { threshold: 0.5 };
    let inserted = continue_episode(robot, &insertion, &mut comply, &found).expect("insertion");
    (found, inserted)
}

#[test]
fn an_episode_over_udp_in_lockstep_is_the_in_process_one_sample_for_sample() {
    let mut local = SimRobot::new(cell()).expect("cell");
    let expected = episode(&mut local);
    let emulator = Emulator::start(Faults::default());
    let mut remote = UdpRobot::connect(emulator.addr, 7, Patience::default()).expect("hello");
    assert_eq!(remote.hello.samples_per_poll, 20);
    let got = episode(&mut remote);
    let stats = emulator.stop();
    assert_eq!(got, expected);
    assert!(expected.0.calibration_s > 0.0 && expected.1.steps.len() > 10);
    // (A retry, if the machine is slow, is answered from the emulator's cache: no second step.)
    assert!(stats.rejected.is_empty(), "{stats:?}");
}

#[test]
fn through_loss_duplicates_and_corruption_the_bridge_passes_on_the_same_samples() {
    let mut local = SimRobot::new(cell()).expect("cell");
    let expected = episode(&mut local);
    let emulator = Emulator::start(Faults {
        loss: 0.2,
        duplicate: 0.2,
        corrupt: 0.05,
        seed: 11,
    });
    let patience = Patience {
        reply_timeout: std::time::Duration::from_millis(5),
        attempts: 40,
    };
    let mut remote = UdpRobot::connect(emulator.addr, 8, patience).expect("hello");
    let got = episode(&mut remote);
    let stats = emulator.stop();
    // Every step's samples are the ones the cell produced for it, once, in order: a stale,
    // repeated or corrupted reply was never passed on.
    assert_eq!(got, expected);
    assert!(remote.stats.retries > 10, "{:?}", remote.stats);
    assert!(remote.stats.commands_resent > 0, "{:?}", remote.stats);
    for r in ["stale", "bad_crc"] {
        assert!(
            remote.stats.dropped.get(r).copied().unwrap_or(0) > 0,
            "{r}: {:?}",
            remote.stats
        );
    }
    for f in ["inbound_lost", "outbound_lost", "duplicated", "corrupted"] {
        assert!(
            stats.faults.get(f).copied().unwrap_or(0) > 0,
            "{f}: {stats:?}"
        );
    }
}

/// A host speaking the wire format by hand, to see what the controller does with what the
/// bridge never sends.
struct RawHost {
    socket: UdpSocket,
    sequence: u32,
}

impl RawHost {
    fn new(addr: std::net::SocketAddr) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("a port");
        socket.connect(addr).expect("connect");
        socket
            .set_read_timeout(Some(std::time::Duration::from_millis(500)))
            .expect("timeout");
        Self {
            socket,
            sequence: 0,
        }
    }

    fn send(&mut self, message: robot_udp::wire::Message) -> u32 {
        self.sequence += 1;
        let bytes = robot_udp::wire::encode(&robot_udp::wire::Datagram {
            session: 5,
            sequence: self.sequence,
            message,
        });
        self.socket.send(&bytes).expect("send");
        self.sequence
    }

    fn ask(&mut self, message: robot_udp::wire::Message) -> robot_udp::wire::Message {
        let sequence = self.send(message);
        let mut buf = vec![0u8; robot_udp::wire::MAX_DATAGRAM];
        let n = self.socket.recv(&mut buf).expect("a reply");
        let d = robot_udp::wire::decode(&buf[..n]).expect("a valid reply");
        assert_eq!((d.session, d.sequence), (5, sequence));
        d.message
    }

    fn poll(&mut self, command: u32) -> robot_udp::wire::PollReply {
        match self.ask(robot_udp::wire::Message::Poll {
            samples: 20,
            command,
        }) {
            robot_udp::wire::Message::PollReply(r) => r,
            other => panic!("{other:?}"),
        }
    }
}

#[test]
fn the_emulator_refuses_bad_commands_and_holds_the_cell_when_commands_stop() {
    use protocol::Command;
    use robot_udp::wire::{CommandStatus, ControllerState, Message};
    let emulator = Emulator::start(Faults::default());
    let mut host = RawHost::new(emulator.addr);
    assert!(matches!(
        host.ask(Message::Hello {
            min_version: 1,
            max_version: 1
        }),
        Message::HelloReply(_)
    ));
    let sc = Scenario::search(PegPreset::S1, 1e-3, 0, 1);
    assert!(matches!(
        host.ask(Message::Reset(sc)),
        Message::ResetReply { .. }
    ));
    // A lateral push, polled: applied.
    let push = host.send(Message::Command(Command::new([20.0, 0.0, -20.0], [0.0; 2])));
    let r = host.poll(push);
    assert_eq!(
        (r.command_status, r.state),
        (CommandStatus::Applied, ControllerState::Running)
    );
    // Beyond the rated force or rotation step: refused with the reason, the push stays in
    // force (two steps of 20 cycles since it: 40).
    let mut last = push;
    for bad in [
        Command::new([0.0, 0.0, -500.0], [0.0; 2]),
        Command::new([0.0, 0.0, -20.0], [0.2, 0.0]),
    ] {
        last = host.send(Message::Command(bad));
        let r = host.poll(last);
        assert_eq!(
            (r.last_command, r.command_status),
            (last, CommandStatus::OutOfBounds)
        );
        assert_eq!(r.state, ControllerState::Running);
    }
    // Not finite: the datagram itself is refused (and counted), so the command never arrived,
    // and a lockstep poll naming it runs nothing.
    let nan = host.send(Message::Command(Command::new(
        [f64::NAN, 0.0, -20.0],
        [0.0; 2],
    )));
    let r = host.poll(nan);
    assert_eq!(
        (r.command_status, r.samples.len()),
        (CommandStatus::Missing, 0)
    );
    // A command older than the last one seen is stale and ignored.
    let bytes = robot_udp::wire::encode(&robot_udp::wire::Datagram {
        session: 5,
        sequence: push,
        message: Message::Command(Command::new([-20.0, 0.0, -20.0], [0.0; 2])),
    });
    host.socket.send(&bytes).expect("send");
    // The third step since the last valid command passes 100 ms (50 cycles): the watchdog
    // holds the cell at zero force.
    let r = host.poll(last);
    assert_eq!(r.state, ControllerState::Holding, "{r:?}");
    // Holding: the peg stops sliding (the lateral force command is gone).
    let before = host.poll(last).samples[19].sample.tip_position_m[0];
    let after = host.poll(last).samples[19].sample.tip_position_m[0];
    assert!(
        (after - before).abs() < 2e-6,
        "still sliding: {before} → {after}"
    );
    // A valid command ends the hold.
    let s = host.send(Message::Command(Command::new([0.0, 0.0, -20.0], [0.0; 2])));
    assert_eq!(host.poll(s).state, ControllerState::Running);
    let stats = emulator.stop();
    assert_eq!(stats.watchdog_holds, 1, "{stats:?}");
    assert_eq!(stats.commands_refused, 2, "{stats:?}");
    assert_eq!(stats.rejected.get("stale"), Some(&1), "{stats:?}");
    assert_eq!(stats.rejected.get("not_finite"), Some(&1), "{stats:?}");
}

#[test]
fn a_hundred_thousand_garbage_datagrams_are_refused_by_reason_and_the_emulator_serves_on() {
    use protocol::rng::SplitMix64;
    let emulator = Emulator::start(Faults::default());
    let host = RawHost::new(emulator.addr);
    let mut rng = SplitMix64::new(3, 3);
    let valid = robot_udp::wire::encode(&robot_udp::wire::Datagram {
        session: 9,
        sequence: 1,
        message: robot_udp::wire::Message::Poll {
            samples: 20,
            command: 0,
        },
    });
    let n = 100_000;
    for i in 0..n {
        let bytes: Vec<u8> = if i % 2 == 0 {
            (0..rng.below(200)).map(|_| rng.below(256) as u8).collect()
        } else {
            let mut b = valid.clone();
            let at = rng.below(b.len());
            b[at] ^= 1 + rng.below(255) as u8;
            b
        };
        host.socket.send(&bytes).expect("send");
        // Let the emulator keep up now and then (a socket buffer holds a few hundred).
        if i % 200 == 199 {
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }
    // Then a host as the bridge is: it is served.
    let mut robot = UdpRobot::connect(emulator.addr, 12, Patience::default()).expect("hello");
    protocol::Robot::reset(&mut robot, &Scenario::search(PegPreset::S1, 1e-3, 0, 1))
        .expect("reset");
    protocol::Robot::poll(&mut robot).expect("a step");
    let stats = emulator.stop();
    let refused: u64 = stats.rejected.values().sum();
    // Every datagram that arrived was refused but the bridge's (a hello, a reset, a poll, and
    // any retry while the emulator worked through the backlog). UDP on loopback may drop when
    // the receive buffer is full, so count what arrived.
    let accepted = stats.received - refused;
    let sent_by_bridge = robot.stats.requests + robot.stats.retries;
    assert!(
        (3..=sent_by_bridge).contains(&accepted),
        "{accepted} accepted: {stats:?}"
    );
    assert!(stats.received > n / 2, "{stats:?}");
    for r in ["bad_crc", "bad_magic", "too_short"] {
        assert!(
            stats.rejected.get(r).copied().unwrap_or(0) > 0,
            "{r}: {stats:?}"
        );
    }
}
