//! Scripted policies for comparison and studies: the search follows the moment, the insertion
//! complies with it.
//!
//! Pressed off-centre, the peg rests on the side of the plate away from the hole, so the moment
//! the robot exerts about its sensor is offset × (−Fz ẑ) and z × M points at the hole
//! (docs/PAPER.md, Fig. 8; `sim-robot`'s moment tests). This policy moves along the larger component
//! of z × M = (−My, Mx). It knows nothing else: no memory, no position.

use crate::episode::Policy;
use crate::observation::Observation;

/// Moves toward the hole as the search state's moment says (actions 0 +x, 1 −x, 2 +y, 3 −y).
#[derive(Clone, Copy, Debug, Default)]
pub struct FollowMoment;

impl Policy for FollowMoment {
    fn act(&mut self, o: &Observation) -> usize {
        let (hx, hy) = (-o[4], o[3]);
        if hx.abs() >= hy.abs() {
            if hx > 0.0 { 0 } else { 1 }
        } else if hy > 0.0 {
            2
        } else {
            3
        }
    }
}

/// Like [`FollowMoment`], but on the moment about the peg tip: the sensor's moment less the
/// lever of the measured force about it, M_tip = M − r × F with r = (0, 0, −h) from the sensor
/// to the tip (h = `sensor_height_m`). While the peg slides, friction at the tip loads the
/// sensor with h·|F| (0.38 N·m at h = 0.1 m, μ·Fz = 3.8 N), twenty times the offset's own
/// moment; taking it out leaves the offset's sign.
#[derive(Clone, Copy, Debug)]
pub struct FollowTipMoment {
    /// Sensor origin above the peg tip, metres.
    pub sensor_height_m: f64,
}

impl FollowTipMoment {
    /// For a state whose moment is already about the tip (`SkillSpec::moment_reference_m` at
    /// the sensor's height): the moment about the point `height_m` above the tip, 0 for the tip
    /// itself (a point above the state's reference is a negative `sensor_height_m`).
    pub fn above_tip(height_m: f64) -> Self {
        Self {
            sensor_height_m: -height_m,
        }
    }

    /// The state `o` with its moment taken about the tip: M − r × F, r × F = (h·Fy, −h·Fx, 0)
    /// in the scaled units of the state.
    pub fn about_tip(&self, o: &Observation) -> Observation {
        use crate::observation::{FORCE_SCALE_N, MOMENT_SCALE_NM};
        let k = (self.sensor_height_m * FORCE_SCALE_N / MOMENT_SCALE_NM) as f32;
        let mut t = *o;
        t[3] = o[3] - k * o[1];
        t[4] = o[4] + k * o[0];
        t
    }
}

impl Policy for FollowTipMoment {
    fn act(&mut self, o: &Observation) -> usize {
        FollowMoment.act(&self.about_tip(o))
    }
}

/// Like [`FollowTipMoment`], but reading only the moment a slide leaves clean. A peg sliding
/// along x on the plate carries the friction μ·Fz at its face against the wrist's lateral
/// force at the grip: a couple about y, which the face's centre of pressure takes up, so the
/// tip's My then says how the peg slid, not where the hole is (RESULTS.md R-9: ±0.14–0.17 N·m against the offset's 0.01 N·m). Mx, about the axis
/// of the slide, carries no such couple and still points at the hole across it. So the
/// policy moves along x and y in turn, each step along the axis its previous slide did not
/// corrupt, in the direction of z × M_tip's component there; the first step as
/// [`FollowTipMoment`]. One bit of memory (the last axis); no position.
#[derive(Clone, Copy, Debug)]
pub struct FollowMomentAcrossSlide {
    /// The moment about the tip, and the first step.
    pub tip: FollowTipMoment,
    /// The axis of the previous step's slide: Some(true) x, Some(false) y.
    last_x: Option<bool>,
}

impl FollowMomentAcrossSlide {
    /// `sensor_height_m`: the sensor origin above the peg tip, metres.
    pub fn new(sensor_height_m: f64) -> Self {
        Self {
            tip: FollowTipMoment { sensor_height_m },
            last_x: None,
        }
    }

    /// Starts its alternation as if the previous step had slid along x (`true`) or y.
    pub fn set_last_axis(&mut self, x: bool) {
        self.last_x = Some(x);
    }
}

impl Policy for FollowMomentAcrossSlide {
    fn begin_episode(&mut self) {
        self.last_x = None;
    }

    fn act(&mut self, o: &Observation) -> usize {
        let t = self.tip.about_tip(o);
        // z × M = (−My, Mx) points at the hole.
        let (hx, hy) = (-t[4], t[3]);
        let a = match self.last_x {
            None => FollowMoment.act(&t),
            // After a slide along x, Mx is clean: move along y.
            Some(true) => {
                if hy > 0.0 {
                    2
                } else {
                    3
                }
            }
            Some(false) => {
                if hx > 0.0 {
                    0
                } else {
                    1
                }
            }
        };
        self.last_x = Some(a < 2);
        a
    }
}

/// Follows the moment to the hole's line, then reads across the slide, and breaks the dither
/// that leaves it beside the hole.
///
/// 1. As [`FollowTipMoment`] (the larger component of z × M) until an action reverses the
///    last one taken along its axis: the peg has passed the hole's coordinate on that axis.
///    Far from the hole the larger component, even along the slide, points the way
///    (RESULTS.md R-16: the follower's straight legs).
/// 2. From then on as [`FollowMomentAcrossSlide`], starting on the axis it did not just slide
///    along: near the hole only the component about the slide's axis is clean.
/// 3. Across the slide each axis dithers about the hole's coordinate, and a reversing step is
///    shorter than a continuing one (47 against 62–82 µm on the training cell), so the dither
///    can settle into a cycle whose positions straddle the hole without coming within the
///    clearance (S1: 5 µm radially). When the last p actions (p = 2 to 6) repeat the p before
///    and cancel on both axes, it repeats its previous action once instead: the longer step
///    shifts that axis's positions.
///
/// The lever from the state's reference point up to the one it reads (`sensor_height_m`
/// negative) is applied to the lateral force less the episode's first, at rest: what the slide
/// adds, whose couple the support carries; at rest the peg may carry a lateral force (a slope,
/// the tool's weight on a turned peg) that the orientation calibration has already balanced.
///
/// Memory: the first state's lateral force, the last action per axis, the phase, the last 12
/// actions. No position.
#[derive(Clone, Debug)]
pub struct ApproachThenAcross {
    tip: FollowTipMoment,
    /// The lateral force of the episode's first state, at rest: the lever correction is for
    /// the force the slide adds (its friction), not for what the peg carried at rest.
    tare: Option<[f32; 2]>,
    last: [Option<usize>; 2],
    previous: usize,
    /// Whether the approach has ended (phase 2 on).
    crossed: bool,
    across: FollowMomentAcrossSlide,
    history: Vec<usize>,
}

impl ApproachThenAcross {
    /// How far back the cycle test looks: two periods of the longest, 6.
    const HISTORY: usize = 12;

    /// `sensor_height_m` as in [`FollowTipMoment`] (negative: a point above the state's
    /// reference point; [`FollowTipMoment::above_tip`]).
    pub fn new(sensor_height_m: f64) -> Self {
        Self {
            tip: FollowTipMoment { sensor_height_m },
            tare: None,
            last: [None; 2],
            previous: 0,
            crossed: false,
            across: FollowMomentAcrossSlide::new(sensor_height_m),
            history: Vec::with_capacity(Self::HISTORY + 1),
        }
    }

    /// Whether the recent actions are a cycle of positions: a period of 2 to 6 actions,
    /// repeated, whose steps cancel on both axes.
    fn cycling(&self) -> bool {
        let (h, n) = (&self.history, self.history.len());
        let still = |w: &[usize]| {
            let count = |a: usize| w.iter().filter(|&&b| b == a).count();
            count(0) == count(1) && count(2) == count(3)
        };
        (2..=6).any(|p| n >= 2 * p && h[n - p..] == h[n - 2 * p..n - p] && still(&h[n - p..]))
    }

    fn across_act(&mut self, o: &Observation) -> usize {
        let a = match self.history.last().copied() {
            Some(a) if self.cycling() => {
                self.across.set_last_axis(a < 2);
                a
            }
            _ => self.across.act(o),
        };
        self.history.push(a);
        if self.history.len() > Self::HISTORY {
            self.history.remove(0);
        }
        a
    }
}

impl Policy for ApproachThenAcross {
    fn begin_episode(&mut self) {
        self.tare = None;
        self.last = [None; 2];
        self.previous = 0;
        self.crossed = false;
        self.across.begin_episode();
        self.history.clear();
    }

    fn act(&mut self, o: &Observation) -> usize {
        let tare = *self.tare.get_or_insert([o[0], o[1]]);
        let mut o = *o;
        o[0] -= tare[0];
        o[1] -= tare[1];
        let o = &o;
        if self.crossed {
            return self.across_act(o);
        }
        let a = self.tip.act(o);
        // Actions 0/1 are ±x and 2/3 ±y: a / 2 is the axis, a ^ 1 the reverse of a.
        if self.last[a / 2] == Some(a ^ 1) {
            self.crossed = true;
            self.across.set_last_axis(self.previous < 2);
            return self.across_act(o);
        }
        self.last[a / 2] = Some(a);
        self.previous = a;
        a
    }
}

/// Insertion by compliance (the remote-centre-compliance idea, Whitney 1982, as a policy):
/// while the moment about the tip exceeds `threshold` (in the state's scaled units, M / 0.2
/// N·m), rotate about the axis of its larger component so as to unload it (−Rd where M > 0);
/// otherwise push straight down. In two-point contact the wall's couple on the tilted peg
/// turns it toward the bore's axis, so unloading the moment aligns the peg. Actions of
/// eq. (2): 0 push, 1 +Rdx, 2 −Rdx, 3 +Rdy, 4 −Rdy. No memory, no position.
#[derive(Clone, Copy, Debug)]
pub struct ComplyWithMoment {
    pub threshold: f32,
}

impl Policy for ComplyWithMoment {
    fn act(&mut self, o: &Observation) -> usize {
        let (mx, my) = (o[3], o[4]);
        if mx.abs().max(my.abs()) < self.threshold {
            0
        } else if mx.abs() >= my.abs() {
            if mx > 0.0 { 2 } else { 1 }
        } else if my > 0.0 {
            4
        } else {
            3
        }
    }
}

/// The fixed search pattern of a vendor's force-controlled insertion function (the paper's
/// column (1), Yaskawa MotoFit; ABB's and FANUC's search functions offer the same): a square
/// spiral outward from the start at constant downward force, legs of 1, 1, 2, 2, 3, 3, …
/// times `leg_steps` steps along +x, +y, −x, −y, until the peg drops (the search's own Δzs
/// rule ends the episode). Open loop: it reads nothing but its own step count.
#[derive(Clone, Copy, Debug)]
pub struct SquareSpiral {
    /// Steps per unit of leg length (each step moves the peg about admittance × Fd × 40 ms).
    pub leg_steps: usize,
    step: usize,
}

impl SquareSpiral {
    pub fn new(leg_steps: usize) -> Self {
        Self {
            leg_steps: leg_steps.max(1),
            step: 0,
        }
    }

    /// The action of step `k`: leg n (from 0) is ⌊n/2⌋ + 1 units long, its direction the
    /// n-th of +x, +y, −x, −y (the search's actions 0, 2, 1, 3).
    fn action_at(&self, k: usize) -> usize {
        let unit = self.leg_steps;
        let (mut leg, mut start) = (0usize, 0usize);
        loop {
            let len = (leg / 2 + 1) * unit;
            if k < start + len {
                return [0, 2, 1, 3][leg % 4];
            }
            start += len;
            leg += 1;
        }
    }
}

impl Policy for SquareSpiral {
    fn begin_episode(&mut self) {
        self.step = 0;
    }

    fn act(&mut self, _: &Observation) -> usize {
        let a = self.action_at(self.step);
        self.step += 1;
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moves_along_z_cross_m() {
        let mut p = FollowMoment;
        // Hole at −x: offset +x gives My > 0, z × M = (−My, Mx) = −x.
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0]), 1);
        // Hole at +y: offset −y gives Mx > 0.
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.5, 0.1, 0.0, 0.0]), 2);
    }

    #[test]
    fn above_the_tip_the_lateral_force_adds_its_lever() {
        // A state about the tip: My = 0.5 (0.1 N·m, hole at −x), Fx = +0.2 (4 N). About the
        // point 45 mm up, My − 0.045 m · 4 N = −0.08 N·m: −0.4 in state units, hole at +x.
        let o = [0.2, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0];
        assert_eq!(FollowTipMoment::above_tip(0.0).act(&o), 1);
        let t = FollowTipMoment::above_tip(0.045).about_tip(&o);
        assert!((t[4] + 0.4).abs() < 1e-6, "{t:?}");
        assert_eq!(FollowTipMoment::above_tip(0.045).act(&o), 0);
        // Mx + h·Fy about x.
        let o = [0.0, 0.2, -1.0, -0.5, 0.0, 0.0, 0.0];
        let t = FollowTipMoment::above_tip(0.045).about_tip(&o);
        assert!((t[3] - 0.4).abs() < 1e-6, "{t:?}");
    }

    #[test]
    fn across_the_slide_alternates_axes_and_reads_the_clean_component() {
        let mut p = FollowMomentAcrossSlide::new(0.0);
        p.begin_episode();
        // First step as FollowMoment: hole at −x (My > 0).
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.1, 0.5, 0.0, 0.0]), 1);
        // After an x-slide only Mx counts, however large My is: Mx < 0, hole at −y.
        assert_eq!(p.act(&[0.0, 0.0, -1.0, -0.01, 0.9, 0.0, 0.0]), 3);
        // After a y-slide only My counts: My < 0, hole at +x.
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.9, -0.01, 0.0, 0.0]), 0);
        // A new episode starts without memory.
        p.begin_episode();
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.5, 0.1, 0.0, 0.0]), 2);
    }

    #[test]
    fn approaches_to_the_first_reversal_then_reads_across_and_breaks_cycles() {
        let mut p = ApproachThenAcross::new(0.0);
        p.begin_episode();
        // Hole at −x (My > 0) and a little −y: the larger component, −x, twice.
        let west = [0.0, 0.0, -1.0, -0.1, 0.5, 0.0, 0.0];
        assert_eq!(p.act(&west), 1);
        assert_eq!(p.act(&west), 1);
        // Along y (Mx dominates, hole at +y), still the approach: no reversal on y yet.
        let north = [0.0, 0.0, -1.0, 0.5, 0.1, 0.0, 0.0];
        assert_eq!(p.act(&north), 2);
        // The larger component says +x: a reversal of the last x action. Across the slide
        // now, from the axis not just slid along (y was): x, in the direction My gives (+x).
        let east = [0.0, 0.0, -1.0, 0.1, -0.5, 0.0, 0.0];
        assert_eq!(p.act(&east), 0);
        // After an x-slide only Mx counts: Mx > 0, hole at +y, whatever My says.
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.01, 0.9, 0.0, 0.0]), 2);
        // A fresh episode: −x, then +x is a reversal at once; across from y, by Mx (+y).
        p.begin_episode();
        assert_eq!(p.act(&west), 1);
        assert_eq!(p.act(&east), 2);
        // The state pointing z × M = (hx, hy).
        let at = |hx: f32, hy: f32| [0.0, 0.0, -1.0, 0.5 * hy, -0.5 * hx, 0.0, 0.0];
        // A dither about the hole: +y (above), then −x, −y, +x, +y, −x, −y, +x: the period
        // 2 1 3 0 twice, its steps cancelling, positions repeating.
        for a in [1, 3, 0, 2, 1, 3, 0] {
            let toward = if a % 2 == 0 { 1.0 } else { -1.0 };
            assert_eq!(p.act(&at(toward, toward)), a);
        }
        // The cycle is broken: the previous action (+x) once more, whatever the state says.
        assert_eq!(p.act(&at(1.0, -1.0)), 0);
        // Then across the slide again, from y (x was just slid along): Mx says −y.
        assert_eq!(p.act(&at(1.0, -1.0)), 3);
    }

    #[test]
    fn the_approach_levers_only_the_force_the_slide_adds() {
        // 45 mm above the tip: 4.5 state units of My per unit of Fx. The first state carries
        // Fx = 0.2 at rest (a slope, the tool's weight): tared, it moves no reading, and
        // My = 0.5 says −x.
        let mut p = ApproachThenAcross::new(-0.045);
        p.begin_episode();
        assert_eq!(p.act(&[0.2, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0]), 1);
        // Untared, the same state reads My = 0.5 − 0.9: +x.
        let mut untared = FollowTipMoment::above_tip(0.045);
        assert_eq!(untared.act(&[0.2, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0]), 0);
        // Sliding along y adds Fy = 0.2 (Fx stays at rest's): Mx −0.5 + 0.9 says +y, and My
        // keeps its 0.1 (untared, 0.1 − 0.9 would make +x the larger).
        let sliding = [0.2, 0.2, -1.0, -0.5, 0.1, 0.0, 0.0];
        assert_eq!(p.act(&sliding), 2);
        assert_eq!(untared.act(&sliding), 0);
    }

    #[test]
    fn complies_with_the_larger_moment_and_pushes_when_unloaded() {
        let mut p = ComplyWithMoment { threshold: 0.2 };
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.1, -0.1, 0.0, 0.0]), 0);
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 3.0, -1.0, 0.0, 0.0]), 2);
        assert_eq!(p.act(&[0.0, 0.0, -1.0, -3.0, 1.0, 0.0, 0.0]), 1);
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.5, 2.0, 0.0, 0.0]), 4);
        assert_eq!(p.act(&[0.0, 0.0, -1.0, 0.5, -2.0, 0.0, 0.0]), 3);
    }

    #[test]
    fn the_spiral_walks_legs_of_growing_length_in_turn() {
        let mut p = SquareSpiral::new(1);
        p.begin_episode();
        let o = [0.0; 7];
        let path: Vec<usize> = (0..12).map(|_| p.act(&o)).collect();
        // +x, +y, −x −x, −y −y, +x +x +x, +y +y +y
        assert_eq!(path, [0, 2, 1, 1, 3, 3, 0, 0, 0, 2, 2, 2]);
        let mut p = SquareSpiral::new(2);
        let path: Vec<usize> = (0..6).map(|_| p.act(&o)).collect();
        assert_eq!(path, [0, 0, 2, 2, 1, 1]);
        p.begin_episode();
        assert_eq!(p.act(&o), 0, "each episode starts the pattern again");
    }
}

/// What a hand-written search program is built with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProgramParams {
    /// The spiral's steps per unit of leg length.
    pub leg_steps: usize,
    /// Height above the tip of the point a moment-following search reads the moment about,
    /// metres (0: the tip, where the state's moment already is).
    pub about_m: f64,
}

/// A hand-written search program `tenon baseline --search NAME` runs: one entry of
/// [`SEARCH_PROGRAMS`], the one place a new baseline is registered.
pub struct SearchProgram {
    /// The name `--search` takes and the report files carry.
    pub name: &'static str,
    /// What it does, for `--help`.
    pub about: &'static str,
    /// Whether it reads the moment (and so `--moment-about` applies).
    pub reads_moment: bool,
    /// The program, for one cell.
    pub make: fn(&ProgramParams) -> Box<dyn Policy>,
    /// Its description in a report, given the moment it reads ("the moment about the tip").
    pub describe: fn(&str) -> String,
}

/// The hand-written search programs, by name.
pub const SEARCH_PROGRAMS: &[SearchProgram] = &[
    SearchProgram {
        name: "spiral",
        about: "a vendor's fixed pattern: a square spiral outward at constant downward force, stopping on the Pz drop",
        reads_moment: false,
        make: |p| Box::new(SquareSpiral::new(p.leg_steps)),
        describe: |_| "square spiral".to_string(),
    },
    SearchProgram {
        name: "moment",
        about: "follow the moment about the tip toward the hole",
        reads_moment: true,
        // The state's moment is already about the tip (`SkillSpec::moment_reference_m`).
        make: |p| Box::new(FollowTipMoment::above_tip(p.about_m)),
        describe: |moment| format!("follow {moment}"),
    },
    SearchProgram {
        name: "across-slide",
        about: "follow the tip's moment across the slide, x and y in turn, each step reading only the component the previous slide's friction couple leaves clean (for converged contacts, the default's two sweeps)",
        reads_moment: true,
        // A point above the state's reference is a negative sensor height.
        make: |p| Box::new(FollowMomentAcrossSlide::new(-p.about_m)),
        describe: |moment| format!("follow {moment} across the slide, x and y in turn"),
    },
    SearchProgram {
        name: "approach",
        about: "follow the moment to the hole's line on one axis (the first reversal), then across the slide, breaking the dither's cycles of positions beside the hole by one continuing step (for converged contacts, about the grip on the flat plate)",
        reads_moment: true,
        make: |p| Box::new(ApproachThenAcross::new(-p.about_m)),
        describe: |moment| {
            format!(
                "follow {moment} to the first reversal, then across the slide, breaking the dither's cycles"
            )
        },
    },
];

/// The search program named `name`, or an error listing the names.
pub fn search_program(name: &str) -> Result<&'static SearchProgram, String> {
    SEARCH_PROGRAMS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| {
            let names: Vec<&str> = SEARCH_PROGRAMS.iter().map(|p| p.name).collect();
            format!(
                "{name}: no such search program (choose {})",
                names.join(", ")
            )
        })
}
