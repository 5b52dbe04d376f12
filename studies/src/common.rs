//! What the studies share: `tenon train`'s cell and skill parameters, loading a trained
//! search, scripted policies, and printing positions.

use std::path::Path;

use actor::curriculum::SkillParams;
use anyhow::Result;
use protocol::Skill;
use protocol::rng::SplitMix64;
use sim_robot::SimConfig;
use skills::network::QNetwork;
use skills::{Observation, Policy};

/// The cell and the search's success rule, as `tenon train` has them by default.
#[derive(clap::Args, Clone, Debug)]
pub struct CellArgs {
    /// Lateral force gain of the controller, (m/s)/N (`tenon train`'s cell: 1.25e-4).
    #[arg(long, default_value_t = 1.25e-4)]
    pub lateral_gain: f64,
    /// The search's success drop Δzs, mm (the paper's 0.5).
    #[arg(long, default_value_t = 0.5)]
    pub drop_mm: f64,
    /// Gauss–Seidel sweeps of rapier's contact solver per substep (`SimConfig::pgs_iterations`;
    /// the cell's default, 2).
    #[arg(long, default_value_t = 2)]
    pub pgs_iterations: usize,
}

impl CellArgs {
    pub fn sim(&self) -> SimConfig {
        SimConfig {
            lateral_admittance_m_s_n: self.lateral_gain,
            pgs_iterations: self.pgs_iterations,
            ..SimConfig::default()
        }
    }

    /// The state's moment about the peg tip and Δzs, as `tenon train` sets them.
    pub fn skill_params(&self) -> SkillParams {
        SkillParams {
            moment_reference_m: self.sim().sensor_height_mm * 1e-3,
            search_drop_m: self.drop_mm * 1e-3,
            ..SkillParams::default()
        }
    }
}

/// A search network `tenon train` (or `search-study --save`) wrote, checked as `tenon eval`
/// checks it.
pub fn load_search(path: &Path) -> Result<QNetwork> {
    Ok(deploy::load_skill(path, Skill::Search)?)
}

/// A position in mm, as "[+x +y +z]".
pub fn mm(v: &sim_robot::Vector) -> String {
    format!("[{:+.3} {:+.3} {:+.3}]", v.x * 1e3, v.y * 1e3, v.z * 1e3)
}

/// Pushes straight down (the insertion's action 0).
pub struct Push;

impl Policy for Push {
    fn act(&mut self, _: &Observation) -> usize {
        0
    }
}

/// Uniformly random actions out of `actions`.
pub struct RandomActions(pub SplitMix64, pub usize);

impl Policy for RandomActions {
    fn act(&mut self, _: &Observation) -> usize {
        self.0.below(self.1)
    }
}

/// The peg of a study's tilted or flat cell: S2 (20 µm) on a tilted plate, as paper-B; S1
/// (10 µm) on the flat one, as paper-1.
pub fn peg_for_tilt(tilt_deg: f64) -> protocol::PegPreset {
    if tilt_deg > 0.0 {
        protocol::PegPreset::S2
    } else {
        protocol::PegPreset::S1
    }
}
