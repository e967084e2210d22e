//! Which burn backend a run computes on:
//! `--device cpu|ndarray|cuda[:N]|vulkan[:N|cpu]|wgpu[:N|cpu]`.
//!
//! burn 0.22 picks the backend through the [`Device`] at run time; every trainer, sampler and
//! evaluator here takes a `Device`, so one code path serves all of them. The backends other
//! than `cpu` (burn-flex) are cargo features of this crate, off by default so the default
//! build stays CPU-only.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;

/// A device named on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceChoice {
    /// burn-flex on the host (the default).
    Cpu,
    /// burn-ndarray on the host (deprecated in burn 0.22; feature `ndarray`, for comparison).
    NdArray,
    /// A CUDA GPU by index (feature `cuda`).
    Cuda(usize),
    /// A Vulkan adapter through wgpu (feature `vulkan`): a discrete GPU by index, or `None`
    /// for the software adapter (Mesa's lavapipe), which runs on the host's cores.
    Vulkan(Option<usize>),
    /// An adapter through wgpu with WGSL shaders (feature `wgpu`), on whichever graphics API
    /// wgpu finds: a discrete GPU by index, or `None` for a software adapter. On Vulkan GPUs
    /// `vulkan` (SPIR-V kernels) is the one to use; this one exists because Mesa's lavapipe
    /// crashes compiling those (see the README), so WGSL is how the off-host path is tested
    /// on a CPU.
    Wgpu(Option<usize>),
}

impl FromStr for DeviceChoice {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let (name, index) = match text.split_once(':') {
            Some((name, index)) => (name, Some(index)),
            None => (text, None),
        };
        let number = |index: &str| {
            index
                .parse::<usize>()
                .map_err(|_| format!("device `{text}`: `{index}` is not a device index"))
        };
        match (name, index) {
            ("cpu", None) => Ok(Self::Cpu),
            ("ndarray", None) => Ok(Self::NdArray),
            ("cuda", None) => Ok(Self::Cuda(0)),
            ("cuda", Some(i)) => Ok(Self::Cuda(number(i)?)),
            ("vulkan", None) => Ok(Self::Vulkan(Some(0))),
            ("vulkan", Some("cpu")) => Ok(Self::Vulkan(None)),
            ("vulkan", Some(i)) => Ok(Self::Vulkan(Some(number(i)?))),
            ("wgpu", None) => Ok(Self::Wgpu(Some(0))),
            ("wgpu", Some("cpu")) => Ok(Self::Wgpu(None)),
            ("wgpu", Some(i)) => Ok(Self::Wgpu(Some(number(i)?))),
            _ => Err(format!(
                "unknown device `{text}`; known: cpu, ndarray, cuda[:N], vulkan[:N], \
                 vulkan:cpu, wgpu[:N], wgpu:cpu"
            )),
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => write!(f, "cpu"),
            Self::NdArray => write!(f, "ndarray"),
            Self::Cuda(i) => write!(f, "cuda:{i}"),
            Self::Vulkan(Some(i)) => write!(f, "vulkan:{i}"),
            Self::Vulkan(None) => write!(f, "vulkan:cpu"),
            Self::Wgpu(Some(i)) => write!(f, "wgpu:{i}"),
            Self::Wgpu(None) => write!(f, "wgpu:cpu"),
        }
    }
}

impl DeviceChoice {
    /// Whether the tensors live in host memory, computed by host threads: the CPU-only
    /// speed-ups (host-drawn dropout masks, micro-batches and critics side by side on the
    /// rayon pool) apply there and only there.
    pub fn is_host(&self) -> bool {
        matches!(self, Self::Cpu | Self::NdArray)
    }

    /// The burn device, or why this build cannot give it.
    pub fn device(&self) -> Result<Device, String> {
        let missing = |feature: &str| {
            Err(format!(
                "device `{self}` needs qtbench built with the `{feature}` feature \
                 (cargo build --release --features {feature})"
            ))
        };
        match *self {
            Self::Cpu => Ok(Device::flex()),
            Self::NdArray => {
                #[cfg(feature = "ndarray")]
                {
                    #[allow(deprecated)] // measured against flex on purpose
                    Ok(Device::ndarray())
                }
                #[cfg(not(feature = "ndarray"))]
                missing("ndarray")
            }
            Self::Cuda(index) => {
                #[cfg(feature = "cuda")]
                {
                    probe(Device::cuda(index), self, "a CUDA driver and GPU")
                }
                #[cfg(not(feature = "cuda"))]
                {
                    let _ = index;
                    missing("cuda")
                }
            }
            Self::Vulkan(index) => {
                #[cfg(feature = "vulkan")]
                {
                    probe(
                        Device::vulkan(adapter(index)),
                        self,
                        "a Vulkan driver (for vulkan:cpu, Mesa's lavapipe: Debian's mesa-vulkan-drivers)",
                    )
                }
                #[cfg(not(feature = "vulkan"))]
                {
                    let _ = index;
                    missing("vulkan")
                }
            }
            Self::Wgpu(index) => {
                #[cfg(feature = "wgpu")]
                {
                    probe(
                        Device::wgpu(adapter(index)),
                        self,
                        "a graphics driver wgpu can use (for wgpu:cpu, Mesa's lavapipe: \
                         Debian's mesa-vulkan-drivers)",
                    )
                }
                #[cfg(not(feature = "wgpu"))]
                {
                    let _ = index;
                    missing("wgpu")
                }
            }
        }
    }
}

/// Whether `device` (with or without autodiff) computes in host memory on host threads.
pub fn is_host(device: &Device) -> bool {
    let plain = device.clone().inner();
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)] // the comparison backend
    if plain == Device::ndarray() {
        return true;
    }
    plain == Device::flex()
}

/// A wgpu adapter: a discrete GPU by index, or `None` for a software one (such as lavapipe).
#[cfg(any(feature = "vulkan", feature = "wgpu"))]
fn adapter(index: Option<usize>) -> burn::tensor::DeviceKind {
    match index {
        Some(i) => burn::tensor::DeviceKind::DiscreteGpu(i),
        None => burn::tensor::DeviceKind::Cpu,
    }
}

/// Opens `device` with one small computation, turning the runtime's panic when the driver or
/// the adapter is absent into an error that names what is missing.
#[cfg(any(feature = "cuda", feature = "vulkan", feature = "wgpu"))]
fn probe(device: Device, choice: &DeviceChoice, needs: &str) -> Result<Device, String> {
    use burn::tensor::{Tensor, TensorData};
    let opened = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let t = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 2.0], [2]), &device);
        t.sum().into_scalar::<f32>()
    }));
    match opened {
        Ok(3.0) => Ok(device),
        Ok(sum) => Err(format!("device `{choice}` computed 1 + 2 = {sum}")),
        Err(panic) => {
            let why = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(format!(
                "device `{choice}` could not be opened; it needs {needs} ({why})"
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_parse_and_print_back() {
        for (text, choice) in [
            ("cpu", DeviceChoice::Cpu),
            ("ndarray", DeviceChoice::NdArray),
            ("cuda", DeviceChoice::Cuda(0)),
            ("cuda:3", DeviceChoice::Cuda(3)),
            ("vulkan", DeviceChoice::Vulkan(Some(0))),
            ("vulkan:1", DeviceChoice::Vulkan(Some(1))),
            ("vulkan:cpu", DeviceChoice::Vulkan(None)),
            ("wgpu", DeviceChoice::Wgpu(Some(0))),
            ("wgpu:2", DeviceChoice::Wgpu(Some(2))),
            ("wgpu:cpu", DeviceChoice::Wgpu(None)),
        ] {
            assert_eq!(text.parse::<DeviceChoice>(), Ok(choice), "{text}");
        }
        assert_eq!(DeviceChoice::Cuda(3).to_string(), "cuda:3");
        assert_eq!(DeviceChoice::Vulkan(None).to_string(), "vulkan:cpu");
        assert_eq!(DeviceChoice::Wgpu(None).to_string(), "wgpu:cpu");
        assert_eq!(DeviceChoice::Wgpu(Some(2)).to_string(), "wgpu:2");
        for bad in ["gpu", "cuda:x", "cpu:1", "vulkan:-1", "wgpu:gpu", ""] {
            let err = bad.parse::<DeviceChoice>().unwrap_err();
            assert!(err.contains(bad) || bad.is_empty(), "{err}");
        }
        assert!(DeviceChoice::Cpu.is_host() && !DeviceChoice::Cuda(0).is_host());
        assert!(is_host(&Device::flex()) && is_host(&Device::flex().autodiff()));
    }

    #[test]
    fn the_cpu_device_opens_and_a_missing_backend_names_its_feature() {
        assert!(DeviceChoice::Cpu.device().is_ok());
        #[cfg(not(feature = "cuda"))]
        {
            let err = DeviceChoice::Cuda(0).device().unwrap_err();
            assert!(err.contains("`cuda` feature"), "{err}");
        }
        #[cfg(not(feature = "vulkan"))]
        {
            let err = DeviceChoice::Vulkan(None).device().unwrap_err();
            assert!(err.contains("--features vulkan"), "{err}");
        }
        #[cfg(not(feature = "wgpu"))]
        {
            let err = DeviceChoice::Wgpu(None).device().unwrap_err();
            assert!(err.contains("--features wgpu"), "{err}");
        }
    }
}
