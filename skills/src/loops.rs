//! Breaking a greedy policy's closed loops (beyond the paper).
//!
//! A greedy LSTM policy is deterministic: where the cell gives it the same readings again, it
//! can repeat a short cycle of actions for the rest of the episode. Measured on the default
//! skills (RESULTS.md R-22), every search timeout of `report.md`'s
//! trials is such a cycle, beside the hole: e.g. `321230` (−y, +y, −x, +y, −y, +x) repeated to
//! kmax with the tip 22 µm from the bore's axis. A cycle whose actions' commands add up to zero
//! goes nowhere: the robot has pushed itself around a closed loop.
//!
//! [`LoopBreak`] watches the actions the policy takes. When the greedy action would complete
//! the `repeats`-th run of such a closed loop (period 2 to `max_period`), it takes the action
//! of the next-highest Q instead, once; the loop's next run then starts from elsewhere. The rule
//! reads nothing but the actions the robot itself chose and their commands (eq. (2)'s table), so
//! a real robot applies it as the simulator does.

use crate::spec::{SkillError, SkillSpec};

/// The longest loop watched for, in actions. The default search's timeouts loop with periods
/// 4 and 6 (RESULTS.md R-22).
pub const DEFAULT_MAX_PERIOD: usize = 8;
/// A loop is broken on this run of it: the first repetition of a cycle that went nowhere.
pub const DEFAULT_REPEATS: usize = 2;

/// The loop watch of one greedy policy. See the module's doc.
#[derive(Clone, Debug)]
pub struct LoopBreak {
    /// Each action's command in the plate's plane: [Fdx, Fdy, Rdx, Rdy] (N, N, rad, rad),
    /// scaled so that each component is 0 or ±1.
    moves: Vec<[i64; 4]>,
    max_period: usize,
    repeats: usize,
    history: Vec<usize>,
    breaks: usize,
}

impl LoopBreak {
    /// The watch for `spec`'s actions, breaking a closed loop of period 2..=`max_period` on its
    /// `repeats`-th run.
    pub fn new(spec: &SkillSpec, max_period: usize, repeats: usize) -> Result<Self, SkillError> {
        if !(2..=32).contains(&max_period) {
            return Err(SkillError::Invalid(format!(
                "a loop's longest period is {max_period}; it must be 2 to 32 actions"
            )));
        }
        if !(2..=8).contains(&repeats) {
            return Err(SkillError::Invalid(format!(
                "a loop is broken on its run {repeats}; it must be 2 to 8"
            )));
        }
        let sign = |v: f64| -> i64 {
            if v > 0.0 {
                1
            } else if v < 0.0 {
                -1
            } else {
                0
            }
        };
        let moves = (0..spec.actions())
            .map(|a| {
                let c = spec.command(a)?;
                Ok([
                    sign(c.force_n[0]),
                    sign(c.force_n[1]),
                    sign(c.rotation_rad[0]),
                    sign(c.rotation_rad[1]),
                ])
            })
            .collect::<Result<Vec<_>, SkillError>>()?;
        Ok(Self {
            moves,
            max_period,
            repeats,
            history: Vec::new(),
            breaks: 0,
        })
    }

    /// The watch `tenon eval` and `deploy` put on a trained search: eq. (2)'s four actions
    /// (their directions depend on no parameter), [`DEFAULT_MAX_PERIOD`] and
    /// [`DEFAULT_REPEATS`].
    pub fn search() -> Result<Self, SkillError> {
        Self::new(
            &SkillSpec::search(1e-3),
            DEFAULT_MAX_PERIOD,
            DEFAULT_REPEATS,
        )
    }

    /// A new episode: the actions so far are forgotten.
    pub fn begin_episode(&mut self) {
        self.history.clear();
        self.breaks = 0;
    }

    /// Loops broken in this episode so far.
    pub fn breaks(&self) -> usize {
        self.breaks
    }

    /// The action to take, given this step's Q-values: their argmax, unless it completes a
    /// closed loop's `repeats`-th run; then the best other action.
    pub fn choose(&mut self, q: &[f32]) -> usize {
        let greedy = crate::network::argmax(q);
        let a = if q.len() > 1 && self.closes_loop(greedy) {
            self.breaks += 1;
            let mut best: Option<usize> = None;
            for (i, v) in q.iter().enumerate() {
                if i != greedy && best.is_none_or(|b| *v > q[b]) {
                    best = Some(i);
                }
            }
            best.unwrap_or(greedy)
        } else {
            greedy
        };
        self.history.push(a);
        a
    }

    /// Whether taking `a` now completes the `repeats`-th run of a closed loop.
    fn closes_loop(&self, a: usize) -> bool {
        let h = &self.history;
        let at = |i: usize| if i == h.len() { a } else { h[i] };
        let len = h.len() + 1;
        (2..=self.max_period).any(|p| {
            let n = p * self.repeats;
            if n > len {
                return false;
            }
            let first = len - n;
            let periodic = (first + p..len).all(|i| at(i) == at(i - p));
            if !periodic {
                return false;
            }
            let mut net = [0i64; 4];
            let mut moved = false;
            for i in first..first + p {
                let m = self.moves.get(at(i)).copied().unwrap_or([0; 4]);
                moved |= m != [0; 4];
                for (s, v) in net.iter_mut().zip(m) {
                    *s += v;
                }
            }
            moved && net == [0; 4]
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(w: &mut LoopBreak, greedy: &[usize]) -> Vec<usize> {
        greedy
            .iter()
            .map(|&g| {
                let mut q = [0.0f32; 4];
                q[g] = 1.0;
                // The runner-up is the action after the greedy one.
                q[(g + 1) % 4] = 0.5;
                w.choose(&q)
            })
            .collect()
    }

    #[test]
    fn a_closed_loop_is_broken_on_its_second_run() {
        let mut w = LoopBreak::new(&SkillSpec::search(1e-3), 8, 2).unwrap();
        // 3 2 1 2 3 0: −y +y −x +y −y +x, a closed loop (the seed-3 timeout's).
        let cycle = [3, 2, 1, 2, 3, 0];
        let greedy: Vec<usize> = cycle.iter().cycle().take(12).copied().collect();
        let taken = run(&mut w, &greedy);
        assert_eq!(&taken[..11], &greedy[..11]);
        assert_eq!(
            taken[11], 1,
            "the runner-up replaces the loop's last action"
        );
        assert_eq!(w.breaks(), 1);
        w.begin_episode();
        assert_eq!(w.breaks(), 0);
    }

    #[test]
    fn travel_is_not_a_loop() {
        let mut w = LoopBreak::new(&SkillSpec::search(1e-3), 8, 2).unwrap();
        // Straight (0 0 0 …), diagonal (2 0 2 0 …) and the 3 1 3 slant all go somewhere.
        for greedy in [vec![0; 30], [2, 0].repeat(15), [3, 1, 3].repeat(10)] {
            w.begin_episode();
            assert_eq!(run(&mut w, &greedy), greedy);
            assert_eq!(w.breaks(), 0);
        }
    }

    #[test]
    fn pushing_in_place_is_not_a_loop() {
        // The insertion's action 0 pushes without turning: repeating it is no loop, while
        // turning there and back (1 2 1 2) is.
        let mut w = LoopBreak::new(&SkillSpec::insertion(), 8, 2).unwrap();
        let q = |g: usize| {
            let mut q = [0.0f32; 5];
            q[g] = 1.0;
            q[0] = if g == 0 { 1.0 } else { 0.5 };
            q
        };
        let taken: Vec<usize> = [0; 20].iter().map(|&g| w.choose(&q(g))).collect();
        assert_eq!(taken, vec![0; 20]);
        w.begin_episode();
        let taken: Vec<usize> = [1, 2, 1, 2].iter().map(|&g| w.choose(&q(g))).collect();
        assert_eq!(taken, vec![1, 2, 1, 0]);
    }

    #[test]
    fn absurd_settings_are_errors() {
        let s = SkillSpec::search(1e-3);
        assert!(LoopBreak::new(&s, 1, 2).is_err());
        assert!(LoopBreak::new(&s, 33, 2).is_err());
        assert!(LoopBreak::new(&s, 8, 1).is_err());
        assert!(LoopBreak::new(&s, 8, 9).is_err());
    }
}
