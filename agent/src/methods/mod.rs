//! The trainers, one file each and readable top to bottom: QT (with DT and BC, which share its
//! code), QDT's relabelling, CQL, IQL and TD3+BC; the method enum that names them; their
//! per-dataset hyper-parameters and checkpoints. The top layer: it uses every other.

pub mod checkpoint;
pub mod cql;
pub(crate) mod field_check;
pub mod iql;
pub mod method;
pub mod presets;
pub mod qdt;
pub mod qt;
pub mod targets;
pub mod td3_bc;
