//! A [`Morphology`] built in rapier3d: capsule links, impulse revolute joints with limits,
//! passive spring–dampers as force-based joint motors, torques applied in equal and opposite
//! pairs, a floor half-space.

use rapier3d::prelude::*;

use super::morphology::{forward_kinematics, rigid_velocity, Morphology};

/// Links collide with the floor only (MuJoCo's cheetah and walker exclude self-contact through
/// `conaffinity="0"`; the hopper's links never reach one another within its joint ranges).
const LINKS: Group = Group::GROUP_1;
const FLOOR: Group = Group::GROUP_2;

/// How rapier integrates one control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsSettings {
    /// rapier steps per control period (collision detection runs once per step).
    pub steps_per_control: usize,
    /// rapier's TGS substeps within each step.
    pub solver_iterations: usize,
    /// How far ahead (m) contacts are predicted; must cover a foot's travel in one step, or a
    /// foot reaching the floor mid-step sinks in before the contact exists.
    pub prediction_distance: f32,
    /// Gauss–Seidel passes within each substep (rapier's `num_internal_pgs_iterations`):
    /// cheaper than more substeps for holding a many-contact body still.
    pub pgs_iterations: usize,
    /// Unbiased relaxation passes after each substep's solve (rapier's
    /// `num_internal_stabilization_iterations`, default 1). 0 skips them: cheaper, and the
    /// cheetah then rests without creeping, but the lighter hopper loses stability.
    pub stabilization_iterations: usize,
}

impl Default for PhysicsSettings {
    fn default() -> Self {
        Self {
            steps_per_control: 1,
            solver_iterations: 4,
            prediction_distance: 0.002,
            pgs_iterations: 1,
            stabilization_iterations: 1,
        }
    }
}

/// The simulated body; generalised coordinates in MuJoCo's order
/// `qpos = [x, z, pitch, q_1..q_n]`, `qvel` alike, `(x, z)` the torso origin.
pub struct PlanarBody {
    morphology: Morphology,
    world: PhysicsWorld,
    links: Vec<RigidBodyHandle>,
    /// Centre of mass of each link relative to its origin, in the zero pose.
    local_com: Vec<[f32; 2]>,
    settings: PhysicsSettings,
}

fn to3(v: [f32; 2]) -> Vector {
    Vector::new(v[0], 0.0, v[1])
}

/// Pitch about +y of a rotation that (up to solver error) is about y only.
fn pitch_of(rotation: &Rotation) -> f32 {
    2.0 * rotation.y.atan2(rotation.w)
}

fn wrap_angle(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    (a + std::f32::consts::PI).rem_euclid(two_pi) - std::f32::consts::PI
}

impl PlanarBody {
    /// Builds the body in its zero pose; `control_period` is the duration of [`Self::advance`].
    pub fn new(morphology: Morphology, control_period: f32, settings: PhysicsSettings) -> Self {
        morphology
            .validate()
            .unwrap_or_else(|e| panic!("invalid morphology: {e}"));
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -9.81);
        world.integration_parameters.dt = control_period / settings.steps_per_control as f32;
        world.integration_parameters.num_solver_iterations = settings.solver_iterations;
        world.integration_parameters.normalized_prediction_distance = settings.prediction_distance;
        world.integration_parameters.num_internal_pgs_iterations = settings.pgs_iterations;
        world
            .integration_parameters
            .num_internal_stabilization_iterations = settings.stabilization_iterations;
        // rapier 0.36 sweeps every fast-moving body for continuous collision unless this is 0.
        // The predicted contacts already catch the feet (the random-action tests give the same
        // trajectories bit for bit with and without it), and the sweeps only cost time.
        world.integration_parameters.max_ccd_substeps = 0;
        let floor = ColliderBuilder::halfspace(rapier3d::na::Unit::new_unchecked(Vector::Z))
            .friction(morphology.floor_friction)
            .friction_combine_rule(CoefficientCombineRule::Max)
            .restitution(0.0)
            .collision_groups(InteractionGroups::new(
                FLOOR,
                LINKS,
                InteractionTestMode::And,
            ));
        world.colliders.insert(floor);

        let density = morphology.effective_density();
        let mut links = Vec::with_capacity(morphology.links.len());
        let mut local_com = Vec::with_capacity(morphology.links.len());
        for (i, link) in morphology.links.iter().enumerate() {
            let mut builder = RigidBodyBuilder::dynamic()
                .translation(to3(link.origin))
                .can_sleep(false);
            if i == 0 {
                // The torso carries MuJoCo's rootx/rootz/rooty: it alone is held in the plane;
                // the hinges keep the other links there.
                builder = builder.locked_axes(
                    LockedAxes::TRANSLATION_LOCKED_Y
                        | LockedAxes::ROTATION_LOCKED_X
                        | LockedAxes::ROTATION_LOCKED_Z,
                );
            }
            if let Some(hinge) = &link.hinge {
                // Rotor inertia acts on the joint coordinate in MuJoCo; on a chain hanging from
                // the torso, inertia about the link's own axis is the closest rigid-body analogue.
                builder = builder.additional_mass_properties(MassProperties::new(
                    Vector::ZERO,
                    0.0,
                    Vector::splat(hinge.armature),
                ));
            }
            let handle = world.bodies.insert(builder);
            let mut com = [0.0f32; 2];
            let mut volume = 0.0f32;
            for capsule in &link.capsules {
                let a = [
                    capsule.from[0] - link.origin[0],
                    capsule.from[1] - link.origin[1],
                ];
                let b = [
                    capsule.to[0] - link.origin[0],
                    capsule.to[1] - link.origin[1],
                ];
                let collider =
                    ColliderBuilder::capsule_from_endpoints(to3(a), to3(b), capsule.radius)
                        .density(density)
                        .friction(link.friction)
                        .friction_combine_rule(CoefficientCombineRule::Max)
                        .restitution(0.0)
                        .collision_groups(InteractionGroups::new(
                            LINKS,
                            FLOOR,
                            InteractionTestMode::And,
                        ));
                world
                    .colliders
                    .insert_with_parent(collider, handle, &mut world.bodies);
                let v = capsule.volume();
                let c = capsule.centre();
                com[0] += v * (c[0] - link.origin[0]);
                com[1] += v * (c[1] - link.origin[1]);
                volume += v;
            }
            local_com.push([com[0] / volume, com[1] / volume]);
            links.push(handle);
        }
        for (i, link) in morphology.links.iter().enumerate().skip(1) {
            let (Some(parent), Some(hinge)) = (link.parent, &link.hinge) else {
                unreachable!("validated morphology");
            };
            let parent_origin = morphology.links[parent].origin;
            let joint = RevoluteJointBuilder::new(Vector::Y * hinge.axis_sign)
                .local_anchor1(to3([
                    hinge.anchor[0] - parent_origin[0],
                    hinge.anchor[1] - parent_origin[1],
                ]))
                .local_anchor2(to3([
                    hinge.anchor[0] - link.origin[0],
                    hinge.anchor[1] - link.origin[1],
                ]))
                .limits(hinge.range)
                .contacts_enabled(false)
                // MuJoCo's joint stiffness and damping, solved implicitly by the constraint solver.
                .motor_model(MotorModel::ForceBased)
                .motor(0.0, 0.0, hinge.stiffness, hinge.damping);
            world
                .impulse_joints
                .insert(links[parent], links[i], joint, true);
        }
        Self {
            morphology,
            world,
            links,
            local_com,
            settings,
        }
    }

    pub fn morphology(&self) -> &Morphology {
        &self.morphology
    }

    /// Number of generalised coordinates: root x, z, pitch and one angle per hinge.
    pub fn dof(&self) -> usize {
        3 + self.morphology.num_joints()
    }

    /// `(qpos, qvel)` in MuJoCo's order and signs.
    pub fn state(&self) -> (Vec<f32>, Vec<f32>) {
        let n = self.dof();
        let mut qpos = Vec::with_capacity(n);
        let mut qvel = Vec::with_capacity(n);
        let torso = &self.world.bodies[self.links[0]];
        let origin = torso.translation();
        let v = torso.velocity_at_point(origin);
        let torso_pitch = pitch_of(torso.rotation());
        qpos.extend([origin.x, origin.z, torso_pitch]);
        qvel.extend([v.x, v.z, torso.angvel().y]);
        for (i, link) in self.morphology.links.iter().enumerate().skip(1) {
            let (Some(parent), Some(hinge)) = (link.parent, &link.hinge) else {
                unreachable!("validated morphology");
            };
            let child = &self.world.bodies[self.links[i]];
            let parent_body = &self.world.bodies[self.links[parent]];
            let relative = pitch_of(child.rotation()) - pitch_of(parent_body.rotation());
            qpos.push(hinge.axis_sign * wrap_angle(relative));
            qvel.push(hinge.axis_sign * (child.angvel().y - parent_body.angvel().y));
        }
        (qpos, qvel)
    }

    /// Places every link from generalised coordinates (forward kinematics); clears forces.
    pub fn set_state(&mut self, qpos: &[f32], qvel: &[f32]) {
        assert_eq!(qpos.len(), self.dof(), "qpos length");
        assert_eq!(qvel.len(), self.dof(), "qvel length");
        let frames = forward_kinematics(&self.morphology, qpos, qvel);
        for (i, (pose, origin_velocity, omega)) in frames.into_iter().enumerate() {
            let com_offset = pose.rotate(self.local_com[i]);
            let com_velocity = rigid_velocity(origin_velocity, omega, com_offset);
            let body = &mut self.world.bodies[self.links[i]];
            body.set_position(
                Pose::from_parts(to3(pose.origin), Rotation::from_rotation_y(pose.pitch)),
                true,
            );
            body.set_linvel(to3(com_velocity), true);
            body.set_angvel(Vector::new(0.0, omega, 0.0), true);
            body.reset_forces(true);
            body.reset_torques(true);
        }
    }

    /// Simulates one control period with constant joint `torques` (one per hinge, N·m, in
    /// MuJoCo's joint sign).
    pub fn advance(&mut self, torques: &[f32]) {
        assert_eq!(torques.len(), self.morphology.num_joints(), "torque count");
        for &h in &self.links {
            self.world.bodies[h].reset_torques(true);
        }
        for (i, link) in self.morphology.links.iter().enumerate().skip(1) {
            let (Some(parent), Some(hinge)) = (link.parent, &link.hinge) else {
                unreachable!("validated morphology");
            };
            let torque = Vector::Y * (hinge.axis_sign * torques[i - 1]);
            self.world.bodies[self.links[i]].add_torque(torque, true);
            self.world.bodies[self.links[parent]].add_torque(-torque, true);
        }
        for _ in 0..self.settings.steps_per_control {
            self.world.step();
        }
    }

    /// Every capsule as `(start, end, radius)` in world coordinates, for rendering.
    pub fn capsules_world(&self) -> Vec<(Vector, Vector, f32)> {
        let mut out = Vec::new();
        for (i, link) in self.morphology.links.iter().enumerate() {
            let body = &self.world.bodies[self.links[i]];
            let (t, r) = (body.translation(), *body.rotation());
            for c in &link.capsules {
                let local = |p: [f32; 2]| to3([p[0] - link.origin[0], p[1] - link.origin[1]]);
                out.push((t + r * local(c.from), t + r * local(c.to), c.radius));
            }
        }
        out
    }

    /// Height above the floor of the lowest point of any capsule (negative = penetration).
    pub fn min_clearance(&self) -> f32 {
        let mut lowest = f32::INFINITY;
        for (i, link) in self.morphology.links.iter().enumerate() {
            let body = &self.world.bodies[self.links[i]];
            let rotation = body.rotation();
            let t = body.translation();
            for capsule in &link.capsules {
                for end in [capsule.from, capsule.to] {
                    let local = to3([end[0] - link.origin[0], end[1] - link.origin[1]]);
                    let z = (t + *rotation * local).z;
                    lowest = lowest.min(z - capsule.radius);
                }
            }
        }
        lowest
    }

    /// Largest distance of any link origin from the y = 0 plane (how well the body stays planar).
    pub fn max_off_plane(&self) -> f32 {
        self.links
            .iter()
            .map(|&h| self.world.bodies[h].translation().y.abs())
            .fold(0.0, f32::max)
    }

    /// Total mass of the body (after `settotalmass` scaling).
    pub fn total_mass(&self) -> f32 {
        self.links
            .iter()
            .map(|&h| self.world.bodies[h].mass())
            .sum()
    }
}
