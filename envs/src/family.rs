//! Which kind of environment an id names: a point-mass maze or a locomotion body. One place
//! decides it, for environment ids and for the dataset ids built on them.

/// The prefix every maze2d environment and dataset id starts with.
pub const MAZE2D_PREFIX: &str = "maze2d-";

/// A family of environments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EnvFamily {
    /// D4RL-style maze2d: a point mass driven to a goal cell.
    Maze2d,
    /// The hopper-, halfcheetah- and walker2d-like bodies.
    Locomotion,
}

impl EnvFamily {
    /// The family of an environment or dataset id (`maze2d-umaze-v1`,
    /// `hopper-like-medium-replay-v0-delayed`, …): the mazes by their prefix, every other id a
    /// body. Whether the id exists is the registry's question, not this one's.
    pub fn of(id: &str) -> EnvFamily {
        if id.starts_with(MAZE2D_PREFIX) {
            EnvFamily::Maze2d
        } else {
            EnvFamily::Locomotion
        }
    }

    /// Whether `id` names a maze (environment or dataset).
    pub fn is_maze(id: &str) -> bool {
        EnvFamily::of(id) == EnvFamily::Maze2d
    }
}
