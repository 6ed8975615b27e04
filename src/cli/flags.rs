//! Value flags of the command line, mapped onto the library's types (clap stays out of the library).

use deer::adapt::detector::Arming;
use deer::agent::Algo;
use deer::agent::device::DeviceChoice;
use deer::eval::Which;
use deer::gpu::PriorityBackend;

/// `--algo`
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum AlgoArg {
    Sac,
    Td3,
}

impl From<AlgoArg> for Algo {
    fn from(a: AlgoArg) -> Self {
        match a {
            AlgoArg::Sac => Algo::Sac,
            AlgoArg::Td3 => Algo::Td3,
        }
    }
}

/// `--device`: where the networks run.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum DeviceArg {
    /// wgpu on a real GPU adapter, else burn's flex CPU backend
    Auto,
    /// burn's flex CPU backend
    Cpu,
    /// burn's wgpu backend on the best adapter
    Wgpu,
}

impl From<DeviceArg> for DeviceChoice {
    fn from(d: DeviceArg) -> Self {
        match d {
            DeviceArg::Auto => DeviceChoice::Auto,
            DeviceArg::Cpu => DeviceChoice::Cpu,
            DeviceArg::Wgpu => DeviceChoice::Wgpu,
        }
    }
}

/// `--priority-backend` / `--backend`: where DEER's whole-buffer priority refreshes run.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum BackendArg {
    /// The WGSL refresh on a real GPU adapter, else the CPU refresh
    Auto,
    /// The WGSL refresh on the best adapter found, software ones included
    Gpu,
    /// The CPU refresh (burn's flex backend), the reference
    Cpu,
}

impl From<BackendArg> for PriorityBackend {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Auto => PriorityBackend::Auto,
            BackendArg::Gpu => PriorityBackend::Gpu,
            BackendArg::Cpu => PriorityBackend::Cpu,
        }
    }
}

/// `--checkpoint` of `deer eval`: which of a run's policies.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum WhichArg {
    /// policy.safetensors: as of the latest checkpoint
    Last,
    /// best_policy.safetensors: the best by the run's periodic evaluation (train.eval_every)
    Best,
}

impl From<WhichArg> for Which {
    fn from(w: WhichArg) -> Self {
        match w {
            WhichArg::Last => Which::Last,
            WhichArg::Best => Which::Best,
        }
    }
}

/// `--arm` of `deer detect`: when a score over the threshold may declare a change.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ArmArg {
    /// From the first score on (the paper's rule)
    Always,
    /// After --arm-after rewards, at the start and after every declaration
    After,
    /// Once the stream's level has flattened (--plateau-window, --plateau-tolerance)
    Plateau,
    /// After --arm-after rewards; after a declaration, once the return has recovered (--first-hold)
    First,
}

impl ArmArg {
    /// The flag of a config's arming (the default of `deer detect --arm`).
    pub fn of(a: Arming) -> ArmArg {
        match a {
            Arming::Always => ArmArg::Always,
            Arming::After => ArmArg::After,
            Arming::Plateau => ArmArg::Plateau,
            Arming::First => ArmArg::First,
        }
    }
}

impl From<ArmArg> for Arming {
    fn from(a: ArmArg) -> Self {
        match a {
            ArmArg::Always => Arming::Always,
            ArmArg::After => Arming::After,
            ArmArg::Plateau => Arming::Plateau,
            ArmArg::First => Arming::First,
        }
    }
}

/// `--emit` of `deer sweep`.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum EmitArg {
    Slurm,
}
