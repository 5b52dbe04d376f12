use protocol::{Command, PegPreset, Robot, Scenario, ScenarioKind};
use sim_robot::{SimConfig, SimRobot};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut r = SimRobot::new(SimConfig::default())?;
    // Search start, 1 mm, pressed.
    let t0 = std::time::Instant::now();
    r.reset(&Scenario::search(PegPreset::S1, 1e-3, 0, 1))?;
    println!("reset {:?}", t0.elapsed());
    let st = r.true_state();
    println!("search start: tip {:?} pen {:.3e} F {:?} M {:?}", st.tip, st.max_penetration, st.force, st.moment);
    for k in 0..5 {
        r.send(&Command::new([0.0, 0.0, -20.0], [0.0, 0.0]))?;
        let s = r.poll()?;
        let st = r.true_state();
        println!("k{k} F {:?} M {:?} P {:?} tip {:?} pen {:.3e}", s[19].force_n, s[19].moment_nm, s[19].tip_position_m, st.tip, st.max_penetration);
    }
    let t0 = std::time::Instant::now();
    for k in 0..40 {
        r.send(&Command::new([-20.0, 0.0, -20.0], [0.0, 0.0]))?;
        let s = r.poll()?;
        let st = r.true_state();
        if k % 4 == 0 { println!("move k{k} F {:?} M {:?} P {:?} tip {:?} pen {:.3e}", s[19].force_n, s[19].moment_nm, s[19].tip_position_m, st.tip, st.max_penetration); }
    }
    println!("40 steps {:?}", t0.elapsed());
    // Aligned insertion.
    let sc = Scenario { kind: ScenarioKind::Explicit { tip_position_m: [0.0, 0.0, -0.5e-3], peg_tilt_rad: [0.0, 0.0] }, ..Scenario::insertion(PegPreset::S1, 0.0, 0.0, 3) };
    r.reset(&sc)?;
    let t0 = std::time::Instant::now();
    let mut t_done = None;
    for k in 0..60 {
        r.send(&Command::new([0.0, 0.0, -20.0], [0.0, 0.0]))?;
        let s = r.poll()?;
        let st = r.true_state();
        if k % 5 == 0 { println!("ins k{k} F {:?} P {:?} tip {:?} pen {:.3e} wall {}", s[19].force_n, s[19].tip_position_m, st.tip, st.max_penetration, st.deepest_on_wall); }
        if t_done.is_none() && st.tip.z <= -19e-3 { t_done = Some(r.time_s()); }
    }
    println!("insert done at {:?} wall {:?}", t_done, t0.elapsed());
    Ok(())
}
