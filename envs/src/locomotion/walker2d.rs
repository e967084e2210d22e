//! `walker2d-like-v0`: MuJoCo's `walker2d.xml` (torso and two three-link legs; global
//! coordinates).

use super::body::PhysicsSettings;
use super::morphology::{Capsule, Hinge, Link, Morphology};
use super::task::{Healthy, LocomotionTask, ResetNoise};

/// MuJoCo's `<motor gear>` and `<joint damping armature>` defaults of this model.
fn hinge(name: &'static str, anchor: [f32; 2], range_deg: [f32; 2]) -> Hinge {
    Hinge::leg(name, anchor, range_deg, 100.0, 0.1, 0.01)
}

/// Thigh, leg and foot of one side; `torso` is link 0, `first` the index of this thigh.
/// Walker2d-v5 gives both feet friction 0.9 (v4's left foot had 1.9).
fn leg(side: &'static [&'static str; 3], first: usize) -> Vec<Link> {
    let capsule = |from, to, radius| vec![Capsule { from, to, radius }];
    vec![
        Link {
            name: side[0],
            origin: [0.0, 1.05],
            capsules: capsule([0.0, 1.05], [0.0, 0.6], 0.05),
            parent: Some(0),
            hinge: Some(hinge(side[0], [0.0, 1.05], [-150.0, 0.0])),
            friction: 0.9,
        },
        Link {
            name: side[1],
            origin: [0.0, 0.6],
            capsules: capsule([0.0, 0.6], [0.0, 0.1], 0.04),
            parent: Some(first),
            hinge: Some(hinge(side[1], [0.0, 0.6], [-150.0, 0.0])),
            friction: 0.9,
        },
        Link {
            name: side[2],
            origin: [0.1, 0.1],
            capsules: capsule([0.0, 0.1], [0.2, 0.1], 0.06),
            parent: Some(first + 1),
            hinge: Some(hinge(side[2], [0.0, 0.1], [-45.0, 45.0])),
            friction: 0.9,
        },
    ]
}

pub fn morphology() -> Morphology {
    let mut links = vec![Link {
        name: "torso",
        origin: [0.0, 1.25],
        capsules: vec![Capsule {
            from: [0.0, 1.45],
            to: [0.0, 1.05],
            radius: 0.05,
        }],
        parent: None,
        hinge: None,
        friction: 0.9,
    }];
    links.extend(leg(&["thigh", "leg", "foot"], 1));
    links.extend(leg(&["thigh_left", "leg_left", "foot_left"], 4));
    Morphology {
        links,
        density: 1000.0,
        total_mass: None,
        floor_friction: 0.9,
    }
}

/// Gymnasium `Walker2d-v5`: frame skip 4 × 2 ms, healthy 0.8 < z < 2 and |pitch| < 1.
pub fn task() -> LocomotionTask {
    LocomotionTask {
        id: "walker2d-like-v0",
        morphology: morphology(),
        control_period: 0.008,
        root_z_ref: 1.25,
        ctrl_cost_weight: 1e-3,
        healthy: Some(Healthy {
            reward: 1.0,
            z_range: [0.8, 2.0],
            pitch_range: [-1.0, 1.0],
            state_bound: f32::INFINITY,
        }),
        velocity_clip: Some(10.0),
        physics: PhysicsSettings {
            steps_per_control: 1,
            solver_iterations: 4,
            prediction_distance: 0.05,
            pgs_iterations: 1,
            stabilization_iterations: 1,
        },
        reset_noise: ResetNoise::Uniform(5e-3),
    }
}
