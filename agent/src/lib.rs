//! qtbench agents in burn: the Q-value regularised transformer (QT), the baselines that share
//! its code (DT, BC, QDT's relabelled DT), CQL, IQL and TD3+BC.
//!
//! The agent knows environments only through [`qtbench_envs::Env`] and data only through
//! [`qtbench_datasets::Dataset`].
//!
//! The crate is in layers, each depending only on those before it:
//! [`runtime`] → [`ops`] → [`nets`] → [`optim`] → [`data`] → [`eval`] → [`methods`]
//! (the workspace's `tests/module_graph.rs` checks it).

pub mod data;
pub mod eval;
pub mod methods;
pub mod nets;
pub mod ops;
pub mod optim;
pub mod runtime;

// The modules at their earlier, flat paths, so callers name them as before.
pub use data::{sampler, transitions};
pub use eval::diagnostics;
pub use methods::{checkpoint, cql, iql, presets, qdt, qt, targets, td3_bc};
pub use nets::{
    attention, critic, ctp, deterministic_actor, gaussian_actor, gpt_block, mlp, tanh_gaussian,
    value_network,
};
pub use ops::{
    attention_softmax, batched_matmul, bf16_gemm, dropout, fused, layer_norm, linear, mish,
    precision,
};
pub use optim::{fused_adam, grad_clip, grad_sum, soft_update};
pub use runtime::{allocator, denormals, device_rng, devices, threads};

pub use allocator::keep_freed_tensor_memory;
pub use cql::{CqlConfig, CqlMetrics, CqlTrainer};
pub use data::batch_tensors::BatchTensors;
pub use deterministic_actor::{DeterministicActor, StatePolicy};
pub use devices::DeviceChoice;
pub use diagnostics::{CriticProbe, CriticReport};
pub use eval::Selection;
pub use eval::{evaluate, evaluate_actor, EvalConfig, EvalResult};
pub use iql::{IqlConfig, IqlMetrics, IqlTrainer};
pub use methods::method::Method;
pub use qt::{QtConfig, QtTrainer, StepMetrics};
pub use sampler::{SamplerConfig, StateNormalizer, WindowBatch, WindowSampler};
pub use td3_bc::{Td3BcConfig, Td3BcMetrics, Td3BcTrainer};
pub use threads::{on_tensor_threads, outside_tensor_threads};
pub use transitions::{TransitionBatch, TransitionSampler};
