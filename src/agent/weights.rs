//! The networks as plain data (row-major f32 arrays), the form a whole-buffer priority recomputation
//! takes them in on the CPU and in WGSL alike, and a policy export writes.

/// One dense layer: `y = x W + b`, W row-major `[fan_in, fan_out]` (burn's layout).
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub fan_in: usize,
    pub fan_out: usize,
}

impl Dense {
    /// Multiply-adds of one row through the layer.
    pub(crate) fn macs(&self) -> usize {
        self.fan_in * self.fan_out
    }
}

/// Dense layers with ReLU between them (none after the last).
#[derive(Clone, Debug, PartialEq)]
pub struct MlpWeights {
    pub layers: Vec<Dense>,
}

impl MlpWeights {
    /// Each layer's (fan_in, fan_out).
    pub fn shapes(&self) -> Vec<(usize, usize)> {
        self.layers.iter().map(|d| (d.fan_in, d.fan_out)).collect()
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct TwinWeights {
    pub q1: MlpWeights,
    pub q2: MlpWeights,
}

/// How the policy picks the next action a' of the TD target (Eq. 8's a_{k+1}), as the critic's
/// training target does, with its noise `z` (standard normal per action dimension).
#[derive(Clone, Debug, PartialEq)]
pub enum TargetPolicy {
    /// SAC (online actor): the trunk ends in a ReLU; a' = tanh(mean + exp(log_std) z) * scale + bias
    /// with log_std squashed into [LOG_STD_MIN, LOG_STD_MAX], and the target subtracts
    /// `alpha log pi(a'|s')`.
    Sac { mean: Dense, log_std: Dense, alpha: f32 },
    /// TD3 (target actor): the trunk is the whole net; a' = clamp(tanh(net(s')) * scale + bias +
    /// clip(z policy_noise, -noise_clip, noise_clip) * scale, low, high).
    Td3 { policy_noise: f32, noise_clip: f32 },
}

/// The policy that picks a' for TD targets, as plain data.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorWeights {
    pub trunk: MlpWeights,
    pub policy: TargetPolicy,
    pub scale: Vec<f32>,
    pub bias: Vec<f32>,
}

impl ActorWeights {
    /// The layers in evaluation order: the trunk, then SAC's mean and log-std heads.
    pub fn layers(&self) -> Vec<&Dense> {
        let heads: Vec<&Dense> = match &self.policy {
            TargetPolicy::Sac { mean, log_std, .. } => vec![mean, log_std],
            TargetPolicy::Td3 { .. } => Vec::new(),
        };
        self.trunk.layers.iter().chain(heads).collect()
    }
}

/// The networks a whole-buffer priority refresh reads (`adapt::refresh` on the CPU, `gpu` in WGSL), as
/// plain data.
#[derive(Clone, Debug, PartialEq)]
pub struct RefreshNets {
    pub critic: TwinWeights,
    pub target: TwinWeights,
    pub snapshot: Option<TwinWeights>,
    pub actor: ActorWeights,
    pub gamma: f32,
    /// The target noise of the gradient step the refresh stands for.
    pub noise: crate::rng::TargetNoise,
}
