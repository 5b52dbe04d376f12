//! The simulated robot cell: plate on a goniometer, peg in a compliant gripper on a 6-axis
//! F/T sensor on the flange of a position-servoed arm, run by a hybrid position/force
//! controller at 500 Hz (docs/PAPER.md, "Sensing and timing").
//!
//! Bodies in rapier: the plate (fixed, tilted by the goniometer about a horizontal axis through
//! the mouth's centre), the flange (kinematic: the servoed arm follows its setpoint exactly),
//! and the peg (dynamic, steel). The wrist is a rapier joint with all six axes free and a
//! force-based spring-damper motor on each, solved implicitly inside rapier's substeps; the
//! sensor reads the wrench that spring transmits, as a strain-gauge sensor does.

use protocol::{
    Command, Robot, RobotError, SAMPLE_PERIOD_S, SAMPLES_PER_STEP, Scenario, ScenarioKind,
    SensorSample,
};
use rapier3d_f64::math::{Pose, Rotation, Vector};
use rapier3d_f64::parry::query::{DefaultQueryDispatcher, QueryDispatcher};
use rapier3d_f64::prelude::*;
use rapier3d_f64::utils::OrthonormalBasis;

use crate::config::SimConfig;
use crate::contact::{BoredPlate, PegHoleDispatcher, peg_plate_contacts, tip_from_cylinder};
use crate::geometry::{CellGeometry, Profile};
use protocol::rng::SplitMix64;

const GRAVITY: f64 = 9.81;
/// Largest lateral travel of the peg per physics step at the mouth, metres (see `entry_split`).
const ENTRY_STEP: f64 = 4e-6;
/// At most this many physics steps per configured step at the mouth.
const MAX_ENTRY_SPLIT: usize = 8;
/// Random streams of one scenario seed.
const STREAM_ROBOT_ERROR: u64 = 1;
const STREAM_SENSOR: u64 = 2;
const STREAM_FRICTION: u64 = 3;

/// The true physical state of the cell, for tests and studies (a real robot has none).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrueState {
    /// Peg tip (bottom-face centre) in the world frame, metres.
    pub tip: Vector,
    /// Peg axis in the world frame.
    pub axis: Vector,
    /// Peg tip in the plate's frame (z along the bore axis, mouth at 0).
    pub tip_in_plate: Vector,
    /// Peg axis in the plate's frame.
    pub axis_in_plate: Vector,
    /// Deepest penetration among the current peg–plate contacts, metres (0 when none).
    pub max_penetration: f64,
    /// Whether the deepest contact lies on the bore wall (or a chamfer) rather than a face.
    pub deepest_on_wall: bool,
    /// Two-point contact (Whitney): touching contacts (within 0.5 µm) on the wall or mouth
    /// whose horizontal normals point against each other.
    pub two_point: bool,
    /// Robot force on the environment, world frame, without sensor noise or quantisation, N.
    pub force: Vector,
    /// Moment at the sensor origin, world frame, without noise, N·m.
    pub moment: Vector,
}

/// Touching: a contact whose separation is below this counts as one, metres (the tolerance
/// of [`TrueState::two_point`]).
const TOUCH: f64 = 0.5e-6;

/// Whether a contact is on the bore's wall or a chamfer rather than a face: its normal within
/// 64° of horizontal (plate frame).
fn on_wall(c: &crate::contact::PegPlateContact) -> bool {
    c.normal.z.abs() < 0.9
}

/// The peg–plate contact over every physics step since the last reset (settling included) or
/// [`SimRobot::clear_contact_watch`], from the analytic contacts at the end of each step: what
/// a reading every 2 ms cycle, or every 40 ms RL step, would miss. Kept while
/// [`SimRobot::watch_contacts`] is on (tests and studies; a real robot has none).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ContactWatch {
    /// Physics steps watched (adaptive splitting at the mouth included).
    pub steps: u64,
    /// Deepest penetration of any contact at the end of any step, metres.
    pub max_penetration: f64,
    /// Where it was: the contact point on the plate, plate frame, and the physics step (of
    /// `steps`) it ended.
    pub deepest_at: Vector,
    pub deepest_step: u64,
    /// Deepest penetration of a contact on the bore's wall or a chamfer (normal within 64° of
    /// horizontal, as [`TrueState::deepest_on_wall`]), metres.
    pub max_wall_penetration: f64,
    /// Steps that ended with a contact on the wall (or a chamfer) touching.
    pub wall_contact_steps: u64,
    /// Steps that ended with any contact touching.
    pub contact_steps: u64,
    /// Simulated time watched, seconds.
    pub time_s: f64,
    /// What the plate's contacts gave the peg over that time, from rapier's impulses
    /// ([`SimRobot::contact_wrench`] × each step's duration): linear impulse (N·s) and angular
    /// impulse about the sensor origin (N·m·s), world frame. Over an interval the peg's
    /// momentum changes little in, divided by `time_s` they are the mean contact wrench that
    /// statics balances against the sensor's.
    pub impulse: Vector,
    pub angular_impulse: Vector,
}

impl ContactWatch {
    fn record(&mut self, contacts: &[crate::contact::PegPlateContact]) {
        self.steps += 1;
        let (mut any, mut wall) = (false, false);
        for c in contacts.iter().filter(|c| c.dist < TOUCH) {
            let depth = (-c.dist).max(0.0);
            if depth > self.max_penetration {
                self.max_penetration = depth;
                self.deepest_at = c.on_plate;
                self.deepest_step = self.steps;
            }
            any = true;
            if on_wall(c) {
                self.max_wall_penetration = self.max_wall_penetration.max(depth);
                wall = true;
            }
        }
        self.contact_steps += u64::from(any);
        self.wall_contact_steps += u64::from(wall);
    }
}

/// One contact manifold as rapier's solver sees it.
#[derive(Clone, Debug)]
pub struct SolverManifold {
    /// World normal.
    pub normal: Vector,
    /// Solver contacts generated from it this step.
    pub solver_contacts: usize,
    /// Its points: separation (m) and normal impulse (N·s).
    pub points: Vec<(f64, f64)>,
}

/// The simulated cell. Implements [`Robot`].
pub struct SimRobot {
    config: SimConfig,
    geometry: CellGeometry,
    world: PhysicsWorld,
    peg: RigidBodyHandle,
    flange: RigidBodyHandle,
    plate_pose: Pose,
    peg_mass: f64,
    peg_com_local: Vector,
    /// Joint anchors: on the flange (flange frame) and on the peg (tip frame).
    anchor_flange: Vector,
    anchor_peg: Vector,
    /// The flange's true pose setpoint (the arm follows it exactly).
    flange_set: Pose,
    /// Where each position-controlled translational axis is held (world frame).
    hold: Vector,
    flange_prev: Pose,
    /// Constant error of this episode: true flange position minus believed.
    robot_error: Vector,
    /// This episode's Coulomb coefficient (`SimConfig::friction`, spread by
    /// `friction_spread` per reset).
    friction: f64,
    active: Command,
    pending: Option<Command>,
    rotation_cycles_left: usize,
    /// The latest sensor reading (taken at the end of the last cycle, reported next cycle).
    latest: SensorSample,
    cycle: u64,
    noise: SplitMix64,
    ready: bool,
    /// Physics steps taken since the cell was made (adaptive splitting included), and the
    /// solver substeps they ran.
    physics_steps: u64,
    substeps: u64,
    /// The per-physics-step contact record, when watched.
    watch: Option<ContactWatch>,
    contact_buf: Vec<crate::contact::PegPlateContact>,
}

/// A copy of the cell as it stands, mid-episode included: stepping the copy gives what
/// stepping the original would, to the bit (tested). The bodies, colliders, joints, islands,
/// broad phase and narrow phase (its contact manifolds, whose impulses warm-start the solver)
/// are copied; rapier's pipelines hold only workspace and counters, so the copy gets fresh
/// ones. `tenon train`'s evaluations keep the cell where the trained search left it.
impl Clone for SimRobot {
    fn clone(&self) -> Self {
        let w = &self.world;
        let world = PhysicsWorld {
            gravity: w.gravity,
            integration_parameters: w.integration_parameters,
            physics_pipeline: PhysicsPipeline::new(),
            collision_pipeline: CollisionPipeline::new(),
            islands: w.islands.clone(),
            broad_phase: w.broad_phase.clone(),
            narrow_phase: w.narrow_phase.clone(),
            bodies: w.bodies.clone(),
            colliders: w.colliders.clone(),
            impulse_joints: w.impulse_joints.clone(),
            multibody_joints: w.multibody_joints.clone(),
            soft_bodies: w.soft_bodies.clone(),
            ccd_solver: w.ccd_solver.clone(),
        };
        Self {
            config: self.config.clone(),
            geometry: self.geometry,
            world,
            peg: self.peg,
            flange: self.flange,
            plate_pose: self.plate_pose,
            peg_mass: self.peg_mass,
            peg_com_local: self.peg_com_local,
            anchor_flange: self.anchor_flange,
            anchor_peg: self.anchor_peg,
            flange_set: self.flange_set,
            hold: self.hold,
            flange_prev: self.flange_prev,
            robot_error: self.robot_error,
            friction: self.friction,
            active: self.active,
            pending: self.pending,
            rotation_cycles_left: self.rotation_cycles_left,
            latest: self.latest,
            cycle: self.cycle,
            noise: self.noise.clone(),
            ready: self.ready,
            physics_steps: self.physics_steps,
            substeps: self.substeps,
            watch: self.watch,
            contact_buf: Vec::new(),
        }
    }
}

impl SimRobot {
    /// A cell with the given configuration; call [`Robot::reset`] before use.
    pub fn new(config: SimConfig) -> Result<Self, RobotError> {
        config
            .validate()
            .map_err(|e| RobotError::BadScenario(e.to_string()))?;
        let geometry = config.geometry(protocol::PegPreset::S1.diameter_m());
        let mut sim = Self {
            geometry,
            world: PhysicsWorld::new(),
            peg: RigidBodyHandle::invalid(),
            flange: RigidBodyHandle::invalid(),
            plate_pose: Pose::IDENTITY,
            peg_mass: 0.0,
            peg_com_local: Vector::ZERO,
            anchor_flange: Vector::ZERO,
            anchor_peg: Vector::ZERO,
            flange_set: Pose::IDENTITY,
            hold: Vector::ZERO,
            flange_prev: Pose::IDENTITY,
            robot_error: Vector::ZERO,
            friction: config.friction,
            active: Command::new([0.0; 3], [0.0; 2]),
            pending: None,
            rotation_cycles_left: 0,
            latest: SensorSample::default(),
            cycle: 0,
            noise: SplitMix64::new(0, STREAM_SENSOR),
            ready: false,
            physics_steps: 0,
            substeps: 0,
            watch: None,
            contact_buf: Vec::new(),
            config,
        };
        sim.anchor_flange = Vector::new(
            0.0,
            0.0,
            -(sim.config.sensor_height_mm - sim.config.grip_height_mm) * 1e-3,
        );
        sim.anchor_peg = Vector::new(0.0, 0.0, sim.config.grip_height_mm * 1e-3);
        Ok(sim)
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn geometry(&self) -> &CellGeometry {
        &self.geometry
    }

    /// Simulated time since the episode's clock started, seconds.
    pub fn time_s(&self) -> f64 {
        self.cycle as f64 * SAMPLE_PERIOD_S
    }

    /// The peg's mass, kg.
    pub fn peg_mass(&self) -> f64 {
        self.peg_mass
    }

    /// The plate's pose in the world.
    pub fn plate_pose(&self) -> Pose {
        self.plate_pose
    }

    /// Checks a scenario against this cell: sizes, tilt, offsets.
    pub fn validate_scenario(&self, s: &Scenario) -> Result<(), RobotError> {
        let bad = |m: String| Err(RobotError::BadScenario(m));
        let d = s.peg_diameter_m;
        if !(d.is_finite() && d > 0.0) {
            return bad(format!(
                "peg diameter {d} m must be a positive, finite number"
            ));
        }
        let bore = self.config.bore_diameter_mm * 1e-3;
        if d > bore * 1.01 || d < bore * 0.5 {
            return bad(format!(
                "peg diameter {:.3} mm is not a peg for the {:.3} mm bore (allowed 50% to 101%)",
                d * 1e3,
                bore * 1e3
            ));
        }
        let tilt = s.plate_tilt_rad;
        let max = self.config.max_tilt_deg.to_radians();
        if !(tilt.is_finite() && (0.0..=max + 1e-12).contains(&tilt)) {
            return bad(format!(
                "plate tilt {:.3}° must be from 0 to {:.1}° (the goniometer's range)",
                tilt.to_degrees(),
                self.config.max_tilt_deg
            ));
        }
        if !s.tilt_axis_rad.is_finite() {
            return bad("tilt axis direction must be finite".into());
        }
        match s.kind {
            ScenarioKind::Search {
                offset_m,
                direction,
                peg_tilt_rad,
            } => {
                if peg_tilt_rad
                    .iter()
                    .any(|t| !(t.is_finite() && t.abs() <= max))
                {
                    return bad(format!(
                        "search peg tilt {peg_tilt_rad:?} rad must be finite and within ±{:.1}°",
                        self.config.max_tilt_deg
                    ));
                }
                let boundary = self.config.safe_boundary_mm * 1e-3;
                if !(offset_m.is_finite() && offset_m >= 0.0) {
                    return bad(format!("search offset {offset_m} m must be finite and ≥ 0"));
                }
                if offset_m >= boundary {
                    return bad(format!(
                        "search offset {:.3} mm is beyond the safe boundary D = {:.1} mm",
                        offset_m * 1e3,
                        self.config.safe_boundary_mm
                    ));
                }
                if direction >= 16 {
                    return bad(format!("search direction {direction} must be 0 to 15"));
                }
            }
            ScenarioKind::Touch {
                distance_m,
                direction,
            } => {
                if direction >= 16 {
                    return bad(format!("touch direction {direction} must be 0 to 15"));
                }
                // The face must clear the mouth (with 1 mm for the robot's error) and stay on
                // the square plate.
                let r = d / 2.0;
                let a = direction as f64 * std::f64::consts::TAU / 16.0;
                let reach = a.cos().abs().max(a.sin().abs());
                let near = bore / 2.0 + r + 1e-3;
                let far = (self.config.plate_side_mm * 0.5e-3 - r - 1e-3) / reach;
                if !(distance_m.is_finite() && (near..=far).contains(&distance_m)) {
                    return bad(format!(
                        "touch distance {:.1} mm in direction {direction} must be from {:.1} to {:.1} mm (the face clear of the mouth, on the plate)",
                        distance_m * 1e3,
                        near * 1e3,
                        far * 1e3
                    ));
                }
            }
            ScenarioKind::Insertion => {
                if d >= bore {
                    return bad(format!(
                        "an insertion start needs a peg smaller than the bore ({:.3} ≥ {:.3} mm)",
                        d * 1e3,
                        bore * 1e3
                    ));
                }
            }
            ScenarioKind::Explicit {
                tip_position_m,
                peg_tilt_rad,
            } => {
                let half = self.config.plate_side_mm * 0.5e-3;
                if tip_position_m
                    .iter()
                    .chain(peg_tilt_rad.iter())
                    .any(|v| !v.is_finite())
                {
                    return bad("explicit start pose must be finite".into());
                }
                if tip_position_m[0].abs() > half
                    || tip_position_m[1].abs() > half
                    || tip_position_m[2].abs() > 0.1
                {
                    return bad("explicit start lies outside the cell".into());
                }
                if peg_tilt_rad.iter().any(|t| t.abs() > max) {
                    return bad(format!(
                        "explicit peg tilt must be within ±{:.1}°",
                        self.config.max_tilt_deg
                    ));
                }
            }
        }
        Ok(())
    }

    fn build_world(&mut self, scenario: &Scenario, peg_tip: Pose) {
        let c = &self.config;
        let g = c.geometry(scenario.peg_diameter_m);
        self.geometry = g;

        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        let p = &mut world.integration_parameters;
        p.dt = SAMPLE_PERIOD_S / c.physics_steps_per_cycle as f64;
        p.num_solver_iterations = c.substeps;
        // Gauss–Seidel sweeps per substep: one leaves the wrist's stiff spring and the contacts
        // short of each other's solution, and a peg wedged on the mouth pushes through it; two
        // do not (see `SimConfig::pgs_iterations`).
        p.num_internal_pgs_iterations = c.pgs_iterations;
        p.num_internal_stabilization_iterations = c.stabilization_iterations;
        p.length_unit = 1e-3;
        p.contact_recycling = false;
        p.contact_clustering = false;
        p.friction_model = FrictionModel::Coulomb;
        // Friction also in the position-correction pass: without it, each step's penetration
        // correction slides the contacts, and a peg pressed on the plate creeps sideways until
        // its wrist spring reaches μ·Fz (measured: 3.8 N of spurious load at 20 N, μ = 0.2).
        p.friction_in_bias_pass = true;
        p.contact_softness =
            SpringCoefficients::new(c.contact_frequency_hz, c.contact_damping_ratio);
        p.static_contact_softness =
            SpringCoefficients::new(c.contact_frequency_hz, c.contact_damping_ratio);
        p.normalized_prediction_distance = c.prediction_um * 1e-6 / p.length_unit;
        p.normalized_allowed_linear_error = c.allowed_error_um * 1e-6 / p.length_unit;
        world.narrow_phase = NarrowPhase::with_query_dispatcher(
            PegHoleDispatcher {
                peg_chamfer: g.peg_chamfer,
                speculative_distance: c.max_speed_m_s * p.dt * 1.5,
            }
            .chain(DefaultQueryDispatcher),
        );

        let axis = Vector::new(
            scenario.tilt_axis_rad.cos(),
            scenario.tilt_axis_rad.sin(),
            0.0,
        );
        self.plate_pose =
            Pose::from_rotation(Rotation::from_axis_angle(axis, scenario.plate_tilt_rad));
        let plate_body = world.insert_body(RigidBodyBuilder::fixed().pose(self.plate_pose));
        world.insert_collider(
            ColliderBuilder::new(SharedShape::new(BoredPlate::new(g)))
                .friction(self.friction)
                .contact_skin(0.0),
            Some(plate_body),
        );

        let half = g.peg_length / 2.0;
        let peg_collider = ColliderBuilder::cylinder(half, g.peg_radius)
            .position(tip_from_cylinder(half))
            .density(c.steel_density_kg_m3)
            .friction(self.friction)
            .contact_skin(0.0);
        let peg = world.insert_body(RigidBodyBuilder::dynamic().pose(peg_tip).can_sleep(false));
        world.insert_collider(peg_collider, Some(peg));

        // Place the flange so that the wrist spring already carries the peg's weight: the peg
        // then starts at rest where it was put.
        let mass = world.bodies[peg].mass();
        let flange_pose = self.flange_for(peg_tip, Vector::new(0.0, 0.0, mass * GRAVITY));
        let flange =
            world.insert_body(RigidBodyBuilder::kinematic_position_based().pose(flange_pose));

        let (kt, ct) = (c.wrist_stiffness_n_m, c.wrist_damping_n_s_m);
        let (kr, cr) = (c.wrist_rot_stiffness_nm_rad, c.wrist_rot_damping_nm_s_rad);
        let mut joint = GenericJointBuilder::new(JointAxesMask::empty())
            .local_anchor1(self.anchor_flange)
            .local_anchor2(self.anchor_peg)
            .contacts_enabled(false);
        for (axis, k, d) in [
            (JointAxis::LinX, kt, ct),
            (JointAxis::LinY, kt, ct),
            (JointAxis::LinZ, kt, ct),
            (JointAxis::AngX, kr, cr),
            (JointAxis::AngY, kr, cr),
            (JointAxis::AngZ, kr, cr),
        ] {
            joint = joint
                .motor_model(axis, MotorModel::ForceBased)
                .set_motor(axis, 0.0, 0.0, k, d);
        }
        world.insert_impulse_joint(flange, peg, joint);

        self.peg_mass = mass;
        self.peg_com_local = world.bodies[peg].mass_properties().local_mprops.local_com;
        self.world = world;
        self.peg = peg;
        self.flange = flange;
        self.flange_set = flange_pose;
        self.flange_prev = flange_pose;
        self.hold = flange_pose.translation;
    }

    /// The flange pose that holds the peg tip at `peg_tip` with the wrist spring transmitting
    /// force `wrist_on_peg` (N, world) and no moment.
    fn flange_for(&self, peg_tip: Pose, wrist_on_peg: Vector) -> Pose {
        let rot = peg_tip.rotation;
        let anchor_peg_world = peg_tip.transform_point(self.anchor_peg);
        // Spring: W = K (A_flange − A_peg).
        let anchor_flange_world = anchor_peg_world + wrist_on_peg / self.config.wrist_stiffness_n_m;
        Pose::from_parts(anchor_flange_world - rot * self.anchor_flange, rot)
    }

    fn tip_offset(&self) -> Vector {
        Vector::new(0.0, 0.0, -self.config.sensor_height_mm * 1e-3)
    }

    /// Runs one 2 ms controller cycle; returns the sample the controller reports for it.
    fn cycle_once(&mut self) -> Result<SensorSample, RobotError> {
        // The sample of this cycle is the reading taken at the end of the previous one: a
        // command applied now shows two cycles after it was issued.
        let mut reported = self.latest;
        reported.time_s = self.time_s();

        if let Some(cmd) = self.pending.take() {
            self.active = cmd;
            self.rotation_cycles_left = SAMPLES_PER_STEP;
        }
        let start = self.flange_set;
        self.control(&reported);

        // Adaptive stepping at the mouth: a peg sliding over the hole is centred within the
        // clearance (10 µm across) for well under one 2 ms cycle at 11 mm/s, and would skip the
        // moment it can drop in. Near the axis at the mouth, the cycle is split so that the
        // peg moves at most `ENTRY_STEP` per physics step; the substeps are shared out so the
        // solver's step (and its contact stiffness) stays the same: the split divides them (1,
        // 2, 4 or 8 of the default 8). A split of 3 ran 2 substeps a step, 6 a cycle instead of
        // 8, and let a peg slid over the mouth's edge cut 2.2 µm into it (measured at every
        // physics step; 1.6 µm with the split dividing the substeps).
        let split = self.entry_split(&start);
        let n = self.config.physics_steps_per_cycle * split;
        let p = &mut self.world.integration_parameters;
        p.dt = SAMPLE_PERIOD_S / n as f64;
        p.num_solver_iterations = (self.config.substeps / split).max(1);
        for i in 1..=n {
            let t = i as f64 / n as f64;
            let pose = Pose::from_parts(
                start.translation.lerp(self.flange_set.translation, t),
                start.rotation.slerp(self.flange_set.rotation, t),
            );
            if let Some(body) = self.world.bodies.get_mut(self.flange) {
                body.set_next_kinematic_position(pose);
            }
            self.world.step();
            self.physics_steps += 1;
            self.substeps += self.world.integration_parameters.num_solver_iterations as u64;
            if self.watch.is_some() {
                let mut buf = std::mem::take(&mut self.contact_buf);
                self.contacts_into(TOUCH, &mut buf);
                let (force, moment) = self.contact_wrench();
                let dt = self.world.integration_parameters.dt;
                if let Some(w) = self.watch.as_mut() {
                    w.record(&buf);
                    w.time_s += dt;
                    w.impulse += force * dt;
                    w.angular_impulse += moment * dt;
                }
                self.contact_buf = buf;
            }
        }
        self.cycle += 1;
        let state = self.true_wrench();
        let tip = self.world.bodies[self.peg].position().translation;
        if !(tip.is_finite() && tip.length() < 0.5 && state.0.is_finite() && state.1.is_finite()) {
            self.ready = false;
            return Err(RobotError::Unstable(format!(
                "peg at {tip:?} with wrist force {:?} after {:.3} s",
                state.0,
                self.time_s()
            )));
        }
        self.latest = self.measure(state.0, state.1);
        self.flange_prev = self.flange_set;
        Ok(reported)
    }

    /// How many physics steps this cycle needs per configured step (see `cycle_once`).
    fn entry_split(&self, start: &Pose) -> usize {
        let peg = &self.world.bodies[self.peg];
        let inv = self.plate_pose.inverse();
        let tip = inv.transform_point(peg.position().translation);
        let g = &self.geometry;
        let reach = 2.0 * self.config.max_speed_m_s * SAMPLE_PERIOD_S;
        let rho = (tip.x * tip.x + tip.y * tip.y).sqrt();
        let at_mouth = tip.z > -1.5e-3 && tip.z < 0.5e-3;
        if !(at_mouth && rho < (g.bore_radius - g.peg_radius).abs() + g.bore_chamfer + reach) {
            return 1;
        }
        let v_peg = inv.rotation * peg.linvel();
        let v_flange =
            inv.rotation * (self.flange_set.translation - start.translation) / SAMPLE_PERIOD_S;
        let lateral = |v: Vector| (v.x * v.x + v.y * v.y).sqrt();
        let speed = lateral(v_peg).max(lateral(v_flange));
        let need =
            ((speed * SAMPLE_PERIOD_S / ENTRY_STEP).ceil() as usize).clamp(1, MAX_ENTRY_SPLIT);
        // The smallest split at least `need` that divides the substeps, so that every split
        // step runs the same solver substep as an unsplit one.
        let substeps = self.config.substeps.max(1);
        (need..=substeps.max(need))
            .find(|k| substeps.is_multiple_of(*k))
            .unwrap_or(need)
    }

    /// Hybrid position/force control: admittance on force-controlled axes (flange velocity
    /// = gain × force error), position hold elsewhere, rotation steps ramped over one RL step
    /// about the tool centre point (the peg tip as the robot believes it).
    fn control(&mut self, measured: &SensorSample) {
        let c = &self.config;
        let rot = self.flange_set.rotation;
        let f_meas = rot * Vector::from(measured.force_n);
        let dt = SAMPLE_PERIOD_S;
        let vmax = c.max_speed_m_s * dt;
        // Admittance on every translational axis (Δx = A·(F_wanted − F_measured)·dt): a
        // force-controlled axis wants its desired force; a position-controlled one wants the
        // force of a spring K_pos pulling it back to where it was put (impedance control, as
        // industrial force-control modes do), so it holds its place against small loads and
        // yields under large ones (a peg following a tilted bore 0.5 mm across its depth).
        // The compliance mode (`SimConfig::insertion_compliance`): a command that
        // force-controls z alone gets its lateral axes force-controlled at zero force.
        let f = self.active.force_n;
        let comply = c.insertion_compliance && f[2] != 0.0 && f[0] == 0.0 && f[1] == 0.0;
        let mut delta = Vector::ZERO;
        for i in 0..3 {
            let fd = f[i];
            let force_controlled = fd != 0.0 || (comply && i < 2);
            let wanted = if force_controlled {
                self.hold[i] = self.flange_set.translation[i];
                fd
            } else {
                -c.position_stiffness_n_m * (self.flange_set.translation[i] - self.hold[i])
            };
            // A force-controlled lateral axis has its own gain; held axes keep the
            // impedance dynamics of `admittance_m_s_n`.
            let gain = if i < 2 && force_controlled {
                c.lateral_admittance_m_s_n
            } else {
                c.admittance_m_s_n
            };
            delta[i] = (gain * (wanted - f_meas[i]) * dt).clamp(-vmax, vmax);
        }
        self.flange_set.translation += delta;

        // Protective limit, as a robot controller's load supervision: while the measured
        // moment is at the sensor's rated range, no rotation step is applied that would load
        // the wrist further. A step that unloads it goes on: a rotation by Δθ turns the stiff
        // wrist spring's moment by about K·Δθ, so it unloads when Δθ · M < 0 (M the moment
        // the robot exerts, in the world frame). Blocking every rotation instead left a peg
        // rotated against the bore wall stuck at 4 N·m for the rest of the episode.
        let moment = Vector::from(measured.moment_nm);
        let overloaded = moment.abs().max_element() >= c.moment_range_nm * 0.95;
        let [rx, ry] = self.active.rotation_rad;
        let unloads = (self.flange_set.rotation * moment).dot(Vector::new(rx, ry, 0.0)) < 0.0;
        if self.rotation_cycles_left > 0 && (!overloaded || unloads) {
            self.rotation_cycles_left -= 1;
            let n = SAMPLES_PER_STEP as f64;
            if rx != 0.0 || ry != 0.0 {
                let step = Rotation::from_rotation_x(rx / n) * Rotation::from_rotation_y(ry / n);
                let tcp = self.flange_set.transform_point(self.tip_offset());
                self.flange_set.rotation = (step * self.flange_set.rotation).normalize();
                self.flange_set.translation = tcp + step * (self.flange_set.translation - tcp);
                self.hold = tcp + step * (self.hold - tcp);
            }
        }
    }

    /// The wrench the robot exerts on the environment, world frame: force, and moment about
    /// the sensor origin. From the wrist spring-damper (Hooke's law on the deflection, as a
    /// strain-gauge sensor measures it) plus the peg's weight, which the sensor's tare removes.
    fn true_wrench(&self) -> (Vector, Vector) {
        let c = &self.config;
        let peg = &self.world.bodies[self.peg];
        let peg_pose = *peg.position();
        let dt = SAMPLE_PERIOD_S;
        let a_f = self.flange_set.transform_point(self.anchor_flange);
        let a_f_prev = self.flange_prev.transform_point(self.anchor_flange);
        let v_f = (a_f - a_f_prev) / dt;
        let w_f =
            (self.flange_set.rotation * self.flange_prev.rotation.inverse()).to_scaled_axis() / dt;
        let a_p = peg_pose.transform_point(self.anchor_peg);
        let com = peg_pose.transform_point(self.peg_com_local);
        let v_p = peg.linvel() + peg.angvel().cross(a_p - com);
        let wrist_force = (a_f - a_p) * c.wrist_stiffness_n_m + (v_f - v_p) * c.wrist_damping_n_s_m;
        let rot_err = (self.flange_set.rotation * peg_pose.rotation.inverse()).to_scaled_axis();
        let wrist_torque = rot_err * c.wrist_rot_stiffness_nm_rad
            + (w_f - peg.angvel()) * c.wrist_rot_damping_nm_s_rad;
        let weight = Vector::new(0.0, 0.0, -GRAVITY * self.peg_mass);
        let s = self.flange_set.translation;
        let force = wrist_force + weight;
        let moment = wrist_torque + (a_p - s).cross(wrist_force) + (com - s).cross(weight);
        (force, moment)
    }

    /// A sensor and encoder reading: sensor frame, bias, noise, resolution, saturation.
    fn measure(&mut self, force_w: Vector, moment_w: Vector) -> SensorSample {
        let c = &self.config;
        let inv = self.flange_set.rotation.inverse();
        let f = inv * force_w;
        let m = inv * moment_w;
        let quantise =
            |v: f64, res: f64, range: f64| ((v / res).round() * res).clamp(-range, range);
        let mut force_n = [0.0; 3];
        let mut moment_nm = [0.0; 3];
        for i in 0..3 {
            let fv = f[i] + c.force_bias_n[i] + c.force_noise_n * self.noise.gaussian();
            let mv = m[i] + c.moment_bias_nm[i] + c.moment_noise_nm * self.noise.gaussian();
            force_n[i] = quantise(fv, c.force_resolution_n, c.force_range_n);
            moment_nm[i] = quantise(mv, c.moment_resolution_nm, c.moment_range_nm);
        }
        let believed = Pose::from_parts(
            self.flange_set.translation - self.robot_error,
            self.flange_set.rotation,
        );
        let tip = believed.transform_point(self.tip_offset());
        let sigma = c.encoder_noise_mm * 1e-3;
        let tip_position_m = [
            tip.x + sigma * self.noise.gaussian(),
            tip.y + sigma * self.noise.gaussian(),
            tip.z + sigma * self.noise.gaussian(),
        ];
        let r = believed.rotation.to_scaled_axis();
        SensorSample {
            time_s: self.time_s(),
            force_n,
            moment_nm,
            tip_position_m,
            orientation_rad: [r.x, r.y, r.z],
        }
    }

    /// The peg held at `tilt` (about world x, then y) resting on its lowest rim point on the
    /// (tilted) plate plane through the origin, `distance` from the hole axis in `direction`
    /// (of 16), plus the robot's error. The rim circle's extreme along the plate normal n lies
    /// r·|n − (n·u)u| below the tip along n (u the peg axis), so tip·n = r·|n − (n·u)u|
    /// (vertical: r·|n_xy|).
    fn resting(
        &self,
        g: &CellGeometry,
        plate: &Pose,
        distance: f64,
        direction: u8,
        [tx, ty]: [f64; 2],
    ) -> Pose {
        let a = direction as f64 * std::f64::consts::TAU / 16.0;
        let xy = Vector::new(distance * a.cos(), distance * a.sin(), 0.0) + self.robot_error;
        let rotation = Rotation::from_rotation_x(tx) * Rotation::from_rotation_y(ty);
        let u = rotation * Vector::Z;
        let n = plate.rotation * Vector::Z;
        let reach = g.peg_radius * (n - u * n.dot(u)).length();
        let z = (reach - n.x * xy.x - n.y * xy.y) / n.z;
        Pose::from_parts(Vector::new(xy.x, xy.y, z), rotation)
    }

    /// Where the peg tip is, as a pose in the world, for a scenario (and the robot's error).
    fn start_pose(&mut self, s: &Scenario) -> Result<Pose, RobotError> {
        let g = self.config.geometry(s.peg_diameter_m);
        let axis = Vector::new(s.tilt_axis_rad.cos(), s.tilt_axis_rad.sin(), 0.0);
        let plate = Pose::from_rotation(Rotation::from_axis_angle(axis, s.plate_tilt_rad));
        match s.kind {
            ScenarioKind::Search {
                offset_m,
                direction,
                peg_tilt_rad,
            } => Ok(self.resting(&g, &plate, offset_m, direction, peg_tilt_rad)),
            ScenarioKind::Touch {
                distance_m,
                direction,
            } => Ok(self.resting(&g, &plate, distance_m, direction, [0.0, 0.0])),
            ScenarioKind::Insertion => Ok(insertion_start(
                &g,
                &plate,
                s.tilt_axis_rad,
                self.config.insertion_start_depth_mm * 1e-3,
                self.robot_error,
            )),
            ScenarioKind::Explicit {
                tip_position_m,
                peg_tilt_rad,
            } => Ok(Pose::from_parts(
                Vector::from(tip_position_m),
                Rotation::from_rotation_x(peg_tilt_rad[0])
                    * Rotation::from_rotation_y(peg_tilt_rad[1]),
            )),
        }
    }

    /// The analytic peg–plate contacts of the current state within `prediction` metres, plate
    /// frame (tests and studies only).
    pub fn contacts(&self, prediction: f64) -> Vec<crate::contact::PegPlateContact> {
        let mut contacts = Vec::new();
        self.contacts_into(prediction, &mut contacts);
        contacts
    }

    fn contacts_into(&self, prediction: f64, out: &mut Vec<crate::contact::PegPlateContact>) {
        let peg_pose = *self.world.bodies[self.peg].position();
        peg_plate_contacts(
            &Profile::plate(&self.geometry),
            &Profile::peg(&self.geometry),
            &self.geometry,
            &(self.plate_pose.inverse() * peg_pose),
            prediction,
            out,
        );
    }

    /// Physics steps taken since the cell was made, adaptive splitting at the mouth included
    /// (what `tenon bench sim` reports as the rate actually simulated).
    pub fn physics_steps(&self) -> u64 {
        self.physics_steps
    }

    /// rapier solver substeps those physics steps ran.
    pub fn substeps(&self) -> u64 {
        self.substeps
    }

    /// Starts (or stops) keeping the per-physics-step contact record ([`ContactWatch`]); it
    /// starts empty and is cleared at every reset, before the settling (which it records).
    pub fn watch_contacts(&mut self, on: bool) {
        self.watch = on.then(ContactWatch::default);
    }

    /// The contact record since the last reset or clear (None when not watched).
    pub fn contact_watch(&self) -> Option<ContactWatch> {
        self.watch
    }

    /// Empties the contact record (it stays on).
    pub fn clear_contact_watch(&mut self) {
        if let Some(w) = self.watch.as_mut() {
            *w = ContactWatch::default();
        }
    }

    /// The Coulomb coefficient of the current episode.
    pub fn friction(&self) -> f64 {
        self.friction
    }

    /// The wrench the plate's contacts applied to the peg during the last physics step, as
    /// rapier's solver applied it (tests and studies only): force, and moment about the sensor
    /// origin, world frame. Each contact point's impulse (normal, and Coulomb friction along
    /// the solver's two tangents; both summed over the step's substeps) divided by the step's
    /// duration, at the lever arm the solver used for it.
    ///
    /// The peg's momentum balance (Newton–Euler) ties it to the sensor: wrist + weight +
    /// contacts = m·a, so at rest the untared wrist reading is −(contacts + weight) and the
    /// tared one, [`TrueState::force`] and [`TrueState::moment`], is −contacts.
    pub fn contact_wrench(&self) -> (Vector, Vector) {
        let dt = self.world.integration_parameters.dt;
        let peg = &self.world.bodies[self.peg];
        let com = peg.center_of_mass();
        let sensor = self.flange_set.translation;
        let (mut force, mut moment) = (Vector::ZERO, Vector::ZERO);
        for pair in self.world.narrow_phase.contact_pairs() {
            let parent = |h| self.world.colliders.get(h).and_then(|c| c.parent());
            let peg_first = parent(pair.collider1) == Some(self.peg);
            if !peg_first && parent(pair.collider2) != Some(self.peg) {
                continue;
            }
            for m in pair.solver_manifolds() {
                // The solver pushes the first body along −normal and friction acts along
                // t1, t2 = n₁ × t1 (rapier's `compute_tangent_contact_directions`, with its
                // own `OrthonormalBasis`: Duff et al., JCGT 2017).
                let dir1 = -m.data.normal;
                let t1 = dir1.orthonormal_vector();
                let t2 = dir1.cross(t1);
                // The points the solver acted on this step (a manifold's other points keep
                // an impulse from an earlier step).
                let solved = m.data.solver_contacts.iter();
                for point in solved.filter_map(|sc| m.points.get(sc.contact_indices()[0] as usize))
                {
                    let d = &point.data;
                    let on_first =
                        dir1 * d.impulse + t1 * d.tangent_impulse.x + t2 * d.tangent_impulse.y;
                    let (f, arm) = if peg_first {
                        (on_first, d.solver_dp1)
                    } else {
                        (-on_first, d.solver_dp2)
                    };
                    let f = f / dt;
                    force += f;
                    moment += (com + arm - sensor).cross(f);
                }
            }
        }
        (force, moment)
    }

    /// The true physical state (tests and studies only).
    pub fn true_state(&self) -> TrueState {
        let peg_pose = *self.world.bodies[self.peg].position();
        let tip = peg_pose.translation;
        let axis = peg_pose.rotation * Vector::Z;
        let inv = self.plate_pose.inverse();
        let tip_in_plate = inv.transform_point(tip);
        let axis_in_plate = inv.rotation * axis;
        let contacts = self.contacts(TOUCH);
        let deepest = contacts.iter().min_by(|a, b| a.dist.total_cmp(&b.dist));
        let lateral: Vec<Vector> = contacts
            .iter()
            .filter(|c| c.dist < TOUCH && on_wall(c))
            .map(|c| Vector::new(c.normal.x, c.normal.y, 0.0).normalize_or_zero())
            .collect();
        let two_point = lateral
            .iter()
            .any(|a| lateral.iter().any(|b| a.dot(*b) < -0.5));
        let (force, moment) = self.true_wrench();
        TrueState {
            tip,
            axis,
            tip_in_plate,
            axis_in_plate,
            max_penetration: deepest.map(|c| (-c.dist).max(0.0)).unwrap_or(0.0),
            deepest_on_wall: deepest.is_some_and(on_wall),
            two_point,
            force,
            moment,
        }
    }

    /// rapier's view of the peg–plate contact this step, for debugging the solver: per
    /// manifold, its world normal, the solver contacts it produced, and its points.
    pub fn solver_manifolds(&self) -> Vec<SolverManifold> {
        let mut out = Vec::new();
        for pair in self.world.narrow_phase.contact_pairs() {
            for m in pair.solver_manifolds() {
                out.push(SolverManifold {
                    normal: m.data.normal,
                    solver_contacts: m.data.solver_contacts.len(),
                    points: m.points.iter().map(|p| (p.dist, p.data.impulse)).collect(),
                });
            }
        }
        out
    }

    /// Runs `cycles` controller cycles under the active command, discarding samples.
    pub fn run_cycles(&mut self, cycles: usize) -> Result<(), RobotError> {
        for _ in 0..cycles {
            self.cycle_once()?;
        }
        Ok(())
    }
}

/// The insertion start: a vertical peg (the robot's calibrated orientation) with its tip
/// `depth` below the mouth, placed laterally where it fits best in the (tilted) bore, as a
/// successful search leaves it. Where it cannot reach that depth (a tilt beyond Whitney's entry
/// limit), it sits as deep as it fits. The robot's horizontal error shifts where it is put.
fn insertion_start(
    g: &CellGeometry,
    plate: &Pose,
    tilt_axis: f64,
    depth: f64,
    robot_error: Vector,
) -> Pose {
    let plate_profile = Profile::plate(g);
    let peg_profile = Profile::peg(g);
    let inv = plate.inverse();
    let downhill = Vector::new(-tilt_axis.sin(), tilt_axis.cos(), 0.0);
    let mut contacts = Vec::new();
    // Smallest separation (up to 1 mm) of a vertical peg with its tip at `tip`, world frame.
    let mut clearance_at = |tip: Vector| {
        let pose = inv * Pose::from_translation(tip);
        peg_plate_contacts(&plate_profile, &peg_profile, g, &pose, 1e-3, &mut contacts);
        contacts.iter().map(|c| c.dist).fold(1e-3, f64::min)
    };
    let mut clearance = |x: f64, z: f64| clearance_at(downhill * x + Vector::new(0.0, 0.0, z));
    // Best lateral position at a given height, by golden section (the clearance is unimodal
    // in x along the downhill direction).
    let mut best_at = |z: f64| {
        let (mut a, mut b) = (-1e-3, 1e-3);
        const INV_PHI: f64 = 0.618_033_988_749_894_9;
        for _ in 0..48 {
            let x1 = b - INV_PHI * (b - a);
            let x2 = a + INV_PHI * (b - a);
            if clearance(x1, z) > clearance(x2, z) {
                b = x2;
            } else {
                a = x1;
            }
        }
        let x = 0.5 * (a + b);
        (x, clearance(x, z))
    };
    let margin = 0.2e-6;
    let (x, c) = best_at(-depth);
    let (x, z) = if c >= margin {
        (x, -depth)
    } else {
        // Bisect the deepest height at which the peg fits.
        let (mut lo, mut hi) = (-depth, 1e-3);
        let mut x_hi = best_at(hi).0;
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            let (xm, cm) = best_at(mid);
            if cm >= margin {
                hi = mid;
                x_hi = xm;
            } else {
                lo = mid;
            }
        }
        (x_hi, hi)
    };
    // The robot's error perpendicular to the bore moves the peg only as far as the clearance
    // allows; along the downhill line it is absorbed by the best fit. Keep the part of the
    // error across the downhill line, bounded by what the bore admits.
    let across = Vector::new(downhill.y, -downhill.x, 0.0);
    let e = robot_error.dot(across);
    let mut shift = 0.0;
    for frac in [1.0, 0.5, 0.25, 0.1, 0.0] {
        let s = e * frac;
        if clearance_at(downhill * x + across * s + Vector::new(0.0, 0.0, z)) >= margin {
            shift = s;
            break;
        }
    }
    Pose::from_translation(downhill * x + across * shift + Vector::new(0.0, 0.0, z))
}

impl Robot for SimRobot {
    fn reset(&mut self, scenario: &Scenario) -> Result<(), RobotError> {
        self.validate_scenario(scenario)?;
        let mut err_rng = SplitMix64::new(scenario.seed, STREAM_ROBOT_ERROR);
        let acc = self.config.robot_accuracy_mm * 1e-3;
        self.robot_error = Vector::new(err_rng.symmetric(acc), err_rng.symmetric(acc), 0.0);
        self.noise = SplitMix64::new(scenario.seed, STREAM_SENSOR);
        let tip = self.start_pose(scenario)?;
        let spread = self.config.friction_spread;
        self.friction = if spread > 0.0 {
            self.config.friction + SplitMix64::new(scenario.seed, STREAM_FRICTION).symmetric(spread)
        } else {
            self.config.friction
        };
        self.build_world(scenario, tip);
        self.clear_contact_watch();
        self.pending = None;
        self.rotation_cycles_left = 0;
        self.cycle = 0;
        self.ready = true;
        let (f, m) = self.true_wrench();
        self.latest = self.measure(f, m);
        let settle = (self.config.settle_s / SAMPLE_PERIOD_S).round() as usize;
        match scenario.kind {
            ScenarioKind::Search { .. } | ScenarioKind::Touch { .. } => {
                // Pressed on the plate as a robot does it: touching, then the press force
                // ramped up over the first two thirds of the settling time and held. Loading
                // at once would knock the peg sideways before friction could hold it.
                let press = self.config.press_force_n;
                let ramp = (settle * 2 / 3).max(1);
                for k in 0..settle {
                    let f = press * ((k + 1) as f64 / ramp as f64).min(1.0);
                    self.active = Command::new([0.0, 0.0, -f], [0.0, 0.0]);
                    self.run_cycles(1)?;
                }
            }
            _ => {
                self.active = Command::new([0.0; 3], [0.0; 2]);
                self.run_cycles(settle)?;
            }
        }
        self.cycle = 0;
        Ok(())
    }

    fn send(&mut self, command: &Command) -> Result<(), RobotError> {
        if !self.ready {
            return Err(RobotError::NotReady("reset the cell first".into()));
        }
        command.validate()?;
        self.pending = Some(*command);
        Ok(())
    }

    fn poll(&mut self) -> Result<[SensorSample; SAMPLES_PER_STEP], RobotError> {
        if !self.ready {
            return Err(RobotError::NotReady("reset the cell first".into()));
        }
        let mut out = [SensorSample::default(); SAMPLES_PER_STEP];
        for s in out.iter_mut() {
            *s = self.cycle_once()?;
        }
        Ok(out)
    }
}

impl protocol::CycleRobot for SimRobot {
    fn cycle(&mut self) -> Result<SensorSample, RobotError> {
        if !self.ready {
            return Err(RobotError::NotReady("reset the cell first".into()));
        }
        self.cycle_once()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contact::reset_manifold;
    use protocol::PegPreset;

    /// The contact generator rebuilds its manifolds every physics step from last step's
    /// (`contact::reset_manifold`), for their allocations: each must come back as exactly what
    /// a new manifold is, with nothing rapier stored on it (its bodies, flags, solver colour,
    /// solver-graph position, solver contacts) carried over, and with its lists' capacity kept.
    #[test]
    fn a_manifold_reused_by_the_contact_generator_is_a_new_one_with_its_allocations() {
        let mut r = SimRobot::new(SimConfig::training()).expect("cell");
        r.reset(&Scenario::search(PegPreset::S1, 1e-3, 4, 3))
            .expect("reset");
        r.send(&Command::new([20.0, 0.0, -20.0], [0.0, 0.0]))
            .expect("command");
        r.run_cycles(5).expect("cycles");
        let fresh = format!(
            "{:?}",
            ContactManifold::with_data(0, 0, ContactManifoldData::default())
        );
        let mut used: Vec<ContactManifold> = r
            .world
            .narrow_phase
            .contact_pairs()
            .flat_map(|pair| pair.manifolds().iter().cloned())
            .collect();
        assert!(!used.is_empty(), "the pressed peg has no contact manifold");
        for m in &mut used {
            assert_ne!(format!("{m:?}"), fresh, "a used manifold looks new already");
            assert!(!m.data.solver_contacts.is_empty() && !m.points.is_empty());
            let capacity = (m.points.capacity(), m.data.solver_contacts.capacity());
            reset_manifold(m);
            assert_eq!(format!("{m:?}"), fresh);
            assert_eq!(
                (m.points.capacity(), m.data.solver_contacts.capacity()),
                capacity
            );
        }
    }
}
