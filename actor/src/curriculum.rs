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

/// What the paper leaves open in the skills, set per run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkillParams {
    /// The insertion's rotation step Rd, radians.
    pub rotation_step_rad: f64,
    /// Where the state's moment is taken (`SkillSpec::moment_reference_m`), metres below the
    /// sensor's origin.
    pub moment_reference_m: f64,
}

impl Default for SkillParams {
    /// Rd = 0.2°, moments about the sensor's origin.
    fn default() -> Self {
        Self {
            rotation_step_rad: 0.2f64.to_radians(),
            moment_reference_m: 0.0,
        }
    }
}

/// The three stages in order.
pub fn curriculum(params: &SkillParams) -> Vec<Stage> {
    let mut insertion = SkillSpec::insertion();
    insertion.rotation_rad = params.rotation_step_rad;
    insertion.moment_reference_m = params.moment_reference_m;
    let search = |d0_m: f64| SkillSpec {
        moment_reference_m: params.moment_reference_m,
        ..SkillSpec::search(d0_m)
    };
    vec![
        Stage {
            name: "search-1mm",
            spec: search(1e-3),
            schedule: EpsilonSchedule::paper(),
            cases: &[0, 2],
            d0_m: 1e-3,
        },
        Stage {
            name: "search-3mm",
            spec: search(3e-3),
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
pub fn stage(name: &str, params: &SkillParams) -> Option<Stage> {
    curriculum(params).into_iter().find(|s| s.name == name)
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
