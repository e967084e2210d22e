//! `halfcheetah-like-v0`: MuJoCo's `half_cheetah.xml` (torso with head, back and front legs of
//! three links each), its local coordinates made global here.

use super::body::PhysicsSettings;
use super::morphology::{Capsule, Hinge, Link, Morphology};
use super::task::{LocomotionTask, ResetNoise};

const RADIUS: f32 = 0.046;

/// Ten times the XML's 0.1. With 0.1 the light links vibrate under rapier's iterative joint
/// solver at the 50 ms control period (joint-velocity jitter ≈ 0.2 rad/s at rest) and the body
/// creeps 16 cm per 1000 steps lying still; with 1.0 (the hopper's value) it creeps 6 mm and
/// joint-limit overshoot under random actions falls from 0.19 to 0.06 rad.
const ARMATURE: f32 = 1.0;

struct Part {
    name: &'static str,
    parent: usize,
    /// Body `pos` relative to the parent's origin.
    offset: [f32; 2],
    /// Geom `pos` relative to this body's origin, `axisangle` about y, half-length.
    geom: ([f32; 2], f32, f32),
    range: [f32; 2],
    stiffness: f32,
    damping: f32,
    gear: f32,
}

const PARTS: [Part; 6] = [
    Part {
        name: "bthigh",
        parent: 0,
        offset: [-0.5, 0.0],
        geom: ([0.1, -0.13], -3.8, 0.145),
        range: [-0.52, 1.05],
        stiffness: 240.0,
        damping: 6.0,
        gear: 120.0,
    },
    Part {
        name: "bshin",
        parent: 1,
        offset: [0.16, -0.25],
        geom: ([-0.14, -0.07], -2.03, 0.15),
        range: [-0.785, 0.785],
        stiffness: 180.0,
        damping: 4.5,
        gear: 90.0,
    },
    Part {
        name: "bfoot",
        parent: 2,
        offset: [-0.28, -0.14],
        geom: ([0.03, -0.097], -0.27, 0.094),
        range: [-0.4, 0.785],
        stiffness: 120.0,
        damping: 3.0,
        gear: 60.0,
    },
    Part {
        name: "fthigh",
        parent: 0,
        offset: [0.5, 0.0],
        geom: ([-0.07, -0.12], 0.52, 0.133),
        range: [-1.0, 0.7],
        stiffness: 180.0,
        damping: 4.5,
        gear: 120.0,
    },
    Part {
        name: "fshin",
        parent: 4,
        offset: [-0.14, -0.24],
        geom: ([0.065, -0.09], -0.6, 0.106),
        range: [-1.2, 0.87],
        stiffness: 120.0,
        damping: 3.0,
        gear: 60.0,
    },
    Part {
        name: "ffoot",
        parent: 5,
        offset: [0.13, -0.18],
        geom: ([0.045, -0.07], -0.6, 0.07),
        range: [-0.5, 0.5],
        stiffness: 60.0,
        damping: 1.5,
        gear: 30.0,
    },
];

/// 14 kg in all (`settotalmass`), friction 0.4 everywhere.
pub fn morphology() -> Morphology {
    let torso_origin = [0.0, 0.7];
    let mut links = vec![Link {
        name: "torso",
        origin: torso_origin,
        capsules: vec![
            Capsule {
                from: [-0.5, 0.7],
                to: [0.5, 0.7],
                radius: RADIUS,
            },
            Capsule::centred([0.6, 0.8], 0.87, RADIUS, 0.15),
        ],
        parent: None,
        hinge: None,
        friction: 0.4,
    }];
    for part in &PARTS {
        let parent_origin: [f32; 2] = links[part.parent].origin;
        let origin = [
            parent_origin[0] + part.offset[0],
            parent_origin[1] + part.offset[1],
        ];
        let (geom_pos, angle, half_length) = part.geom;
        let centre = [origin[0] + geom_pos[0], origin[1] + geom_pos[1]];
        links.push(Link {
            name: part.name,
            origin,
            capsules: vec![Capsule::centred(centre, angle, RADIUS, half_length)],
            parent: Some(part.parent),
            hinge: Some(Hinge {
                name: part.name,
                anchor: origin,
                axis_sign: 1.0,
                range: part.range,
                gear: part.gear,
                stiffness: part.stiffness,
                damping: part.damping,
                armature: ARMATURE,
            }),
            friction: 0.4,
        });
    }
    Morphology {
        links,
        density: 1000.0,
        total_mass: Some(14.0),
        floor_friction: 0.4,
    }
}

/// Gymnasium `HalfCheetah-v5`: frame skip 5 × 10 ms, no termination, control cost 0.1·‖a‖².
pub fn task() -> LocomotionTask {
    LocomotionTask {
        id: "halfcheetah-like-v0",
        morphology: morphology(),
        control_period: 0.05,
        root_z_ref: 0.0,
        ctrl_cost_weight: 0.1,
        healthy: None,
        velocity_clip: None,
        physics: PhysicsSettings {
            steps_per_control: 1,
            solver_iterations: 4,
            prediction_distance: 0.3,
            pgs_iterations: 2,
            stabilization_iterations: 0,
        },
        reset_noise: ResetNoise::UniformPositionNormalVelocity(0.1),
    }
}
