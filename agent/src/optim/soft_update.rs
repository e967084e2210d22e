//! Target networks: Polyak averaging for the critics and an EMA copy of the policy are the
//! same operation, `target ← ρ·target + (1 − ρ)·online`, matched parameter by parameter.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::Tensor;

struct Collect(HashMap<ParamId, Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val();
        let n = value.shape().num_elements();
        self.0.insert(param.id, value.reshape([n]));
    }
}

struct Blend {
    online: HashMap<ParamId, Tensor<1>>,
    keep: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(online) = self.online.remove(&param.id) else {
            return param;
        };
        let keep = self.keep;
        param.map(|target| {
            let shape = target.shape();
            target.mul_scalar(keep) + online.reshape(shape).mul_scalar(1.0 - keep)
        })
    }
}

/// `target ← keep·target + (1 − keep)·online` for every parameter the two share (by id).
///
/// `online` should be an inference copy (`model.valid()`) so the target stays off the
/// autodiff graph; `keep` is ρ (EMA decay 0.995) or 1 − τ (Polyak τ 0.005).
pub fn soft_update<M: Module>(target: M, online: &M, keep: f64) -> M {
    let mut collect = Collect(HashMap::new());
    online.visit(&mut collect);
    target.map(&mut Blend {
        online: collect.0,
        keep,
    })
}
