//! A window batch as tensors on one device, and the policy run on it: what the QT trainer
//! steps on and what the critic probe reads.

use burn::tensor::{Bool, Device, Int, Tensor, TensorData};

use crate::data::sampler::WindowBatch;
use crate::nets::ctp::{Ctp, CtpOutput};
use crate::ops::dropout::DropoutRng;

/// A window batch as tensors on one device.
pub struct BatchTensors {
    pub returns_to_go: Tensor<3>,
    pub states: Tensor<3>,
    pub actions: Tensor<3>,
    pub rewards: Tensor<2>,
    pub timesteps: Tensor<2, Int>,
    pub dones: Tensor<2>,
    pub mask: Tensor<2>,
    pub padding: Tensor<2, Bool>,
}

impl BatchTensors {
    pub fn new(batch: &WindowBatch, device: &Device) -> Self {
        let (b, k, s, a) = (
            batch.batch,
            batch.context,
            batch.state_dim,
            batch.action_dim,
        );
        let f2 = |v: &[f32]| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [b, k]), device);
        let mask = f2(&batch.mask);
        Self {
            returns_to_go: Tensor::from_data(
                TensorData::new(batch.returns_to_go.clone(), [b, k, 1]),
                device,
            ),
            states: Tensor::from_data(TensorData::new(batch.states.clone(), [b, k, s]), device),
            actions: Tensor::from_data(TensorData::new(batch.actions.clone(), [b, k, a]), device),
            rewards: f2(&batch.rewards),
            timesteps: Tensor::from_data(TensorData::new(batch.timesteps.clone(), [b, k]), device),
            dones: f2(&batch.dones),
            padding: mask.clone().lower_elem(0.5),
            mask,
        }
    }
}

impl BatchTensors {
    /// The actions `policy` predicts at every position of these windows.
    pub fn predict_with(&self, policy: &Ctp) -> Tensor<3> {
        self.forward_with(policy, None).actions
    }

    /// `policy` on these windows, with dropout when `rng` is given (training).
    pub fn forward_with(&self, policy: &Ctp, rng: Option<&mut DropoutRng>) -> CtpOutput {
        policy.forward_with_dropout(
            self.returns_to_go.clone(),
            self.states.clone(),
            self.actions.clone(),
            self.timesteps.clone(),
            self.padding.clone(),
            rng,
        )
    }
}
