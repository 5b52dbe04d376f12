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
/// tip's My then says how the peg slid, not where the hole is (docs/RESULTS.md, "two
/// Gauss–Seidel sweeps": ±0.14–0.17 N·m against the offset's 0.01 N·m). Mx, about the axis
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
}

impl FollowMomentAcrossSlide {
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
