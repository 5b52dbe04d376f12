use protocol::{PegPreset, Scenario, ScenarioKind, Robot};
use sim_robot::{SimConfig, SimRobot};
fn main() -> Result<(), Box<dyn std::error::Error>> {
    for sub in [8usize, 4, 1] {
        let cfg = SimConfig { substeps: sub, ..SimConfig::default() };
        let mut r = SimRobot::new(cfg)?;
        let sc = Scenario { kind: ScenarioKind::Explicit { tip_position_m: [0.0, 0.0, 5e-3], peg_tilt_rad: [0.0, 0.0] }, ..Scenario::insertion(PegPreset::S1, 0.0, 0.0, 3) };
        r.reset(&sc)?;
        let t0 = std::time::Instant::now();
        r.run_cycles(5000)?;
        println!("free air substeps {sub}: {:.1} us/cycle", t0.elapsed().as_secs_f64() * 1e6 / 5000.0);
    }
    Ok(())
}
