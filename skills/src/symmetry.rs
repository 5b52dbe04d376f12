//! The cell's symmetry in the plate's plane, for data augmentation.
//!
//! The flat cell is unchanged by the eight rotations and reflections of the square (the
//! dihedral group D4) about the bore's axis, and so is the distribution of tilted cells,
//! whose tilt axis is drawn uniformly. A state and an action seen in one frame are therefore a
//! state and an action of the same task in every transformed frame, with the same reward:
//! forces and positions transform as vectors, v′ = Q v; moments and rotation steps as
//! pseudovectors (the cross product of two vectors), m′ = det(Q)·Q m. The search's four
//! actions are force directions (vectors); the insertion's are rotation steps (pseudovectors).
//!
//! ```
//! use skills::symmetry::{transform_action, transform_observation};
//! use skills::Skill;
//! // A quarter turn: +x becomes +y, and a moment about x becomes a moment about y.
//! assert_eq!(transform_action(Skill::Search, 1, 0), Some(2));
//! let o = transform_observation(Skill::Search, 1, &[1.0, 0.0, -1.0, 0.5, 0.0, 0.0, 0.0]);
//! assert_eq!(o, [0.0, 1.0, -1.0, 0.0, 0.5, 0.0, 0.0]);
//! ```

use crate::observation::Observation;
use crate::spec::Skill;

/// The group's size: rotations by 0°, 90°, 180°, 270°, each with or without the reflection
/// x → −x.
pub const SYMMETRIES: usize = 8;

/// The 2 × 2 matrix of element `g` (taken modulo 8): R(g·90°) for g < 4, R((g−4)·90°)·S with
/// S = diag(−1, 1) after.
fn matrix(g: usize) -> [[f32; 2]; 2] {
    let g = g % SYMMETRIES;
    let (c, s) = match g % 4 {
        0 => (1.0, 0.0),
        1 => (0.0, 1.0),
        2 => (-1.0, 0.0),
        _ => (0.0, -1.0),
    };
    let r = [[c, -s], [s, c]];
    if g < 4 {
        r
    } else {
        // R·S: the first column changes sign.
        [[-r[0][0], r[0][1]], [-r[1][0], r[1][1]]]
    }
}

fn apply(q: &[[f32; 2]; 2], v: [f32; 2]) -> [f32; 2] {
    [
        q[0][0] * v[0] + q[0][1] * v[1],
        q[1][0] * v[0] + q[1][1] * v[1],
    ]
}

fn det(q: &[[f32; 2]; 2]) -> f32 {
    q[0][0] * q[1][1] - q[0][1] * q[1][0]
}

/// The state in the frame of element `g`: [Fx, Fy] and [P̃x, P̃y] as vectors, [Mx, My] as a
/// pseudovector, Fz unchanged (eq. 1; eq. 11's zero entries stay zero).
pub fn transform_observation(_skill: Skill, g: usize, o: &Observation) -> Observation {
    let q = matrix(g);
    let d = det(&q);
    let f = apply(&q, [o[0], o[1]]);
    let m = apply(&q, [o[3], o[4]]);
    let p = apply(&q, [o[5], o[6]]);
    [f[0], f[1], o[2], d * m[0], d * m[1], p[0], p[1]]
}

/// The action in the frame of element `g`, or `None` for an index the skill does not have.
/// Search: 0 +x, 1 −x, 2 +y, 3 −y (force directions). Insertion: 0 none, 1 +Rdx, 2 −Rdx,
/// 3 +Rdy, 4 −Rdy (rotation steps, pseudovectors).
pub fn transform_action(skill: Skill, g: usize, a: usize) -> Option<usize> {
    const DIRECTIONS: [[f32; 2]; 4] = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];
    let q = matrix(g);
    let index = |v: [f32; 2]| DIRECTIONS.iter().position(|d| *d == v);
    match skill {
        Skill::Search => index(apply(&q, *DIRECTIONS.get(a)?)),
        Skill::Insertion => match a {
            0 => Some(0),
            1..=4 => {
                let r = apply(&q, DIRECTIONS[a - 1]);
                let d = det(&q);
                index([d * r[0], d * r[1]]).map(|i| i + 1)
            }
            _ => None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline::FollowTipMoment;
    use crate::episode::Policy;

    #[test]
    fn the_eight_elements_are_the_square_s_symmetries() {
        let mut seen = Vec::new();
        for g in 0..SYMMETRIES {
            let q = matrix(g);
            // Orthogonal with integer entries, all eight different.
            let qtq = [
                [
                    q[0][0] * q[0][0] + q[1][0] * q[1][0],
                    q[0][0] * q[0][1] + q[1][0] * q[1][1],
                ],
                [
                    q[0][1] * q[0][0] + q[1][1] * q[1][0],
                    q[0][1] * q[0][1] + q[1][1] * q[1][1],
                ],
            ];
            assert_eq!(qtq, [[1.0, 0.0], [0.0, 1.0]], "element {g}");
            assert!(!seen.contains(&q));
            seen.push(q);
            assert_eq!(det(&q), if g < 4 { 1.0 } else { -1.0 });
        }
    }

    #[test]
    fn actions_permute_and_the_identity_changes_nothing() {
        for skill in [Skill::Search, Skill::Insertion] {
            let n = if skill == Skill::Search { 4 } else { 5 };
            for g in 0..SYMMETRIES {
                let mut image: Vec<usize> = (0..n)
                    .map(|a| transform_action(skill, g, a).unwrap())
                    .collect();
                if g == 0 {
                    assert_eq!(image, (0..n).collect::<Vec<_>>());
                }
                image.sort();
                assert_eq!(image, (0..n).collect::<Vec<_>>(), "{skill:?} {g}");
            }
            assert_eq!(transform_action(skill, 3, n), None);
        }
        let o = [0.1, -0.2, -1.0, 0.3, -0.4, 1.0, 0.0];
        assert_eq!(transform_observation(Skill::Search, 0, &o), o);
        // Four quarter turns are the identity; a reflection twice is too.
        let mut r = o;
        for _ in 0..4 {
            r = transform_observation(Skill::Search, 1, &r);
        }
        assert_eq!(r, o);
        let m = transform_observation(
            Skill::Search,
            4,
            &transform_observation(Skill::Search, 4, &o),
        );
        assert_eq!(m, o);
    }

    /// The physics the transforms encode: following the moment about the tip toward the
    /// hole commutes with every symmetry. In a transformed frame the rule picks the
    /// transformed action, which holds only if moments transform as pseudovectors.
    #[test]
    fn following_the_moment_commutes_with_every_symmetry() {
        let mut rng = protocol::rng::SplitMix64::new(4, 4);
        let mut follow = FollowTipMoment {
            sensor_height_m: 0.0,
        };
        for _ in 0..500 {
            let o: Observation = std::array::from_fn(|_| rng.symmetric(1.0) as f32);
            let a = follow.act(&o);
            for g in 0..SYMMETRIES {
                let og = transform_observation(Skill::Search, g, &o);
                assert_eq!(
                    follow.act(&og),
                    transform_action(Skill::Search, g, a).unwrap(),
                    "element {g}, state {o:?}"
                );
            }
        }
    }
}
