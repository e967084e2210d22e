//! The precision of the host's linear layers: f32 (the default), or bf16 operands with f32
//! sums ([`crate::ops::bf16_gemm`]) where the CPU has AVX512-BF16.
//!
//! It is process-wide, as the fused kernels' switch is: one `train` process is one run, and
//! the micro-batches' threads must all multiply alike. Only the biased linear layers' products
//! (forward and both backward products) change; attention's batched products, the element-wise
//! work, the parameters and the optimiser stay f32.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};

use serde::{Deserialize, Serialize};

use crate::runtime::devices::DeviceChoice;

/// How the host's linear layers multiply.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MatmulPrecision {
    /// f32 operands and sums (burn-flex's `gemm`).
    #[default]
    F32,
    /// Operands rounded to bf16, products and sums in f32 (AVX512-BF16).
    Bf16,
}

impl MatmulPrecision {
    pub fn name(self) -> &'static str {
        match self {
            MatmulPrecision::F32 => "f32",
            MatmulPrecision::Bf16 => "bf16",
        }
    }

    /// Whether a run on `device` can multiply at this precision: bf16 needs the host and a CPU
    /// with AVX512-BF16.
    pub fn supported_on(self, device: DeviceChoice) -> Result<(), String> {
        if self != MatmulPrecision::F32 && !device.is_host() {
            return Err(format!(
                "--precision {self} applies to the host's linear layers; --device {device} \
                 computes in f32"
            ));
        }
        self.supported_by_this_cpu()
    }

    fn supported_by_this_cpu(self) -> Result<(), String> {
        if self == MatmulPrecision::Bf16 && !crate::ops::bf16_gemm::available() {
            return Err(
                "--precision bf16 needs a CPU with AVX512-BF16 (and AVX512-F, -BW); this one \
                 lacks it: train with --precision f32"
                    .into(),
            );
        }
        Ok(())
    }
}

impl fmt::Display for MatmulPrecision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MatmulPrecision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f32" => Ok(MatmulPrecision::F32),
            "bf16" => Ok(MatmulPrecision::Bf16),
            other => Err(format!("unknown precision `{other}`; known: f32, bf16")),
        }
    }
}

static BF16: AtomicBool = AtomicBool::new(false);

/// Sets how this whole process's host linear layers multiply; bf16 needs AVX512-BF16.
pub fn set_matmul_precision(precision: MatmulPrecision) -> Result<(), String> {
    precision.supported_by_this_cpu()?;
    BF16.store(precision == MatmulPrecision::Bf16, Ordering::Relaxed);
    Ok(())
}

/// How the host's linear layers multiply now.
pub fn matmul_precision() -> MatmulPrecision {
    if BF16.load(Ordering::Relaxed) {
        MatmulPrecision::Bf16
    } else {
        MatmulPrecision::F32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precisions_parse_print_and_serialise_by_name() {
        for p in [MatmulPrecision::F32, MatmulPrecision::Bf16] {
            assert_eq!(p.to_string().parse::<MatmulPrecision>(), Ok(p));
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{p}\""));
        }
        let err = "fp16".parse::<MatmulPrecision>().unwrap_err();
        assert!(err.contains("fp16") && err.contains("bf16"), "{err}");
        assert_eq!(MatmulPrecision::default(), MatmulPrecision::F32);
    }

    #[test]
    fn bf16_is_refused_off_the_host_and_f32_runs_anywhere() {
        let err = MatmulPrecision::Bf16
            .supported_on(DeviceChoice::Cuda(0))
            .unwrap_err();
        assert!(err.contains("--device cuda:0 computes in f32"), "{err}");
        assert_eq!(
            MatmulPrecision::F32.supported_on(DeviceChoice::Cuda(0)),
            Ok(())
        );
        let on_host = MatmulPrecision::Bf16.supported_on(DeviceChoice::Cpu);
        assert_eq!(
            on_host.is_ok(),
            crate::ops::bf16_gemm::available(),
            "{on_host:?}"
        );
    }
}
