//! A study of a vertical peg straddling the mouth of a tilted plate (a study, not a test):
//! the S2 peg placed at `offset` mm from the bore axis along the plate's slope, pressed with
//! 20 N for 1 s, then (with `slide` N) pushed across the mouth; prints the deepest analytic
//! penetration and where it lies.
//! `cargo run --release -p sim-robot --example straddle_probe -- [tilt_deg] [offset_mm] [slide_n] [lateral_gain]`
use protocol::{Command, PegPreset, Robot, Scenario, ScenarioKind};
use sim_robot::{SimConfig, SimRobot};

fn main() {
    let arg = |i: usize, d: f64| {
        std::env::args()
            .nth(i)
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let tilt = arg(1, 1.6).to_radians();
    let offset = arg(2, 0.8) * 1e-3;
    let slide = arg(3, 0.0);
    let cfg = SimConfig {
        lateral_admittance_m_s_n: arg(4, 1.25e-4),
        ..SimConfig::without_errors()
    };
    let mut r = SimRobot::new(cfg).expect("cell");
    // Tilt about world x: the slope runs along y. The tip starts 1 mm above the plate there.
    let z = -offset * tilt.tan() + 1e-3;
    let sc = Scenario {
        kind: ScenarioKind::Explicit {
            tip_position_m: [0.0, offset, z],
            peg_tilt_rad: [0.0, 0.0],
        },
        peg_diameter_m: PegPreset::S2.diameter_m(),
        plate_tilt_rad: tilt,
        tilt_axis_rad: 0.0,
        seed: 5,
    };
    // INSERTION=1: the S1 peg at the insertion start on the tilted plate instead.
    let sc = if std::env::var("INSERTION").is_ok() {
        Scenario::insertion(PegPreset::S1, tilt, 0.0, 4)
    } else {
        sc
    };
    r.reset(&sc).expect("reset");
    let press = Command::new([0.0, 0.0, -20.0], [0.0, 0.0]);
    let push = Command::new([0.0, -slide, -20.0], [0.0, 0.0]);
    for k in 0..100 {
        let c = if k < 25 || slide == 0.0 {
            &press
        } else {
            &push
        };
        r.send(c).expect("send");
        r.poll().expect("poll");
        let t = r.true_state();
        let cs = r.contacts(0.5e-6);
        let d = cs.iter().min_by(|a, b| a.dist.total_cmp(&b.dist));
        if std::env::var("CONTACTS").is_ok() {
            for c in r.contacts(5e-6) {
                println!(
                    "      dist {:+7.2} µm plate (rho {:.4} z {:+.4}) peg z {:+.4} mm n [{:+.3} {:+.3} {:+.3}]",
                    c.dist * 1e6,
                    c.on_plate.x.hypot(c.on_plate.y) * 1e3,
                    c.on_plate.z * 1e3,
                    c.on_peg.z * 1e3,
                    c.normal.x,
                    c.normal.y,
                    c.normal.z
                );
            }
        }
        println!(
            "k {k:3} tip plate [{:+.3} {:+.3} {:+.4}] mm  Fz {:+.2}  pen {:6.2} µm {}",
            t.tip_in_plate.x * 1e3,
            t.tip_in_plate.y * 1e3,
            t.tip_in_plate.z * 1e3,
            t.force.z,
            t.max_penetration * 1e6,
            d.map(|d| format!(
                "at rho {:.4} z {:+.4} n [{:+.2} {:+.2} {:+.2}]",
                d.on_plate.x.hypot(d.on_plate.y) * 1e3,
                d.on_plate.z * 1e3,
                d.normal.x,
                d.normal.y,
                d.normal.z
            ))
            .unwrap_or_default()
        );
    }
}
