//! What the trainers read: K-step windows for the transformer methods, single transitions for
//! the Markovian ones, and a window batch as tensors. Built on [`crate::nets`] (a batch runs a
//! policy on itself) and the layers below it.

pub mod batch_tensors;
pub mod sampler;
pub mod transitions;
