//! `hopper-like-v0`: MuJoCo's `hopper.xml` (torso, thigh, leg, foot; global coordinates).

use super::body::PhysicsSettings;
use super::morphology::{Capsule, Hinge, Link, Morphology};
use super::task::{Healthy, LocomotionTask};

/// MuJoCo's `<motor gear>` and `<joint damping armature>` defaults of this model.
fn hinge(name: &'static str, anchor: [f32; 2], range_deg: [f32; 2]) -> Hinge {
    Hinge::leg(name, anchor, range_deg, 200.0, 1.0, 1.0)
}

fn capsule(from: [f32; 2], to: [f32; 2], radius: f32) -> Vec<Capsule> {
    vec![Capsule { from, to, radius }]
}

/// Masses from density 1000: torso 3.67, thigh 4.06, leg 2.78, foot 5.32 kg (15.8 kg).
pub fn morphology() -> Morphology {
    Morphology {
        links: vec![
            Link {
                name: "torso",
                origin: [0.0, 1.25],
                capsules: capsule([0.0, 1.45], [0.0, 1.05], 0.05),
                parent: None,
                hinge: None,
                friction: 0.9,
            },
            Link {
                name: "thigh",
                origin: [0.0, 1.05],
                capsules: capsule([0.0, 1.05], [0.0, 0.6], 0.05),
                parent: Some(0),
                hinge: Some(hinge("thigh_joint", [0.0, 1.05], [-150.0, 0.0])),
                friction: 0.9,
            },
            Link {
                name: "leg",
                origin: [0.0, 0.6],
                capsules: capsule([0.0, 0.6], [0.0, 0.1], 0.04),
                parent: Some(1),
                hinge: Some(hinge("leg_joint", [0.0, 0.6], [-150.0, 0.0])),
                friction: 0.9,
            },
            Link {
                name: "foot",
                origin: [0.13, 0.1],
                capsules: capsule([-0.13, 0.1], [0.26, 0.1], 0.06),
                parent: Some(2),
                hinge: Some(hinge("foot_joint", [0.0, 0.1], [-45.0, 45.0])),
                friction: 2.0,
            },
        ],
        density: 1000.0,
        total_mass: None,
        floor_friction: 1.0,
    }
}

/// Gymnasium `Hopper-v5`: frame skip 4 × 2 ms, healthy z > 0.7 and |pitch| < 0.2.
pub fn task() -> LocomotionTask {
    LocomotionTask {
        id: "hopper-like-v0",
        morphology: morphology(),
        control_period: 0.008,
        root_z_ref: 1.25,
        ctrl_cost_weight: 1e-3,
        healthy: Some(Healthy {
            reward: 1.0,
            z_range: [0.7, f32::INFINITY],
            pitch_range: [-0.2, 0.2],
            state_bound: 100.0,
        }),
        velocity_clip: Some(10.0),
        physics: PhysicsSettings {
            steps_per_control: 1,
            solver_iterations: 4,
            prediction_distance: 0.05,
            pgs_iterations: 1,
            stabilization_iterations: 1,
        },
        reset_noise: super::task::ResetNoise::Uniform(5e-3),
    }
}
