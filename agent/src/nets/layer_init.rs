//! Linear layers initialised as the reference implementations initialise them, with a zero
//! bias created as a fresh parameter (a mapped one would be detached from autodiff).

use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::Device;

/// A linear layer with weights from `initializer` and a zero bias (a fresh parameter, not a
/// mapped one: mapping would detach it from autodiff).
pub fn linear_with(d_in: usize, d_out: usize, initializer: Initializer, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(d_in, d_out)
        .with_initializer(initializer)
        .init(device);
    layer.bias = Some(Initializer::Zeros.init([d_out], device));
    layer
}

/// A linear layer as GPT-2 (and so the Decision Transformer and QT code) initialises it:
/// weights N(0, std²), bias 0. `std` 0 gives burn's default initialisation instead.
pub fn gpt2_linear(d_in: usize, d_out: usize, std: f64, device: &Device) -> Linear {
    if std == 0.0 {
        return LinearConfig::new(d_in, d_out).init(device);
    }
    let mut layer = LinearConfig::new(d_in, d_out)
        .with_initializer(Initializer::Normal { mean: 0.0, std })
        .init(device);
    // A fresh parameter, not a mapped one: mapping would detach it from autodiff.
    layer.bias = Some(Initializer::Zeros.init([d_out], device));
    layer
}
