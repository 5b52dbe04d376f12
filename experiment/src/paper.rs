//! The paper's results (docs/PAPER.md, "Results to reach and beat"), for the tables that
//! set tenon's beside them.

/// One Table II row of the paper: what the case is, and its mean search, insertion and total
/// times, s (100 trials each after learning, 100 % success in every case).
pub struct PaperCase {
    pub what: &'static str,
    pub search_s: f64,
    pub insertion_s: f64,
    pub total_s: f64,
}

/// Table II, in `actor::curriculum::CASE_NAMES` order (paper-1, paper-A, paper-B).
pub const TABLE_II: [PaperCase; 3] = [
    PaperCase {
        what: "10 µm, 0°, from 1 mm",
        search_s: 0.97,
        insertion_s: 1.40,
        total_s: 3.47,
    },
    PaperCase {
        what: "10 µm, 0°, from 3 mm",
        search_s: 2.26,
        insertion_s: 1.33,
        total_s: 4.68,
    },
    PaperCase {
        what: "20 µm, 1.6°, from 1 mm",
        search_s: 0.95,
        insertion_s: 2.31,
        total_s: 4.36,
    },
];

/// The Table II row of a case by its name (`paper-1`, `paper-A`, `paper-B`); `None` for any
/// other cell.
pub fn of_case(name: &str) -> Option<&'static PaperCase> {
    let i = actor::curriculum::CASE_NAMES
        .iter()
        .position(|c| *c == name)?;
    TABLE_II.get(i)
}
