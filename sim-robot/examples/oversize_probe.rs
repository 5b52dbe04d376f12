use protocol::{Command, Robot, Scenario, ScenarioKind, SAMPLES_PER_STEP};
use sim_robot::{SimConfig, SimRobot};
fn main() {
    let lat: f64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1.25e-4);
    let cfg = SimConfig { lateral_admittance_m_s_n: lat, ..SimConfig::without_errors() };
    let mut r = SimRobot::new(cfg).unwrap();
    r.reset(&Scenario { kind: ScenarioKind::Explicit { tip_position_m: [0.0, 0.0, 0.1e-3], peg_tilt_rad: [0.0, 0.0] }, peg_diameter_m: 35.010e-3, plate_tilt_rad: 0.0, tilt_axis_rad: 0.0, seed: 5 }).unwrap();
    let commands = [
        Command::new([0.0, 0.0, -20.0], [0.0, 0.0]),
        Command::new([0.0, 0.0, -60.0], [0.0, 0.0]),
        Command::new([20.0, 0.0, -20.0], [0.0, 0.0]),
        Command::new([-20.0, 0.0, -20.0], [0.0, 0.0]),
        Command::new([0.0, 20.0, -20.0], [0.0, 0.0]),
        Command::new([0.0, 0.0, -20.0], [0.0035, 0.0]),
        Command::new([0.0, 0.0, -20.0], [0.0, -0.0035]),
    ];
    for k in 0..70 {
        let c = commands[k % commands.len()];
        r.send(&c).unwrap();
        for _ in 0..SAMPLES_PER_STEP { r.run_cycles(1).unwrap(); }
        let t = r.true_state();
        println!("k {k} cmd {} tip [{:+.4} {:+.4} {:+.4}] mm axis [{:+.5} {:+.5}] pen {:.2} um wall {}", k % 7, t.tip_in_plate.x*1e3, t.tip_in_plate.y*1e3, t.tip_in_plate.z*1e3, t.axis_in_plate.x, t.axis_in_plate.y, t.max_penetration*1e6, t.deepest_on_wall);
    }
}
