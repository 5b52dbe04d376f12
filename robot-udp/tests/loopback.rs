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
    assert_eq!(remote.stats.retries, 0, "{:?}", remote.stats);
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
