//! The process-wide switch between the fused host kernels and burn's tensor ops (alone in its
//! own test binary: flipping it would change what other tests in the same process compute).

use burn::nn::LinearConfig;
use burn::tensor::{Device, Distribution, Tensor};
use qtbench_agent::attention_softmax::{attention_weights, attention_weights_by_tensor_ops};
use qtbench_agent::fused::{fused_kernels, set_fused_kernels};
use qtbench_agent::layer_norm::{layer_norm_by_tensor_ops, LayerNormConfig};
use qtbench_agent::linear::linear;
use qtbench_agent::mish::{mish, mish_by_tensor_ops};
use qtbench_agent::ops::attention_mask::attention_bias;

fn bits<const D: usize>(t: Tensor<D>) -> Vec<u32> {
    t.into_data()
        .try_to_vec::<f32>()
        .unwrap()
        .iter()
        .map(|v| v.to_bits())
        .collect()
}

#[test]
fn switched_off_the_kernels_give_burns_ops_bit_for_bit() {
    let device = Device::flex().autodiff();
    device.seed(1);
    let x = Tensor::<2>::random([50, 40], Distribution::Normal(0.0, 3.0), &device);
    let norm = LayerNormConfig::new(40).init(&device);
    let layer = LinearConfig::new(40, 24).init(&device);
    let scores = x
        .clone()
        .reshape([5, 2, 10, 20])
        .slice([0..5, 0..2, 0..10, 0..10]);
    let mask = attention_bias(Tensor::<2, burn::tensor::Bool>::from_data(
        burn::tensor::TensorData::new(vec![false; 50], [5, 10]),
        &device,
    ));
    let reference_linear = bits(layer.forward(x.clone()));
    let reference_attention = bits(attention_weights_by_tensor_ops(
        scores.clone(),
        0.5,
        mask.clone(),
        None,
        0.0,
    ));
    let reference_mish = bits(mish_by_tensor_ops(x.clone()));
    let reference_norm = bits(layer_norm_by_tensor_ops(
        x.clone(),
        norm.gamma.val(),
        norm.beta.val(),
        1e-5,
    ));
    let attention = || {
        bits(attention_weights(
            scores.clone(),
            0.5,
            mask.clone(),
            None,
            0.0,
        ))
    };
    assert!(fused_kernels(), "on by default");
    // The fused Mish and attention weights round their exponentials differently: on, they are
    // not burn's bit for bit.
    assert_ne!(bits(mish(x.clone())), reference_mish);
    assert_ne!(attention(), reference_attention);
    set_fused_kernels(false);
    assert_eq!(bits(mish(x.clone())), reference_mish);
    assert_eq!(bits(norm.forward(x.clone())), reference_norm);
    assert_eq!(bits(linear(&layer, x.clone())), reference_linear);
    assert_eq!(attention(), reference_attention);
    set_fused_kernels(true);
    assert_ne!(bits(mish(x)), reference_mish);
}
