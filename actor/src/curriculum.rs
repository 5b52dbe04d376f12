//! The paper's curriculum (PAPER.md, "Learning"): search at d0 = 1 mm from ε = 1.0; search at
//! d0 = 3 mm from those weights with ε restarting at 0.5; insertion with the search skill in
//! place. By default each episode draws its case from Table II's: 10 µm clearance at 0°, and
//! 20 µm at 1.6° about a random horizontal axis (the 3 mm case for the 3 mm stage).

use protocol::rng::SplitMix64;
use protocol::{PegPreset, Scenario, Skill};
use skills::{EpsilonSchedule, SkillSpec};

/// The paper's three Table II cases: (peg, plate tilt in degrees).
pub const CASES: [(PegPreset, f64); 3] = [
    (PegPreset::S1, 0.0),
    (PegPreset::S1, 0.0),
    (PegPreset::S2, 1.6),
];

/// One stage of the curriculum.
#[derive(Clone, Debug)]
pub struct Stage {
    pub name: &'static str,
    pub spec: SkillSpec,
    pub schedule: EpsilonSchedule,
    /// Which of [`CASES`] the stage draws from.
    pub cases: &'static [usize],
    pub d0_m: f64,
}

/// The three stages in order; `rotation_step_rad` is the insertion's Rd.
pub fn curriculum(rotation_step_rad: f64) -> Vec<Stage> {
    let mut insertion = SkillSpec::insertion();
    insertion.rotation_rad = rotation_step_rad;
    vec![
        Stage {
            name: "search-1mm",
            spec: SkillSpec::search(1e-3),
            schedule: EpsilonSchedule::paper(),
            cases: &[0, 2],
            d0_m: 1e-3,
        },
        Stage {
            name: "search-3mm",
            spec: SkillSpec::search(3e-3),
            schedule: EpsilonSchedule::later_stage(),
            cases: &[1],
            d0_m: 3e-3,
        },
        Stage {
            name: "insertion",
            spec: insertion,
            schedule: EpsilonSchedule::paper(),
            cases: &[0, 1, 2],
            d0_m: 0.0,
        },
    ]
}

/// The stage of this name, if the curriculum has one.
pub fn stage(name: &str, rotation_step_rad: f64) -> Option<Stage> {
    curriculum(rotation_step_rad)
        .into_iter()
        .find(|s| s.name == name)
}

/// The names, for messages.
pub const STAGE_NAMES: &str = "search-1mm, search-3mm, insertion";

impl Stage {
    /// Draws an episode's scenario: case, direction of the offset (one of 16), tilt axis.
    pub fn scenario(&self, rng: &mut SplitMix64) -> Scenario {
        let case = self.cases[rng.below(self.cases.len())];
        let (peg, tilt_deg) = CASES[case];
        let axis = rng.uniform() * std::f64::consts::TAU;
        let seed = rng.next_u64();
        match self.spec.skill {
            Skill::Search => Scenario::search(peg, self.d0_m, rng.below(16) as u8, seed)
                .with_tilt(tilt_deg.to_radians(), axis),
            Skill::Insertion => Scenario::insertion(peg, tilt_deg.to_radians(), axis, seed),
        }
    }
}
