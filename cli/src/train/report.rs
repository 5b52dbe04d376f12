//! `DIR/report.md`, the run's last word: per Table II case, its skills measured end to end as
//! `tenon eval` measures them (the greedy search from the case's start, the greedy insertion
//! from wherever it left the peg) on trials no stage trained or evaluated on, the moment
//! baseline beside them, the histograms of their times (Fig. 10) and the learning curves
//! (Fig. 9).

use actor::curriculum::{CASE_NAMES, Stage};
use anyhow::{Context, Result};
use protocol::Skill;
use protocol::rng::SplitMix64;
use skills::network::QNetwork;

use super::TrainOptions;
use crate::eval::{PaperCaseArg, TABLE_HEADER, after_training, histogram_name};

/// The Table II cases in `CASE_NAMES` order.
const CASES: [PaperCaseArg; 3] = [
    PaperCaseArg::Paper1,
    PaperCaseArg::PaperA,
    PaperCaseArg::PaperB,
];

/// The network of the last stage of `skill` that drew case `i` (for paper-A the search from
/// 3 mm), as `results.md` chooses.
fn last_of(trained: &[(Stage, QNetwork)], skill: Skill, i: usize) -> Option<QNetwork> {
    trained
        .iter()
        .rev()
        .find(|(s, _)| s.spec.skill == skill && s.cases.contains(&i))
        .map(|(_, n)| n.clone())
}

/// Measures the trained skills per case and writes `DIR/report.md`; returns its text.
pub fn write(opts: &TrainOptions, trained: &[(Stage, QNetwork)]) -> Result<String> {
    // Trials draw from their own streams of this seed: no stage's scenarios.
    let seed = SplitMix64::new(opts.seed, 0x4e1d).next_u64();
    let trials = opts.eval_episodes;
    let mut rows = String::new();
    let mut histograms = Vec::new();
    for (i, name) in CASE_NAMES.iter().enumerate() {
        let nets = (
            last_of(trained, Skill::Search, i),
            last_of(trained, Skill::Insertion, i),
        );
        let (Some(search), Some(insertion)) = nets else {
            rows.push_str(&format!(
                "| {name}: not trained (it needs a search and an insertion stage) | | | | | | |\n"
            ));
            continue;
        };
        let settings = (
            opts.search_drop_mm,
            opts.rotation_step_deg,
            opts.calibrate_orientation,
        );
        let measured = after_training(
            &opts.out,
            &opts.sim,
            CASES[i],
            (search, insertion),
            (trials, seed),
            settings,
        )
        .with_context(|| format!("measuring {name} end to end"))?;
        rows.push_str(&measured.concat());
        for prefix in ["eval", "baseline-moment"] {
            let file = histogram_name(prefix, name);
            histograms.push(format!("![{file}]({file})"));
        }
    }
    let curves: Vec<String> = trained
        .iter()
        .map(|(s, _)| format!("![{0}](learning-{0}.png)", s.name))
        .collect();
    let calibration = if opts.calibrate_orientation {
        "Before each search the robot calibrated its orientation on the plate (none needed on \
         the flat one; the time is `time_s.calibration` in the JSON, not in the search's, as the \
         paper's calibration is not in its Table II); `--no-calibration` searches with the \
         paper's vertical peg."
    } else {
        "The searches ran with the paper's vertical peg (`--no-calibration`)."
    };
    let text = format!(
        "# Table II, end to end\n\n\
         {trials} trials per case (seed {seed}, scenarios no stage trained or evaluated on): the \
         greedy search from the case's start, then the greedy insertion from wherever it left \
         the peg, as `tenon eval` runs them; beside them the moment-following baseline \
         (`tenon baseline --search moment`). Found / entered / straddled: searches that met the \
         search's rule, and of those the ones the simulator says were in the bore or only on \
         its mouth. Times: means of the successful trials, the paper's beside. Details per case \
         in `eval-<case>.json` and `baseline-moment-<case>.json`. {calibration}\n\n\
         {TABLE_HEADER}{rows}\n\
         ## Times (Fig. 10)\n\n\
         Per case, the learned skills and then the moment baseline: histograms of the search, \
         insertion and total times of the successful trials, their means and the paper's \
         marked.\n\n{}\n\n\
         ## Learning (Fig. 9)\n\n{}\n",
        histograms.join("\n"),
        curves.join("\n")
    );
    let path = opts.out.join("report.md");
    std::fs::write(&path, &text).with_context(|| format!("writing {}", path.display()))?;
    Ok(text)
}
