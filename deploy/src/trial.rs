//! One trial as a deployed cell runs it: the greedy search from the case's start, then the
//! greedy insertion from wherever the search left the peg (no reset between), with the paper's
//! kmax and success rules. Every rule reads only what the robot reports (its F/T readings and
//! encoder pose); a simulator's ground truth, where there is one, is for reports only and is
//! read by the caller's hook between the two skills.

use protocol::{Robot, Scenario, ScenarioKind};
use serde::Serialize;
use skills::{EpisodeError, EpisodeOutcome, EpisodeRecord, Policy, SkillSpec};
use skills::{continue_episode, run_episode};

/// Why a trial failed, as the robot sees it (the first thing that went wrong).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// The search reached its kmax without Pz falling Δzs.
    SearchTimeout,
    /// The search left the safe boundary D.
    LeftSafeBoundary,
    /// The insertion ended at kmax without going down (eq. 7's r = −1).
    InsertionStuck,
    /// The insertion ended at kmax part of the way down.
    InsertionTimeout,
}

impl Failure {
    /// The name the trial files give it.
    pub fn name(self) -> &'static str {
        match self {
            Self::SearchTimeout => "search_timeout",
            Self::LeftSafeBoundary => "left_safe_boundary",
            Self::InsertionStuck => "insertion_stuck",
            Self::InsertionTimeout => "insertion_timeout",
        }
    }
}

/// What one trial did; times are the robot's seconds (40 ms a step).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Trial {
    pub success: bool,
    pub failure: Option<Failure>,
    pub search_s: f64,
    /// The orientation calibration before the search (0 when off); not in `search_s`, as the
    /// paper's calibration is not in its Table II.
    pub calibration_s: f64,
    /// `None` when the search failed and no insertion ran.
    pub insertion_s: Option<f64>,
    /// The start's direction from the hole (one of 16, × 22.5° from +x) and the plate's tilt
    /// axis, degrees from +x.
    pub direction: u8,
    pub tilt_axis_deg: f64,
    /// Each skill's actions as digits (the indices of its action set, `SkillSpec::command`).
    pub search_actions: String,
    pub insertion_actions: Option<String>,
}

/// A skill's actions as digits (both skills have fewer than ten).
pub fn digits(record: &EpisodeRecord) -> String {
    record
        .steps
        .iter()
        .map(|s| char::from_digit(s.action as u32, 36).unwrap_or('?'))
        .collect()
}

/// The two skills' specifications, search first.
pub type Specs<'a> = (&'a SkillSpec, &'a SkillSpec);

/// One trial: the search from `sc`, then (if it succeeded) the insertion from wherever it left
/// the peg. `between` sees the robot and the search's record after the search, before the
/// insertion's first command (a simulator's ground truth is read there, for reports).
pub fn run<R: Robot + ?Sized>(
    robot: &mut R,
    (search_spec, insertion_spec): Specs,
    (search, insertion): (&mut dyn Policy, &mut dyn Policy),
    sc: &Scenario,
    between: &mut dyn FnMut(&R, &EpisodeRecord),
) -> Result<Trial, EpisodeError> {
    let found = run_episode(robot, search_spec, search, sc)?;
    between(robot, &found);
    let direction = match sc.kind {
        ScenarioKind::Search { direction, .. } => direction,
        _ => 0,
    };
    let mut trial = Trial {
        success: false,
        failure: None,
        search_s: found.duration_s,
        calibration_s: found.calibration_s,
        insertion_s: None,
        direction,
        tilt_axis_deg: sc.tilt_axis_rad.to_degrees(),
        search_actions: digits(&found),
        insertion_actions: None,
    };
    trial.failure = match found.outcome {
        EpisodeOutcome::Success => None,
        EpisodeOutcome::Timeout => Some(Failure::SearchTimeout),
        EpisodeOutcome::OutOfBounds => Some(Failure::LeftSafeBoundary),
    };
    if trial.failure.is_some() {
        return Ok(trial);
    }
    let ins = continue_episode(robot, insertion_spec, insertion, &found)?;
    trial.insertion_actions = Some(digits(&ins));
    trial.insertion_s = Some(ins.duration_s);
    trial.success = ins.outcome == EpisodeOutcome::Success;
    trial.failure = match (trial.success, ins.reward) {
        (true, _) => None,
        (false, r) if r <= -1.0 => Some(Failure::InsertionStuck),
        (false, _) => Some(Failure::InsertionTimeout),
    };
    Ok(trial)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_s_name_is_the_one_the_trial_files_give_it() {
        for f in [
            Failure::SearchTimeout,
            Failure::LeftSafeBoundary,
            Failure::InsertionStuck,
            Failure::InsertionTimeout,
        ] {
            assert_eq!(serde_json::to_value(f).ok(), Some(f.name().into()));
        }
    }
}
