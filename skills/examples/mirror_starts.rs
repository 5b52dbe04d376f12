//! The tilted search's start states and their mirror images: a vertical S2 peg pressed with
//! 20 N on the 1.6° plate, 1 mm from the axis, and the same cell reflected in the line through
//! the hole's axis perpendicular to the offset (offset direction + 180°, tilt axis reflected
//! and reversed: ψ' = 2φ − ψ). The physics is mirror-symmetric, so the second start reads the
//! mirror image of the first: F reflected as a vector, M as a pseudovector (det·σ·M).
//! Where the peg straddles the mouth (the hole uphill), F lies nearly along the mirror line and
//! M nearly along the offset, so the two readings are nearly *the same* while the hole lies on
//! opposite sides: the start alone hardly tells which way to go. Where the uphill rim stands on
//! the plate (the hole downhill), the moment is the tilt's (across the slope) and says where
//! uphill is; two such starts read the same where the hole lies across the slope.
//! No sensor noise and no robot error here.
//! `cargo run --release -p skills --example mirror_starts`
use protocol::{PegPreset, Robot, Scenario};
use sim_robot::{SimConfig, SimRobot};
use skills::SkillSpec;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cfg = SimConfig {
        lateral_admittance_m_s_n: 1.25e-4,
        robot_accuracy_mm: 0.0,
        force_noise_n: 0.0,
        moment_noise_nm: 0.0,
        ..SimConfig::default()
    };
    let spec = SkillSpec {
        moment_reference_m: cfg.sensor_height_mm * 1e-3,
        ..SkillSpec::search(1e-3)
    };
    let mut r = SimRobot::new(cfg)?;
    println!("state units: F / 20 N, M about the tip / 0.2 N·m; tip in the plate frame, mm");
    for (k, psi) in [
        (0u8, 0.3f64),
        (3, 1.0),
        (5, 2.0),
        (9, 4.0),
        (12, 5.5),
        (2, 2.9),
        (14, 0.2),
    ] {
        let phi = k as f64 * std::f64::consts::TAU / 16.0;
        for (dir, axis) in [(k, psi), ((k + 8) % 16, 2.0 * phi - psi)] {
            let sc =
                Scenario::search(PegPreset::S2, 1e-3, dir, 5).with_tilt(1.6f64.to_radians(), axis);
            r.reset(&sc)?;
            let o = skills::observe(&spec, &r.poll()?).ok_or("no state")?;
            let t = r.true_state();
            println!(
                "direction {dir:2}, tilt axis {:4.2} rad: tip [{:+.3} {:+.3} {:+.3}]  F [{:+.4} {:+.4}]  M [{:+.3} {:+.3}]  ({})",
                axis.rem_euclid(std::f64::consts::TAU),
                t.tip_in_plate.x * 1e3,
                t.tip_in_plate.y * 1e3,
                t.tip_in_plate.z * 1e3,
                o[0],
                o[1],
                o[3],
                o[4],
                if o[3].hypot(o[4]) > 1.3 {
                    "rim on the plate"
                } else {
                    "straddling"
                }
            );
        }
    }
    Ok(())
}
