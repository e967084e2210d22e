//! Planar articulated bodies described the way MuJoCo's `hopper.xml`, `walker2d.xml` and
//! `half_cheetah.xml` describe them: a tree of capsule links joined by hinges about the y axis.
//!
//! Coordinates are the sagittal plane `(x, z)` of the **zero pose** (every joint angle 0,
//! torso upright), z up. A link's pose is its pitch `φ` about +y and the position of its origin.

/// A capsule between two points of the zero pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    pub from: [f32; 2],
    pub to: [f32; 2],
    pub radius: f32,
}

impl Capsule {
    /// MuJoCo's `pos` + `axisangle="0 1 0 a"` + `size="r h"` form: a z-capsule of half-length
    /// `h` rotated by `a` about +y, centred at `centre`.
    pub fn centred(centre: [f32; 2], angle: f32, radius: f32, half_length: f32) -> Self {
        let axis = [angle.sin(), angle.cos()];
        Self {
            from: [
                centre[0] - half_length * axis[0],
                centre[1] - half_length * axis[1],
            ],
            to: [
                centre[0] + half_length * axis[0],
                centre[1] + half_length * axis[1],
            ],
            radius,
        }
    }

    pub fn length(&self) -> f32 {
        ((self.to[0] - self.from[0]).powi(2) + (self.to[1] - self.from[1]).powi(2)).sqrt()
    }

    /// Volume of the cylinder plus the two half-spheres (MuJoCo's `inertiafromgeom`).
    pub fn volume(&self) -> f32 {
        let r = self.radius;
        std::f32::consts::PI * r * r * (self.length() + 4.0 / 3.0 * r)
    }

    pub fn centre(&self) -> [f32; 2] {
        [
            0.5 * (self.from[0] + self.to[0]),
            0.5 * (self.from[1] + self.to[1]),
        ]
    }
}

/// A hinge about `axis_sign`·y between a link and its parent.
#[derive(Debug, Clone, PartialEq)]
pub struct Hinge {
    pub name: &'static str,
    /// Where the hinge sits in the zero pose.
    pub anchor: [f32; 2],
    /// MuJoCo's hopper and walker hinge about −y, the cheetah about +y; joint angles keep
    /// MuJoCo's sign so that the ranges below read as in the XML.
    pub axis_sign: f32,
    /// Joint limits in radians.
    pub range: [f32; 2],
    /// Actuator torque per unit of action.
    pub gear: f32,
    /// Passive spring towards angle 0 (torque per radian).
    pub stiffness: f32,
    /// Passive damping (torque per rad/s).
    pub damping: f32,
    /// MuJoCo's rotor inertia; added to the link's inertia about y (see [`super::body`]).
    pub armature: f32,
}

impl Hinge {
    /// A springless hinge about −y with its range in degrees, as `hopper.xml` and
    /// `walker2d.xml` write their joints.
    pub fn leg(
        name: &'static str,
        anchor: [f32; 2],
        range_deg: [f32; 2],
        gear: f32,
        damping: f32,
        armature: f32,
    ) -> Self {
        Self {
            name,
            anchor,
            axis_sign: -1.0,
            range: [range_deg[0].to_radians(), range_deg[1].to_radians()],
            gear,
            stiffness: 0.0,
            damping,
            armature,
        }
    }
}

/// One rigid link: its capsules and, except for the torso, the hinge to its parent.
#[derive(Debug, Clone, PartialEq)]
pub struct Link {
    pub name: &'static str,
    /// Origin of the link frame in the zero pose (MuJoCo's body `pos`, made global).
    pub origin: [f32; 2],
    pub capsules: Vec<Capsule>,
    /// Index of the parent link; `None` only for the torso (link 0).
    pub parent: Option<usize>,
    pub hinge: Option<Hinge>,
    /// Friction coefficient of the link's capsules against the floor.
    pub friction: f32,
}

/// A planar body: links in topological order (parents before children), torso first.
#[derive(Debug, Clone, PartialEq)]
pub struct Morphology {
    pub links: Vec<Link>,
    /// Material density (MuJoCo's default 1000 kg/m³), scaled when `total_mass` is set.
    pub density: f32,
    /// MuJoCo's `settotalmass` (the cheetah's 14 kg); `None` keeps the density.
    pub total_mass: Option<f32>,
    /// Friction of the floor; contacts use the larger of the two coefficients, as MuJoCo does.
    pub floor_friction: f32,
}

impl Morphology {
    /// Number of actuated hinges (every link but the torso).
    pub fn num_joints(&self) -> usize {
        self.links.len() - 1
    }

    /// The density that gives `total_mass`, or the material density.
    pub fn effective_density(&self) -> f32 {
        match self.total_mass {
            Some(mass) => {
                let volume: f32 = self
                    .links
                    .iter()
                    .flat_map(|l| l.capsules.iter())
                    .map(Capsule::volume)
                    .sum();
                mass / volume
            }
            None => self.density,
        }
    }

    pub fn hinges(&self) -> impl Iterator<Item = &Hinge> {
        self.links.iter().filter_map(|l| l.hinge.as_ref())
    }

    /// Checks the invariants the physics relies on; built-in bodies are tested against it.
    pub fn validate(&self) -> Result<(), String> {
        if self.links.is_empty() || self.links[0].parent.is_some() || self.links[0].hinge.is_some()
        {
            return Err("link 0 must be the torso: no parent, no hinge".into());
        }
        for (i, link) in self.links.iter().enumerate().skip(1) {
            match (link.parent, &link.hinge) {
                (Some(p), Some(h)) if p < i => {
                    if h.range[0] >= h.range[1] {
                        return Err(format!("{}: empty joint range", link.name));
                    }
                }
                _ => {
                    return Err(format!(
                        "{}: needs an earlier parent and a hinge",
                        link.name
                    ))
                }
            }
            if link.capsules.is_empty() {
                return Err(format!("{}: no geometry", link.name));
            }
        }
        Ok(())
    }
}

/// A pose in the sagittal plane: pitch about +y and the position of the link origin.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanarPose {
    pub pitch: f32,
    pub origin: [f32; 2],
}

impl PlanarPose {
    /// Rotates an `(x, z)` offset by this pose's pitch about +y (x towards −z for φ > 0).
    pub fn rotate(&self, v: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.pitch.sin_cos();
        [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
    }
}

/// Velocity of a point `offset` from a frame origin that turns at `omega` about +y.
pub fn rigid_velocity(origin_velocity: [f32; 2], omega: f32, offset: [f32; 2]) -> [f32; 2] {
    [
        origin_velocity[0] + omega * offset[1],
        origin_velocity[1] - omega * offset[0],
    ]
}

/// Link poses and velocities for generalised coordinates in MuJoCo's order:
/// `qpos = [x, z, pitch, q_1..q_n]` and `qvel` alike, where `(x, z)` is the torso origin.
pub fn forward_kinematics(
    morphology: &Morphology,
    qpos: &[f32],
    qvel: &[f32],
) -> Vec<(PlanarPose, [f32; 2], f32)> {
    let links = &morphology.links;
    let mut out: Vec<(PlanarPose, [f32; 2], f32)> = Vec::with_capacity(links.len());
    out.push((
        PlanarPose {
            pitch: qpos[2],
            origin: [qpos[0], qpos[1]],
        },
        [qvel[0], qvel[1]],
        qvel[2],
    ));
    for (i, link) in links.iter().enumerate().skip(1) {
        let parent = link.parent.expect("validated morphology");
        let hinge = link.hinge.as_ref().expect("validated morphology");
        let (parent_pose, parent_velocity, parent_omega) = out[parent];
        let parent_origin0 = links[parent].origin;
        // Where the hinge is now, and how fast it moves with the parent.
        let to_anchor = parent_pose.rotate([
            hinge.anchor[0] - parent_origin0[0],
            hinge.anchor[1] - parent_origin0[1],
        ]);
        let anchor = [
            parent_pose.origin[0] + to_anchor[0],
            parent_pose.origin[1] + to_anchor[1],
        ];
        let anchor_velocity = rigid_velocity(parent_velocity, parent_omega, to_anchor);
        let pose = PlanarPose {
            pitch: parent_pose.pitch + hinge.axis_sign * qpos[2 + i],
            origin: [0.0; 2],
        };
        let from_anchor = pose.rotate([
            link.origin[0] - hinge.anchor[0],
            link.origin[1] - hinge.anchor[1],
        ]);
        let omega = parent_omega + hinge.axis_sign * qvel[2 + i];
        out.push((
            PlanarPose {
                pitch: pose.pitch,
                origin: [anchor[0] + from_anchor[0], anchor[1] + from_anchor[1]],
            },
            rigid_velocity(anchor_velocity, omega, from_anchor),
            omega,
        ));
    }
    out
}
