//! Helpers the agent's integration tests share.
#![allow(dead_code)]

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// Every float parameter of a module, flattened, in visiting order.
pub fn flat<M: Module>(module: &M) -> Vec<f32> {
    per_param(module).concat()
}

/// Each float parameter of a module as its own vector, in visiting order.
pub fn per_param<M: Module>(module: &M) -> Vec<Vec<f32>> {
    struct PerParam(Vec<Vec<f32>>);
    impl ModuleVisitor for PerParam {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0
                .push(param.val().into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let mut out = PerParam(Vec::new());
    module.visit(&mut out);
    out.0
}

/// `work` on a rayon pool of `threads` threads (the tensor kernels split by its size).
pub fn on_threads<R: Send>(threads: usize, work: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(work)
}
