//! Prints the figures behind the sim-robot issue's tests (a study; the tests assert them):
//! `cargo run --release -p sim-robot --example figures`.
use protocol::{Command, PegPreset, Robot, SAMPLES_PER_STEP, Scenario, ScenarioKind};
use sim_robot::{SimConfig, SimRobot};

fn exact() -> SimConfig {
    SimConfig::without_errors()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let press = Command::new([0.0, 0.0, -20.0], [0.0, 0.0]);
    for peg in [PegPreset::S1, PegPreset::S2] {
        let mut r = SimRobot::new(exact())?;
        r.reset(&Scenario {
            kind: ScenarioKind::Explicit {
                tip_position_m: [0.0; 3],
                peg_tilt_rad: [0.0, 0.0],
            },
            ..Scenario::search(peg, 1e-3, 0, 5)
        })?;
        let (mut t, mut wall) = (None, 0.0f64);
        while r.time_s() < 3.0 && t.is_none() {
            r.send(&press)?;
            for _ in 0..SAMPLES_PER_STEP {
                r.run_cycles(1)?;
                let st = r.true_state();
                if st.deepest_on_wall {
                    wall = wall.max(st.max_penetration);
                }
                if t.is_none() && -st.tip_in_plate.z >= 19e-3 {
                    t = Some(r.time_s());
                }
            }
        }
        println!(
            "{peg:?}: aligned 19 mm insertion {:?} s, worst wall penetration {:.3} µm",
            t,
            wall * 1e6
        );
    }
    let mut r = SimRobot::new(SimConfig {
        press_force_n: 30.0,
        ..exact()
    })?;
    r.reset(&Scenario::search(PegPreset::S1, 5e-3, 3, 2))?;
    let mut worst = 0.0f64;
    for _ in 0..10 {
        r.send(&Command::new([0.0, 0.0, -30.0], [0.0, 0.0]))?;
        r.poll()?;
        worst = worst.max(r.true_state().max_penetration);
    }
    println!("plate penetration at 30 N: {:.3} µm", worst * 1e6);
    for f in [10.0, 20.0, 30.0] {
        let mut r = SimRobot::new(SimConfig {
            press_force_n: f,
            ..exact()
        })?;
        r.reset(&Scenario::search(PegPreset::S1, 1e-3, 0, 11))?;
        r.send(&Command::new([0.0, 0.0, -f], [0.0, 0.0]))?;
        r.poll()?;
        r.send(&Command::new([0.0, 0.0, -f], [0.0, 0.0]))?;
        let s = r.poll()?;
        let m = s.iter().map(|s| s.moment_nm[1]).sum::<f64>() / 20.0;
        println!("1 mm offset, Fz {f} N: My = {m:.4} N·m");
    }
    let mut worst: f64 = 0.0;
    for d0 in [1e-3, 3e-3] {
        for dir in 0..16u8 {
            let mut r = SimRobot::new(exact())?;
            r.reset(&Scenario::search(PegPreset::S1, d0, dir, 11))?;
            r.send(&press)?;
            r.poll()?;
            r.send(&press)?;
            let s = r.poll()?;
            let mx = s.iter().map(|s| s.moment_nm[0]).sum::<f64>() / 20.0;
            let my = s.iter().map(|s| s.moment_nm[1]).sum::<f64>() / 20.0;
            let a = dir as f64 * std::f64::consts::TAU / 16.0;
            // z × M points at the hole, at −offset.
            let cos = (-my * -a.cos() + mx * -a.sin()) / (mx * mx + my * my).sqrt();
            worst = worst.max(cos.clamp(-1.0, 1.0).acos().to_degrees());
        }
    }
    println!(
        "hole direction from the moment, 16 directions at 1 and 3 mm: worst error {worst:.2}°"
    );
    let mut r = SimRobot::new(exact())?;
    r.reset(&Scenario::search(PegPreset::S1, 1e-3, 0, 11))?;
    let mut line = String::new();
    for _ in 0..10 {
        r.send(&press)?;
        let s = r.poll()?;
        line += &format!(
            " {:.4}",
            s.iter().map(|s| s.moment_nm[1]).sum::<f64>() / 20.0
        );
    }
    println!("1 mm offset, 20 N, My per step over 0.4 s:{line}");
    let mut r = SimRobot::new(exact())?;
    r.reset(&Scenario::insertion(
        PegPreset::S2,
        1.6f64.to_radians(),
        0.0,
        4,
    ))?;
    let l2 = r.geometry().two_point_depth(1.6f64.to_radians());
    let mut first = None;
    for _ in 0..75 {
        r.send(&press)?;
        for _ in 0..SAMPLES_PER_STEP {
            r.run_cycles(1)?;
            let st = r.true_state();
            if first.is_none() && st.two_point {
                first = Some(-st.tip_in_plate.z);
            }
        }
    }
    println!(
        "S2 at 1.6°: two-point contact at {:.3} mm (Whitney l2 {:.3} mm), stuck at {:.3} mm",
        first.unwrap_or(f64::NAN) * 1e3,
        l2 * 1e3,
        -r.true_state().tip_in_plate.z * 1e3
    );
    Ok(())
}
