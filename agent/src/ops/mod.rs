//! Fused host kernels, each one operation of burn's autodiff graph with the same pattern: a
//! guard (host device, fused kernels on, shapes the kernel handles), burn's own ops as the
//! fallback, and the kernel as a backend extension. Also the helpers the kernels share (GEMM
//! calls, vectorised maths, burn-flex tensor access). Depends only on [`crate::runtime`].

pub mod attention_mask;
pub mod attention_softmax;
pub mod batched_matmul;
pub mod bf16_gemm;
pub mod dropout;
pub mod fused;
pub mod gemm;
pub(crate) mod host_tensor;
pub mod layer_norm;
pub mod linear;
pub mod mish;
pub mod precision;
pub(crate) mod simd;
