use protocol::{Command, PegPreset, Robot, Scenario};
use sim_robot::{SimConfig, SimRobot};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let fx: f64 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(-20.0);
    let mut cfg = SimConfig::default();
    cfg.robot_accuracy_mm = 0.0;
    let mut r = SimRobot::new(cfg)?;
    r.reset(&Scenario::search(PegPreset::S1, 1e-3, 0, 1))?;
    r.send(&Command::new([fx, 0.0, -20.0], [0.0, 0.0]))?;
    let mut last_x = 1.0;
    for c in 0..4000 {
        r.run_cycles(1)?;
        let st = r.true_state();
        if st.tip.x.abs() < 0.06e-3 || (c % 50 == 0) {
            println!("c{c} x {:.6} mm z {:.6} mm axis {:.2e},{:.2e} pen {:.2e} wall {} F {:?}", st.tip.x*1e3, st.tip.z*1e3, st.axis.x, st.axis.y, st.max_penetration, st.deepest_on_wall, st.force);
        }
        if (50..53).contains(&c) { for m in r.solver_contacts() { println!("   n {:.3?} sc {} pts {:?}", m.0, m.1, m.2); } }
        if st.tip.z < -0.5e-3 { println!("DROPPED at c{c} x {:.6}", st.tip.x*1e3); break; }
        if st.tip.x < -0.5e-3 && last_x > -0.5e-3 { println!("passed"); }
        last_x = st.tip.x;
        if st.tip.x < -2e-3 { break; }
    }
    Ok(())
}
