//! Which adapter the priority refresh runs on, and the device opened on it with the adapter's own
//! limits (storage-buffer sizes and workgroup memory decide the chunk and tile sizes).

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::agent::device::{AdapterSummary, summarize};

/// `train.priority_backend`: where DEER's whole-buffer refreshes run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PriorityBackend {
    /// The WGSL refresh on a real GPU adapter, else the CPU refresh (a software adapter such as
    /// lavapipe is slower than the CPU path).
    #[default]
    Auto,
    /// The WGSL refresh on the best adapter found, software ones included; an error if there is none.
    Gpu,
    /// The CPU refresh (burn's flex backend), the reference.
    Cpu,
}

/// An opened wgpu device for compute.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: AdapterSummary,
    pub limits: wgpu::Limits,
}

/// Preference among adapters: real GPUs first (discrete, integrated, virtual), then others, then
/// software; native APIs before OpenGL at equal rank.
fn rank(info: &wgpu::AdapterInfo, summary: &AdapterSummary) -> (u8, u8) {
    let kind = if summary.software {
        4
    } else {
        match info.device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            _ => 3,
        }
    };
    (kind, u8::from(info.backend == wgpu::Backend::Gl))
}

impl GpuContext {
    /// Open the best adapter; `None` when there is none, or only software ones and
    /// `allow_software` is false. The error lists the adapters found.
    pub fn open(allow_software: bool) -> Result<Option<GpuContext>> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::PRIMARY));
        adapters.sort_by_key(|a| {
            let info = a.get_info();
            rank(&info, &summarize(&info))
        });
        let Some(adapter) = adapters
            .into_iter()
            .find(|a| allow_software || !summarize(&a.get_info()).software)
        else {
            return Ok(None);
        };
        let summary = summarize(&adapter.get_info());
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("deer priority refresh"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .with_context(|| format!("opening a wgpu device on {summary}"))?;
        Ok(Some(GpuContext {
            device,
            queue,
            adapter: summary,
            limits,
        }))
    }

    /// The context a backend choice asks for (`None`: the CPU path), and why, for the run's log.
    pub fn for_backend(choice: PriorityBackend) -> Result<(Option<GpuContext>, String)> {
        Ok(match choice {
            PriorityBackend::Cpu => (None, "priority_backend = cpu".into()),
            PriorityBackend::Gpu => match GpuContext::open(true)? {
                Some(c) => {
                    let why = format!("priority_backend = gpu: {}", c.adapter);
                    (Some(c), why)
                }
                None => {
                    let found: Vec<String> = crate::agent::device::list_adapters()
                        .iter()
                        .map(|a| a.to_string())
                        .collect();
                    bail!(
                        "priority_backend = \"gpu\" but wgpu found no usable adapter (adapters found: {}); \
                         install a GPU driver, or Debian's mesa-vulkan-drivers for lavapipe, or use \
                         priority_backend = \"cpu\" or \"auto\"",
                        if found.is_empty() {
                            "none".to_string()
                        } else {
                            found.join("; ")
                        }
                    )
                }
            },
            PriorityBackend::Auto => match GpuContext::open(false)? {
                Some(c) => {
                    let why = format!("priority_backend = auto: real GPU adapter {}", c.adapter);
                    (Some(c), why)
                }
                None => (
                    None,
                    "priority_backend = auto: no real GPU adapter, the CPU refresh".into(),
                ),
            },
        })
    }
}
