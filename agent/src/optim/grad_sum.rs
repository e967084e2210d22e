//! Summing the gradients of one module computed on several slices of a batch (gradient
//! accumulation), parameter by parameter.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

struct Accumulate<'a> {
    parts: &'a mut [GradientsParams],
    total: GradientsParams,
}

impl ModuleVisitor for Accumulate<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let sum = self
            .parts
            .iter_mut()
            .filter_map(|grads| grads.remove::<D>(param.id))
            .reduce(|a, b| a + b);
        if let Some(sum) = sum {
            self.total.register(param.id, sum);
        }
    }
}

/// The sum over `parts` of each of `module`'s parameter gradients (a parameter missing from a
/// part contributes nothing there).
pub fn sum_gradients<M: Module>(module: &M, mut parts: Vec<GradientsParams>) -> GradientsParams {
    let mut visitor = Accumulate {
        parts: &mut parts,
        total: GradientsParams::new(),
    };
    module.visit(&mut visitor);
    visitor.total
}
