//! The networks: the conditional transformer policy and its blocks, the critics, actors and
//! value networks of every method, and the layer helpers they share. Built on [`crate::ops`]
//! and [`crate::runtime`].

pub mod attention;
pub mod critic;
pub mod ctp;
pub mod deterministic_actor;
pub mod gaussian_actor;
pub mod gpt_block;
pub mod layer_init;
pub mod mlp;
pub mod tanh_gaussian;
pub mod value_network;
