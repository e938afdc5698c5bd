//! The backend, chosen at run time (docs/architecture.md, "Workspace").

use burn::prelude::Device;

use crate::error::{Result, TrainError};

/// The Burn backend that runs the networks, chosen at run time (`--backend`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// Burn's flex CPU backend, the default (much faster on CPU than ndarray).
    #[default]
    Flex,
    /// Burn's ndarray CPU backend (deprecated in Burn; kept because users ask for it).
    Ndarray,
    /// wgpu on its default device (a GPU, or a software Vulkan such as lavapipe).
    Wgpu,
}

impl std::str::FromStr for Backend {
    type Err = TrainError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "flex" => Ok(Backend::Flex),
            "ndarray" => Ok(Backend::Ndarray),
            "wgpu" => Ok(Backend::Wgpu),
            _ => Err(TrainError::Config(format!(
                "backend `{s}` is not flex, ndarray or wgpu"
            ))),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
            Backend::Wgpu => "wgpu",
        })
    }
}

impl Backend {
    /// The device, without autodiff.
    pub fn device(&self) -> Device {
        match self {
            Backend::Flex => Device::flex(),
            #[allow(deprecated)] // kept because users ask for it; flex is much faster on CPU
            Backend::Ndarray => Device::ndarray(),
            Backend::Wgpu => Device::wgpu(burn::prelude::DeviceKind::DefaultDevice),
        }
    }
}
