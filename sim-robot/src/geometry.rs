//! Exact geometry of the peg and the bored plate.
//!
//! Both parts are solids of revolution, so the distance from any point to either surface is
//! the 2-D distance, in the point's meridian half-plane (ρ, z), to the part's profile: the
//! closest point of a surface of revolution lies in the meridian plane of the query point.
//! No faceting is involved: the contact points handed to rapier lie exactly on the true
//! cylinder, bore and chamfer surfaces, and their separations are exact to f64 rounding.
//!
//! Frames:
//! - plate frame: z up, origin at the centre of the bore's mouth, bore along −z;
//! - peg frame: origin at the centre of the peg's bottom face (the tip), axis +z.

use rapier3d_f64::math::Vector;

/// Dimensions of the cell, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CellGeometry {
    /// Radius of the bore (Table I: 35.000 mm diameter).
    pub bore_radius: f64,
    /// Depth of the blind bore, down to its floor (Table I: 20 mm).
    pub bore_depth: f64,
    /// 45° chamfer on the bore's mouth, radial size (0: sharp edge).
    pub bore_chamfer: f64,
    /// Half of the plate's side (the plate is square).
    pub plate_half_width: f64,
    /// Radius of the peg.
    pub peg_radius: f64,
    /// Length of the peg (Table I: 60 mm).
    pub peg_length: f64,
    /// 45° chamfer on the peg's bottom edge, radial size (0: sharp edge).
    pub peg_chamfer: f64,
}

/// A segment of a meridian profile with the solid's outward normal.
#[derive(Clone, Copy, Debug)]
struct Segment {
    a: [f64; 2],
    b: [f64; 2],
    n: [f64; 2],
    /// Whether points projecting onto this segment share one normal in 3-D (a plane face:
    /// the plate top, the peg's bottom face) or not (cylinders and cones).
    planar: bool,
}

/// Result of a point-to-profile query, in the meridian half-plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeridianHit {
    /// Signed distance, negative inside the solid.
    pub dist: f64,
    /// Closest point on the solid's boundary (ρ, z).
    pub closest: [f64; 2],
    /// Outward normal of the solid at the closest point (ρ, z components).
    pub normal: [f64; 2],
    /// Index of the profile segment the closest point lies on.
    pub segment: u8,
    /// Whether that segment is a plane in 3-D.
    pub planar: bool,
    /// Whether the closest point is a corner of the profile (an edge circle in 3-D).
    pub vertex: bool,
}

/// The meridian profile of a solid of revolution: a polygon with convex corners only (both
/// of ours are), and a predicate telling whether a meridian point is inside.
#[derive(Clone, Debug)]
pub struct Profile {
    segments: Segments,
    kind: ProfileKind,
}

/// A profile's segments, held inline (the narrow phase builds the peg's profile every physics
/// step, so it should not allocate): at most five, the plate's with a chamfer.
#[derive(Clone, Copy, Debug)]
struct Segments {
    items: [Segment; 5],
    len: usize,
}

impl Segments {
    fn new(first: Segment) -> Self {
        Self {
            items: [first; 5],
            len: 1,
        }
    }

    /// Appends a segment; the constructors below push at most four after the first.
    fn push(&mut self, s: Segment) {
        debug_assert!(
            self.len < self.items.len(),
            "a profile has at most 5 segments"
        );
        if let Some(slot) = self.items.get_mut(self.len) {
            *slot = s;
            self.len += 1;
        }
    }

    fn as_slice(&self) -> &[Segment] {
        &self.items[..self.len]
    }
}

#[derive(Clone, Copy, Debug)]
enum ProfileKind {
    /// Plate: inside when −depth < z < 0 and ρ > R(z).
    Plate { r: f64, depth: f64, chamfer: f64 },
    /// Peg: inside when 0 < z < length and ρ < r(z).
    Peg { r: f64, length: f64, chamfer: f64 },
}

const FRAC_1_SQRT_2: f64 = std::f64::consts::FRAC_1_SQRT_2;
/// Profiles are open toward large ρ for the plate; this stands in for "far away".
const FAR: f64 = 1.0;
/// Material under the blind bore's floor, metres.
pub const FLOOR_THICKNESS: f64 = 5e-3;
/// How far a segment's line must lie beyond the nearest segment so far before the query skips
/// it, metres: 1 pm, against roundings of 1e-16 m on the profiles' 1 m extent.
const LINE_BOUND_MARGIN: f64 = 1e-12;

impl Profile {
    /// The plate with its blind bore: top face, optional mouth chamfer, bore wall, bore
    /// floor, and the plate's underside `floor_thickness` below the floor.
    pub fn plate(g: &CellGeometry) -> Self {
        let (r, h, c) = (g.bore_radius, g.bore_depth, g.bore_chamfer);
        let bottom = h + FLOOR_THICKNESS;
        let mut segments = Segments::new(Segment {
            a: [r + c, 0.0],
            b: [FAR, 0.0],
            n: [0.0, 1.0],
            planar: true,
        });
        if c > 0.0 {
            segments.push(Segment {
                a: [r, -c],
                b: [r + c, 0.0],
                n: [-FRAC_1_SQRT_2, FRAC_1_SQRT_2],
                planar: false,
            });
        }
        segments.push(Segment {
            a: [r, -h],
            b: [r, -c],
            n: [-1.0, 0.0],
            planar: false,
        });
        segments.push(Segment {
            a: [0.0, -h],
            b: [r, -h],
            n: [0.0, 1.0],
            planar: true,
        });
        segments.push(Segment {
            a: [0.0, -bottom],
            b: [FAR, -bottom],
            n: [0.0, -1.0],
            planar: true,
        });
        Self {
            segments,
            kind: ProfileKind::Plate {
                r,
                depth: h,
                chamfer: c,
            },
        }
    }

    /// The peg: bottom face, optional bottom chamfer, side, top face.
    pub fn peg(g: &CellGeometry) -> Self {
        let (r, l, c) = (g.peg_radius, g.peg_length, g.peg_chamfer);
        let mut segments = Segments::new(Segment {
            a: [0.0, 0.0],
            b: [r - c, 0.0],
            n: [0.0, -1.0],
            planar: true,
        });
        if c > 0.0 {
            segments.push(Segment {
                a: [r - c, 0.0],
                b: [r, c],
                n: [FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
                planar: false,
            });
        }
        segments.push(Segment {
            a: [r, c],
            b: [r, l],
            n: [1.0, 0.0],
            planar: false,
        });
        segments.push(Segment {
            a: [0.0, l],
            b: [r, l],
            n: [0.0, 1.0],
            planar: true,
        });
        Self {
            segments,
            kind: ProfileKind::Peg {
                r,
                length: l,
                chamfer: c,
            },
        }
    }

    /// Whether the meridian point is strictly inside the solid.
    pub fn contains(&self, rho: f64, z: f64) -> bool {
        match self.kind {
            ProfileKind::Plate { r, depth, chamfer } => {
                z < 0.0
                    && z > -(depth + FLOOR_THICKNESS)
                    && (z < -depth || rho > r + (chamfer + z).max(0.0))
            }
            ProfileKind::Peg { r, length, chamfer } => {
                z > 0.0 && z < length && rho < r - (chamfer - z).max(0.0)
            }
        }
    }

    /// Signed distance, closest point and outward normal for a meridian point (ρ ≥ 0).
    pub fn query(&self, rho: f64, z: f64) -> MeridianHit {
        self.query_pruned(rho, z, true)
    }

    /// [`Profile::query`], optionally without skipping the segments whose line lies beyond
    /// the nearest one so far (the unpruned query is the reference the pruned one is tested
    /// against).
    fn query_pruned(&self, rho: f64, z: f64, prune: bool) -> MeridianHit {
        let mut best = MeridianHit {
            dist: f64::INFINITY,
            closest: [0.0, 0.0],
            normal: [0.0, 1.0],
            segment: 0,
            planar: true,
            vertex: false,
        };
        let mut best_t_interior = true;
        for (i, s) in self.segments.as_slice().iter().enumerate() {
            // The distance to a segment is at least the distance to its line (along its unit
            // normal): a segment that cannot beat the nearest so far is skipped. The margin is
            // a thousand times the rounding of either figure, so the result is the one the
            // full comparison gives, to the bit (tested).
            let line = ((rho - s.a[0]) * s.n[0] + (z - s.a[1]) * s.n[1]).abs();
            if prune && line > best.dist + LINE_BOUND_MARGIN {
                continue;
            }
            let d = [s.b[0] - s.a[0], s.b[1] - s.a[1]];
            let len2 = d[0] * d[0] + d[1] * d[1];
            let t = (((rho - s.a[0]) * d[0] + (z - s.a[1]) * d[1]) / len2).clamp(0.0, 1.0);
            let c = [s.a[0] + t * d[0], s.a[1] + t * d[1]];
            let dist = ((rho - c[0]).powi(2) + (z - c[1]).powi(2)).sqrt();
            if dist < best.dist {
                best = MeridianHit {
                    dist,
                    closest: c,
                    normal: s.n,
                    segment: i as u8,
                    planar: s.planar,
                    vertex: false,
                };
                best_t_interior = t > 0.0 && t < 1.0;
            }
        }
        if self.contains(rho, z) {
            // Inside, the closest boundary point lies inside a segment (at convex corners) or
            // on the floor's inner corner, where the nearer segment's normal is kept.
            best.dist = -best.dist;
        } else if !best_t_interior && best.dist > 1e-15 {
            // Outside, nearest to a corner: the normal points from the corner to the point.
            best.normal = [
                (rho - best.closest[0]) / best.dist,
                (z - best.closest[1]) / best.dist,
            ];
            best.planar = false;
            best.vertex = true;
        }
        best
    }
}

/// A 3-D point query against a solid of revolution about the local z axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    pub dist: f64,
    /// Closest point on the surface, local frame.
    pub closest: Vector,
    /// Outward unit normal at that point, local frame.
    pub normal: Vector,
    pub segment: u8,
    pub planar: bool,
    /// The closest point is an edge circle of the part (a corner of its profile).
    pub vertex: bool,
}

/// A point's distance from the axis of revolution.
fn meridian_radius(p: Vector) -> f64 {
    (p.x * p.x + p.y * p.y).sqrt()
}

/// The signed distance of [`query_surface`] alone, to the bit.
pub fn surface_distance(profile: &Profile, p: Vector) -> f64 {
    profile.query(meridian_radius(p), p.z).dist
}

/// Lifts a meridian query to 3-D: the closest point and normal lie in the meridian plane.
pub fn query_surface(profile: &Profile, p: Vector) -> SurfaceHit {
    let rho = meridian_radius(p);
    let hit = profile.query(rho, p.z);
    // On the axis every meridian plane is as good; x is chosen.
    let (ex, ey) = if rho > 1e-12 {
        (p.x / rho, p.y / rho)
    } else {
        (1.0, 0.0)
    };
    SurfaceHit {
        dist: hit.dist,
        closest: Vector::new(hit.closest[0] * ex, hit.closest[0] * ey, hit.closest[1]),
        normal: Vector::new(hit.normal[0] * ex, hit.normal[0] * ey, hit.normal[1]),
        segment: hit.segment,
        planar: hit.planar,
        vertex: hit.vertex,
    }
}

impl CellGeometry {
    /// Whitney's entry limit (1982): a peg tilted by θ relative to the bore can enter only
    /// if cos θ > d/D.
    pub fn entry_limit_rad(&self) -> f64 {
        (self.peg_radius / self.bore_radius).acos()
    }

    /// Whitney's depth of two-point contact at relative tilt θ (Whitney 1982, quasi-static
    /// insertion): l₂ = (2R − r(cos θ + sec θ)) / tan θ with R the bore and r the peg radius,
    /// ≈ cD/θ for small θ (0.72 mm for 20 µm clearance at 1.6°).
    pub fn two_point_depth(&self, theta: f64) -> f64 {
        let (big_r, r) = (self.bore_radius, self.peg_radius);
        (2.0 * big_r - r * (theta.cos() + 1.0 / theta.cos())) / theta.tan()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> CellGeometry {
        CellGeometry {
            bore_radius: 17.5e-3,
            bore_depth: 20e-3,
            bore_chamfer: 0.0,
            plate_half_width: 50e-3,
            peg_radius: 17.495e-3,
            peg_length: 60e-3,
            peg_chamfer: 0.0,
        }
    }

    /// Skipping the segments that cannot be nearest changes no query's result, to the bit: on
    /// both profiles, sharp and chamfered, at points spread over the contact region from
    /// nanometres to centimetres off the surfaces.
    #[test]
    fn pruned_queries_equal_the_full_ones_to_the_bit() {
        let mut chamfered = cell();
        chamfered.bore_chamfer = 0.2e-3;
        chamfered.peg_chamfer = 0.1e-3;
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut uniform = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut compared = 0;
        for g in [cell(), chamfered] {
            for profile in [Profile::plate(&g), Profile::peg(&g)] {
                for _ in 0..20_000 {
                    // Near a corner or face at every scale: an offset of 10^-9..10^-2 m.
                    let scale = 10f64.powf(-9.0 + 7.0 * uniform());
                    let (base_rho, base_z) = match (uniform() * 4.0) as u32 {
                        0 => (g.bore_radius, 0.0),
                        1 => (g.peg_radius, 0.0),
                        2 => (g.bore_radius, -g.bore_depth / 2.0),
                        _ => (uniform() * 0.03, -uniform() * 0.03 + 0.005),
                    };
                    let rho = (base_rho + scale * (2.0 * uniform() - 1.0)).max(0.0);
                    let z = base_z + scale * (2.0 * uniform() - 1.0);
                    let (a, b) = (profile.query(rho, z), profile.query_pruned(rho, z, false));
                    assert!(
                        a.dist.to_bits() == b.dist.to_bits()
                            && a.closest.map(f64::to_bits) == b.closest.map(f64::to_bits)
                            && a.normal.map(f64::to_bits) == b.normal.map(f64::to_bits)
                            && (a.segment, a.planar, a.vertex) == (b.segment, b.planar, b.vertex),
                        "at ({rho:e}, {z:e}): {a:?} against {b:?}"
                    );
                    compared += 1;
                }
            }
        }
        assert_eq!(compared, 80_000);
    }

    #[test]
    fn plate_distances_are_exact_on_top_wall_and_corner() {
        let p = Profile::plate(&cell());
        // Above the top face.
        let h = p.query(20e-3, 3e-6);
        assert!((h.dist - 3e-6).abs() < 1e-15 && h.planar);
        // Inside the bore, 1 µm from the wall.
        let h = p.query(17.499e-3, -5e-3);
        assert!((h.dist - 1e-6).abs() < 1e-15, "{h:?}");
        assert_eq!(h.normal, [-1.0, 0.0]);
        // Penetrating the wall by 0.3 µm.
        let h = p.query(17.5003e-3, -5e-3);
        assert!((h.dist + 0.3e-6).abs() < 1e-15, "{h:?}");
        // Above and inside the mouth: nearest the corner, normal toward the point.
        let h = p.query(17.497e-3, 4e-6);
        assert!((h.dist - 5e-6).abs() < 1e-15, "{h:?}");
        assert!((h.normal[0] + 0.6).abs() < 1e-9 && (h.normal[1] - 0.8).abs() < 1e-9);
    }

    #[test]
    fn a_bore_of_revolution_has_no_faceting_error() {
        // A point at the same radius in any direction has the same distance to the wall, to
        // f64 rounding (a 256-stave bore would show a 1.3 µm sagitta here).
        let p = Profile::plate(&cell());
        let mut worst: f64 = 0.0;
        for k in 0..1000 {
            let a = k as f64 * 0.0123;
            let q = Vector::new(17.498e-3 * a.cos(), 17.498e-3 * a.sin(), -7e-3);
            let h = query_surface(&p, q);
            worst = worst.max((h.dist - 2e-6).abs());
            let back = h.closest + h.normal * h.dist;
            assert!((back - q).length() < 1e-15);
        }
        assert!(worst < 1e-12, "{worst}");
    }

    #[test]
    fn chamfered_profiles_have_their_cones() {
        let mut g = cell();
        g.bore_chamfer = 0.5e-3;
        g.peg_chamfer = 0.3e-3;
        let plate = Profile::plate(&g);
        // A point on the 45° cone's outward normal line, 2 µm out.
        let mid = [17.75e-3, -0.25e-3];
        let h = plate.query(mid[0] - 2e-6 * FRAC_1_SQRT_2, mid[1] + 2e-6 * FRAC_1_SQRT_2);
        assert!((h.dist - 2e-6).abs() < 1e-12, "{h:?}");
        assert!(!plate.contains(17.6e-3, -0.05e-3));
        assert!(plate.contains(17.9e-3, -0.2e-3));
        let peg = Profile::peg(&g);
        assert!(!peg.contains(17.4e-3, 0.05e-3));
        assert!(peg.contains(17.4e-3, 0.25e-3));
        let h = peg.query(17.1e-3, -1e-6);
        assert!((h.dist - 1e-6).abs() < 1e-15 && h.planar);
    }

    #[test]
    fn whitney_numbers_match_the_design_notes() {
        let g = CellGeometry {
            peg_radius: 17.490e-3,
            ..cell()
        };
        // 20 µm clearance at 1.6°: l₂ ≈ 0.72 mm; entry limit 1.94°.
        let l2 = g.two_point_depth(1.6f64.to_radians());
        assert!((l2 - 0.72e-3).abs() < 0.02e-3, "{l2}");
        assert!((g.entry_limit_rad().to_degrees() - 1.94).abs() < 0.01);
        let s1 = cell();
        assert!((s1.entry_limit_rad().to_degrees() - 1.37).abs() < 0.01);
    }
}
