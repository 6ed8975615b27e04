//! Where the networks run: `auto` takes burn's wgpu backend only on a real GPU adapter (a software
//! one such as lavapipe or llvmpipe is slower than the CPU backend), else burn's flex CPU backend.

use anyhow::{Result, bail};
use burn::prelude::Device;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceChoice {
    #[default]
    Auto,
    Cpu,
    Wgpu,
}

/// One adapter wgpu can see.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub device_type: String,
    pub backend: String,
    /// A CPU (software) implementation.
    pub software: bool,
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {})", self.name, self.device_type, self.backend)
    }
}

/// The summary of one adapter: software implementations (a CPU device type or a known software
/// rasteriser's name) are flagged.
pub(crate) fn summarize(info: &wgpu::AdapterInfo) -> AdapterSummary {
    let lower = info.name.to_lowercase();
    let software = info.device_type == wgpu::DeviceType::Cpu
        || ["llvmpipe", "lavapipe", "swiftshader", "software"]
            .iter()
            .any(|s| lower.contains(s));
    AdapterSummary {
        name: info.name.clone(),
        device_type: format!("{:?}", info.device_type),
        backend: format!("{:?}", info.backend),
        software,
    }
}

/// Every adapter on every backend wgpu was built with.
pub fn list_adapters() -> Vec<AdapterSummary> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::PRIMARY));
    adapters.iter().map(|a| summarize(&a.get_info())).collect()
}

/// The chosen device and why.
pub struct Chosen {
    pub device: Device,
    pub kind: &'static str,
    pub reason: String,
}

pub fn choose(choice: DeviceChoice) -> Result<Chosen> {
    let cpu = |reason: String| Chosen {
        device: Device::flex(),
        kind: "cpu",
        reason,
    };
    let gpu = |reason: String| Chosen {
        device: Device::wgpu(Default::default()),
        kind: "wgpu",
        reason,
    };
    Ok(match choice {
        DeviceChoice::Cpu => cpu("--device cpu: burn's flex backend".into()),
        DeviceChoice::Wgpu => {
            let adapters = list_adapters();
            if adapters.is_empty() {
                bail!(
                    "--device wgpu: wgpu found no adapter (install a GPU driver, or mesa-vulkan-drivers for lavapipe)"
                );
            }
            let names: Vec<String> = adapters.iter().map(|a| a.to_string()).collect();
            gpu(format!("--device wgpu: adapters {}", names.join("; ")))
        }
        DeviceChoice::Auto => {
            let adapters = list_adapters();
            match adapters.iter().find(|a| !a.software) {
                Some(a) => gpu(format!("auto: real GPU adapter {a}")),
                None if adapters.is_empty() => {
                    cpu("auto: no wgpu adapter, using burn's flex CPU backend".into())
                }
                None => {
                    let names: Vec<String> = adapters.iter().map(|a| a.to_string()).collect();
                    cpu(format!(
                        "auto: only software adapters ({}), slower than the CPU backend: using flex",
                        names.join("; ")
                    ))
                }
            }
        }
    })
}
