//! The run's results against the paper's Table II (docs/PAPER.md, "Results to
//! reach and beat"): per case, the greedy success and mean time of the search and of the
//! insertion in the final evaluation of the stage that trained them, beside the paper's times.

use super::StageSummary;
use actor::curriculum::CASE_NAMES;
use protocol::Skill;

use crate::paper::TABLE_II as PAPER;

/// The last stage of `skill` whose final evaluation drew `case`: its success rate there and
/// the mean time of its successful episodes (`None` without a success). Stages run in
/// curriculum order, so for paper-A the search from 3 mm wins over the one from 1 mm.
fn result_of(stages: &[StageSummary], skill: Skill, case: &str) -> Option<(f64, Option<f64>)> {
    stages
        .iter()
        .rev()
        .filter(|s| s.skill == skill.name())
        .find_map(|s| {
            let rate = *s.greedy_success_by_case.get(case)?;
            Some((rate, s.greedy_mean_time_s_by_case.get(case).copied()))
        })
}

fn cell(result: Option<(f64, Option<f64>)>, paper_s: f64) -> String {
    match result {
        None => format!("not trained (paper {paper_s:.2} s)"),
        Some((rate, Some(t))) => {
            format!("{:.0} % in {t:.2} s (paper {paper_s:.2} s)", 100.0 * rate)
        }
        Some((rate, None)) => format!("{:.0} % (paper {paper_s:.2} s)", 100.0 * rate),
    }
}

/// The Markdown table that `tenon train` prints at its end and writes to `DIR/results.md`.
pub(super) fn table_ii(stages: &[StageSummary]) -> String {
    let mut out = String::from(
        "Table II: greedy success and mean time of the successful episodes in the final \
         evaluation of the stage that trained each skill, against the paper (100 trials, \
         100 % success in every case; its total adds about 1.1 s of approach and hand-over).\n\n\
         | case | search | insertion | search + insertion |\n|---|---|---|---|\n",
    );
    for (name, paper) in CASE_NAMES.iter().zip(&PAPER) {
        let search = result_of(stages, Skill::Search, name);
        let insertion = result_of(stages, Skill::Insertion, name);
        let total = match (search, insertion) {
            (Some((_, Some(s))), Some((_, Some(i)))) => {
                format!("{:.2} s (paper {:.2} s)", s + i, paper.total_s)
            }
            _ => format!("– (paper {:.2} s)", paper.total_s),
        };
        out.push_str(&format!(
            "| {name}: {} | {} | {} | {total} |\n",
            paper.what,
            cell(search, paper.search_s),
            cell(insertion, paper.insertion_s),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    fn stage(
        name: &'static str,
        skill: &'static str,
        cases: &[(&'static str, f64, Option<f64>)],
    ) -> StageSummary {
        StageSummary {
            stage: name,
            episodes: 230,
            episodes_to_95: None,
            kept_from_episode: None,
            greedy_success: 0.0,
            skill,
            greedy_success_by_case: cases.iter().map(|&(c, r, _)| (c, r)).collect(),
            greedy_mean_time_s: None,
            greedy_mean_time_s_by_case: cases
                .iter()
                .filter_map(|&(c, _, t)| Some((c, t?)))
                .collect::<BTreeMap<_, _>>(),
            updates: 0,
            wall_s: 0.0,
            accounting: None,
        }
    }

    fn row<'a>(table: &'a str, case: &str) -> &'a str {
        table
            .lines()
            .find(|l| l.starts_with(&format!("| {case}:")))
            .unwrap_or_else(|| panic!("no row for {case} in\n{table}"))
    }

    #[test]
    fn each_case_takes_the_last_stage_of_each_skill_that_evaluated_it() {
        let stages = [
            stage(
                "search-1mm",
                "search",
                &[("paper-1", 0.98, Some(0.85)), ("paper-B", 0.71, Some(1.02))],
            ),
            stage("search-3mm", "search", &[("paper-A", 0.81, Some(2.1))]),
            stage(
                "insertion",
                "insertion",
                &[
                    ("paper-1", 1.0, Some(1.2)),
                    ("paper-A", 0.97, Some(1.25)),
                    ("paper-B", 0.5, Some(2.0)),
                ],
            ),
        ];
        let t = table_ii(&stages);
        assert_eq!(
            row(&t, "paper-1"),
            "| paper-1: 10 µm, 0°, from 1 mm | 98 % in 0.85 s (paper 0.97 s) | 100 % in 1.20 s (paper 1.40 s) | 2.05 s (paper 3.47 s) |"
        );
        assert!(row(&t, "paper-A").contains("| 81 % in 2.10 s (paper 2.26 s) | 97 % in 1.25 s"));
        assert!(
            row(&t, "paper-B").contains(
                "| 71 % in 1.02 s (paper 0.95 s) | 50 % in 2.00 s (paper 2.31 s) | 3.02 s"
            )
        );
        // One skill per configuration: paper-A's search from 3 mm comes after the one from 1 mm.
        let per_config = [
            stage(
                "paper-A_search-1mm",
                "search",
                &[("paper-A", 0.9, Some(0.8))],
            ),
            stage(
                "paper-A_search-3mm",
                "search",
                &[("paper-A", 0.6, Some(2.5))],
            ),
        ];
        assert!(
            row(&table_ii(&per_config), "paper-A").contains("| 60 % in 2.50 s (paper 2.26 s) |")
        );
    }

    #[test]
    fn a_case_not_trained_or_never_successful_says_so() {
        let stages = [stage("search-1mm", "search", &[("paper-1", 0.0, None)])];
        let t = table_ii(&stages);
        assert_eq!(
            row(&t, "paper-1"),
            "| paper-1: 10 µm, 0°, from 1 mm | 0 % (paper 0.97 s) | not trained (paper 1.40 s) | – (paper 3.47 s) |"
        );
        assert!(
            row(&t, "paper-A")
                .contains("| not trained (paper 2.26 s) | not trained (paper 1.33 s) |")
        );
        assert_eq!(t.lines().filter(|l| l.starts_with("| paper-")).count(), 3);
    }
}
