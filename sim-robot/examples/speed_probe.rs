use protocol::rng::SplitMix64;
use protocol::{Command, PegPreset, Robot, Scenario};
use sim_robot::{SimConfig, SimRobot};
use std::time::Instant;
fn main() {
    let mut robot = SimRobot::new(SimConfig::default()).unwrap();
    let mut rng = SplitMix64::new(7, 99);
    let modes: Vec<bool> = match std::env::args().nth(1).as_deref() {
        Some("search") => vec![true],
        Some("insert") => vec![false],
        _ => vec![true, false],
    };
    for search in modes {
        for case in 0..2 {
            let mut steps = 0u64;
            let mut wall = 0.0;
            let mut man = 0usize;
            let mut con = 0usize;
            for _ in 0..6 {
                let (peg, tilt) = match case {
                    0 | 1 => (PegPreset::S1, 0.0),
                    _ => (PegPreset::S2, 1.6f64.to_radians()),
                };
                let axis = rng.uniform() * std::f64::consts::TAU;
                let s = rng.next_u64();
                let sc = if search {
                    Scenario::search(
                        peg,
                        if case == 1 { 3e-3 } else { 1e-3 },
                        (rng.next_u64() % 16) as u8,
                        s,
                    )
                    .with_tilt(tilt, axis)
                } else {
                    Scenario::insertion(peg, tilt, axis, s)
                };
                robot.reset(&sc).unwrap();
                let t0 = Instant::now();
                for _ in 0..(if search { 100 } else { 300 }) {
                    let a = rng.next_u64();
                    let cmd = if search {
                        let s = if a & 1 == 0 { 20.0 } else { -20.0 };
                        if a & 2 == 0 {
                            Command::new([s, 0.0, -20.0], [0.0, 0.0])
                        } else {
                            Command::new([0.0, s, -20.0], [0.0, 0.0])
                        }
                    } else {
                        let r = 0.2f64.to_radians();
                        let rot = match a % 5 {
                            0 => [0.0, 0.0],
                            1 => [r, 0.0],
                            2 => [-r, 0.0],
                            3 => [0.0, r],
                            _ => [0.0, -r],
                        };
                        Command::new([0.0, 0.0, -20.0], rot)
                    };
                    robot.send(&cmd).unwrap();
                    let smp = robot.poll().unwrap();
                    steps += 1;
                    let ms = robot.solver_manifolds();
                    man += ms.len();
                    con += ms.iter().map(|m| m.solver_contacts).sum::<usize>();
                    let p = smp[19].tip_position_m;
                    if search && (p[0] * p[0] + p[1] * p[1]).sqrt() > 10e-3 {
                        break;
                    }
                    if !search && -p[2] >= 19e-3 {
                        break;
                    }
                }
                wall += t0.elapsed().as_secs_f64();
            }
            println!(
                "search={search} case={case} steps={steps} us/step={:.0} rt={:.1} manifolds={:.1} contacts={:.1}",
                wall * 1e6 / steps as f64,
                steps as f64 * 0.04 / wall,
                man as f64 / steps as f64,
                con as f64 / steps as f64
            );
        }
    }
}
