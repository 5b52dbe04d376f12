//! `tenon bench udp`: the bridge holding the 40 ms step against the emulator in real time on
//! loopback: the step's period as the host sees it (from one step's samples to the next's),
//! how many steps came late or failed, and how long commands waited for their cycle.

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use protocol::{Command, PegPreset, Robot, RobotError, STEP_PERIOD_S, Scenario};
use robot_udp::client::{Patience, UdpRobot};
use robot_udp::emulator::{EmulatorConfig, Faults, Pace, serve};
use serde::Serialize;
use sim_robot::{SimConfig, SimRobot};

#[derive(Serialize)]
pub struct UdpReport {
    pub bench: &'static str,
    pub pace: &'static str,
    pub cycles: usize,
    pub loss: f64,
    pub jitter_ms: f64,
    /// The host's step, from one step's samples in hand to the next's (the paper's 40 ms).
    pub cycle_ms_p50: f64,
    pub cycle_ms_p99: f64,
    pub cycle_ms_max: f64,
    /// Steps more than 2 ms longer than 40 ms.
    pub late_cycles: usize,
    /// Steps the bridge could not have within a step of their due time (each followed by a
    /// reset, as an episode would end).
    pub failed_cycles: usize,
    pub retries: u64,
    pub replies_dropped: u64,
    /// Cycles a step ran under the previous command before its own took effect (the link's
    /// round trip and the host's work between a step's samples and its next command).
    pub command_lag_cycles_mean: f64,
    pub command_lag_cycles_max: u64,
    /// Cycles the emulator ran more than a cycle after they were due.
    pub emulator_late_cycles: u64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

pub fn run(cycles: usize, faults: Faults, sim: SimConfig) -> Result<UdpReport> {
    faults.validate().map_err(|e| anyhow!("--{e}"))?;
    let socket = UdpSocket::bind("127.0.0.1:0").context("a loopback port")?;
    let addr = socket.local_addr()?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let mut robot = SimRobot::new(sim)?;
    let emulator = std::thread::spawn(move || {
        let config = EmulatorConfig {
            pace: Pace::RealTime,
            faults,
            ..EmulatorConfig::default()
        };
        serve(&socket, &mut robot, &config, &flag)
    });
    let result = drive(addr, cycles);
    stop.store(true, Ordering::Relaxed);
    let stats = emulator
        .join()
        .map_err(|_| anyhow!("the emulator's thread panicked"))?
        .context("the emulator's socket")?;
    let (periods, failed, bridge) = result?;
    let mut sorted = periods.clone();
    sorted.sort_by(f64::total_cmp);
    let step_ms = STEP_PERIOD_S * 1e3;
    let commanded = cycles.max(1) as f64;
    Ok(UdpReport {
        bench: "udp",
        pace: "realtime",
        cycles,
        loss: faults.loss,
        jitter_ms: faults.jitter_ms,
        cycle_ms_p50: percentile(&sorted, 0.50),
        cycle_ms_p99: percentile(&sorted, 0.99),
        cycle_ms_max: sorted.last().copied().unwrap_or(f64::NAN),
        late_cycles: periods.iter().filter(|p| **p > step_ms + 2.0).count(),
        failed_cycles: failed,
        retries: bridge.retries,
        replies_dropped: bridge.dropped.values().sum(),
        command_lag_cycles_mean: bridge.command_lag_cycles as f64 / commanded,
        command_lag_cycles_max: bridge.command_lag_max,
        emulator_late_cycles: stats.late_cycles,
    })
}

/// Presses the peg on the plate beside the hole for `cycles` steps; the periods between
/// steps in hand (ms), the failed cycles, and the bridge's counts.
fn drive(
    addr: std::net::SocketAddr,
    cycles: usize,
) -> Result<(Vec<f64>, usize, robot_udp::client::BridgeStats)> {
    let mut robot = UdpRobot::connect(addr, 0xbe_4c, Patience::default())
        .context("saying hello to the emulator")?;
    let scenario = Scenario::search(PegPreset::S1, 1e-3, 0, 1);
    let press = Command::new([0.0, 0.0, -20.0], [0.0; 2]);
    robot.reset(&scenario)?;
    robot.poll()?;
    let mut last = Instant::now();
    let mut periods = Vec::with_capacity(cycles);
    let mut failed = 0;
    while periods.len() + failed < cycles {
        let step = robot.send(&press).and_then(|()| robot.poll().map(|_| ()));
        match step {
            Ok(()) => {
                let now = Instant::now();
                periods.push(now.duration_since(last).as_secs_f64() * 1e3);
                last = now;
            }
            Err(RobotError::Link(why)) => {
                tracing::debug!(%why, "failed cycle");
                failed += 1;
                robot.reset(&scenario)?;
                robot.poll()?;
                last = Instant::now();
            }
            Err(e) => return Err(e.into()),
        }
    }
    let stats = robot.stats.clone();
    Ok((periods, failed, stats))
}
