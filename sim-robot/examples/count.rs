use protocol::{Command, PegPreset, Robot, Scenario};
use sim_robot::{SimConfig, SimRobot};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut r = SimRobot::new(SimConfig::default())?;
    for (name, sc, cmds) in [
        ("search", Scenario::search(PegPreset::S1, 1e-3, 3, 1), vec![Command::new([20.0, 0.0, -20.0], [0.0, 0.0]), Command::new([0.0, -20.0, -20.0], [0.0, 0.0])]),
        ("insert0", Scenario::insertion(PegPreset::S1, 0.0, 0.0, 2), vec![Command::new([0.0, 0.0, -20.0], [0.0, 0.0]), Command::new([0.0, 0.0, -20.0], [0.0035, 0.0])]),
        ("insert16", Scenario::insertion(PegPreset::S2, 1.6f64.to_radians(), 0.3, 2), vec![Command::new([0.0, 0.0, -20.0], [0.0, 0.0]), Command::new([0.0, 0.0, -20.0], [0.0, -0.0035])]),
    ] {
        r.reset(&sc)?;
        let (mut manifolds, mut points, mut solver, mut cycles) = (0usize, 0usize, 0usize, 0usize);
        let t0 = std::time::Instant::now();
        for k in 0..50 {
            r.send(&cmds[k % cmds.len()])?;
            for _ in 0..20 {
                r.run_cycles(1)?;
                let sc = r.solver_contacts();
                manifolds += sc.len();
                points += sc.iter().map(|m| m.2.len()).sum::<usize>();
                solver += sc.iter().map(|m| m.1).sum::<usize>();
                cycles += 1;
            }
        }
        let st = r.true_state();
        println!("{name}: per cycle manifolds {:.1} points {:.1} solver {:.1}; {:.0} us/cycle; tip {:?} axis {:?} pen {:.2e}", manifolds as f64 / cycles as f64, points as f64 / cycles as f64, solver as f64 / cycles as f64, t0.elapsed().as_secs_f64() * 1e6 / cycles as f64, st.tip_in_plate, st.axis_in_plate, st.max_penetration);
    }
    Ok(())
}
