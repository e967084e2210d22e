//! qtbench agents in burn: the Q-value regularised transformer (QT), the baselines that share
//! its code (DT, BC, QDT's relabelled DT), CQL, IQL and TD3+BC.
//!
//! The agent knows environments only through [`qtbench_envs::Env`] and data only through
//! [`qtbench_datasets::Dataset`].

pub mod allocator;
pub mod attention;
pub mod attention_softmax;
pub mod batched_matmul;
pub mod bf16_gemm;
pub mod checkpoint;
pub mod cql;
pub mod critic;
pub mod ctp;
pub mod denormals;
pub mod deterministic_actor;
pub mod device_rng;
pub mod devices;
pub mod diagnostics;
pub mod dropout;
pub mod eval;
mod field_check;
pub mod fused;
pub mod fused_adam;
pub mod gaussian_actor;
pub mod gpt_block;
pub mod grad_clip;
pub mod grad_sum;
mod host_tensor;
pub mod iql;
pub mod layer_norm;
pub mod linear;
pub mod mish;
pub mod mlp;
pub mod precision;
pub mod presets;
pub mod qdt;
pub mod qt;
pub mod sampler;
pub mod soft_update;
pub mod tanh_gaussian;
pub mod targets;
pub mod td3_bc;
pub mod threads;
pub mod transitions;
pub mod value_network;

pub use allocator::keep_freed_tensor_memory;
pub use cql::{CqlConfig, CqlMetrics, CqlTrainer};
pub use deterministic_actor::{DeterministicActor, StatePolicy};
pub use devices::DeviceChoice;
pub use diagnostics::{CriticProbe, CriticReport};
pub use eval::{evaluate, evaluate_actor, EvalConfig, EvalResult};
pub use iql::{IqlConfig, IqlMetrics, IqlTrainer};
pub use qt::{Method, QtConfig, QtTrainer, Selection, StepMetrics};
pub use sampler::{SamplerConfig, StateNormalizer, WindowBatch, WindowSampler};
pub use td3_bc::{Td3BcConfig, Td3BcMetrics, Td3BcTrainer};
pub use threads::{on_tensor_threads, outside_tensor_threads};
pub use transitions::{TransitionBatch, TransitionSampler};
