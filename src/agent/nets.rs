//! The networks: MLPs, twin critics, SAC's tanh-squashed Gaussian actor and TD3's deterministic actor
//! (CleanRL's `sac_continuous_action.py` / `td3_continuous_action.py` shapes).

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::tanh;

use super::fused::{linear_relu, squashed_gaussian};
use super::params::soft_update;
use super::weights::{ActorWeights, Dense, MlpWeights, TargetPolicy, TwinWeights};

/// SAC's log-std range (CleanRL).
pub const LOG_STD_MIN: f64 = -5.0;
pub const LOG_STD_MAX: f64 = 2.0;

#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

/// A linear layer's weights as plain data (`[fan_in, fan_out]`, burn's layout).
pub fn dense(l: &Linear) -> Dense {
    let w = l.weight.val();
    let [fan_in, fan_out] = w.dims();
    let w = if w.is_autodiff() { w.inner() } else { w };
    let b = match &l.bias {
        Some(b) => {
            let b = b.val();
            let b = if b.is_autodiff() { b.inner() } else { b };
            b.into_data().try_into_vec::<f32>().expect("f32 bias")
        }
        None => vec![0.0; fan_out],
    };
    Dense {
        w: w.into_data().try_into_vec::<f32>().expect("f32 weights"),
        b,
        fan_in,
        fan_out,
    }
}

impl Mlp {
    /// `input -> hidden[0] -> ... -> output`, ReLU between layers, none after the last.
    pub fn new(input: usize, hidden: &[usize], output: usize, device: &Device) -> Mlp {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Mlp { layers }
    }

    pub fn weights(&self) -> MlpWeights {
        MlpWeights {
            layers: self.layers.iter().map(dense).collect(),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let (last, hidden) = self.layers.split_last().expect("at least one layer");
        last.forward(self.hidden(x, hidden))
    }

    /// Every layer with ReLU after it, the last included (SAC's trunk ends in a hidden layer).
    pub fn forward_relu(&self, x: Tensor<2>) -> Tensor<2> {
        self.hidden(x, &self.layers)
    }

    /// `relu(l(x))` through `layers`, each one fused node on the CPU backend (`fused::linear_relu`).
    fn hidden(&self, x: Tensor<2>, layers: &[Linear]) -> Tensor<2> {
        layers.iter().fold(x, |x, l| linear_relu(l, x))
    }
}

/// Two independent Q(s, a) networks.
#[derive(Module, Debug)]
pub struct TwinCritic {
    q1: Mlp,
    q2: Mlp,
}

impl TwinCritic {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], device: &Device) -> TwinCritic {
        TwinCritic {
            q1: Mlp::new(obs_dim + act_dim, hidden, 1, device),
            q2: Mlp::new(obs_dim + act_dim, hidden, 1, device),
        }
    }

    /// (Q1(s, a), Q2(s, a)), each `[batch, 1]`; the two critics run on two threads.
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = Tensor::cat(vec![obs, act], 1);
        let (q1, q2) = (&self.q1, &self.q2);
        rayon::join(|| q1.forward(x.clone()), || q2.forward(x.clone()))
    }

    /// The two critics apart (each trains on its own thread) and back.
    pub(crate) fn into_parts(self) -> (Mlp, Mlp) {
        (self.q1, self.q2)
    }
    pub(crate) fn from_parts(q1: Mlp, q2: Mlp) -> TwinCritic {
        TwinCritic { q1, q2 }
    }

    /// The Polyak update `self <- tau * online + (1 - tau) * self` (`params::soft_update`), one
    /// critic per thread.
    pub(crate) fn soft_update(self, online: &TwinCritic, tau: f64) -> TwinCritic {
        let (t1, t2) = (self.q1, self.q2);
        let (q1, q2) = rayon::join(
            || soft_update(t1, &online.q1, tau),
            || soft_update(t2, &online.q2, tau),
        );
        TwinCritic { q1, q2 }
    }

    pub fn weights(&self) -> TwinWeights {
        TwinWeights {
            q1: self.q1.weights(),
            q2: self.q2.weights(),
        }
    }

    /// Q1(s, a) alone (TD3's actor loss).
    pub fn q1(&self, obs: Tensor<2>, act: Tensor<2>) -> Tensor<2> {
        self.q1.forward(Tensor::cat(vec![obs, act], 1))
    }
}

/// The affine map from tanh's (-1, 1) to the action bounds.
#[derive(Clone, Debug)]
pub struct ActionScale {
    pub scale: Vec<f32>,
    pub bias: Vec<f32>,
}

impl ActionScale {
    pub fn from_bounds(bounds: &[[f64; 2]]) -> ActionScale {
        ActionScale {
            scale: bounds.iter().map(|[l, h]| ((h - l) / 2.0) as f32).collect(),
            bias: bounds.iter().map(|[l, h]| ((h + l) / 2.0) as f32).collect(),
        }
    }
    pub(crate) fn low(&self) -> Vec<f32> {
        self.scale.iter().zip(&self.bias).map(|(s, b)| b - s).collect()
    }
    pub fn high(&self) -> Vec<f32> {
        self.scale.iter().zip(&self.bias).map(|(s, b)| b + s).collect()
    }
    pub fn tensors(&self, device: &Device) -> (Tensor<2>, Tensor<2>) {
        let n = self.scale.len();
        (
            Tensor::from_data(TensorData::new(self.scale.clone(), [1, n]), device),
            Tensor::from_data(TensorData::new(self.bias.clone(), [1, n]), device),
        )
    }
}

/// SAC's actor: a trunk, then mean and log-std heads.
#[derive(Module, Debug)]
pub struct GaussianActor {
    trunk: Mlp,
    mean: Linear,
    log_std: Linear,
}

impl GaussianActor {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], device: &Device) -> GaussianActor {
        let (last, rest) = hidden.split_last().expect("at least one hidden layer");
        GaussianActor {
            // the trunk ends in a hidden layer: ReLU it by adding it as the "output" and applying relu
            trunk: Mlp::new(obs_dim, rest, *last, device),
            mean: LinearConfig::new(*last, act_dim).init(device),
            log_std: LinearConfig::new(*last, act_dim).init(device),
        }
    }

    /// The policy as plain data, with the temperature `alpha` of the soft TD target.
    pub fn weights(&self, scale: &ActionScale, alpha: f32) -> ActorWeights {
        ActorWeights {
            trunk: self.trunk.weights(),
            policy: TargetPolicy::Sac {
                mean: dense(&self.mean),
                log_std: dense(&self.log_std),
                alpha,
            },
            scale: scale.scale.clone(),
            bias: scale.bias.clone(),
        }
    }

    /// (mean, log_std), log_std squashed into [LOG_STD_MIN, LOG_STD_MAX] by tanh as in CleanRL.
    pub fn forward(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let h = self.trunk.forward_relu(obs);
        let mean = self.mean.forward(h.clone());
        let log_std = tanh(self.log_std.forward(h));
        let log_std = log_std
            .add_scalar(1.0)
            .mul_scalar(0.5 * (LOG_STD_MAX - LOG_STD_MIN))
            .add_scalar(LOG_STD_MIN);
        (mean, log_std)
    }

    /// Reparameterised sample with the given standard-normal noise: (action, log pi(a|s) `[batch, 1]`).
    /// `log pi = sum_i [N(x_i; mu, sigma) log-density - ln(scale_i (1 - tanh(x_i)^2) + 1e-6)]`.
    pub fn sample(
        &self,
        obs: Tensor<2>,
        noise: Tensor<2>,
        scale: &Tensor<2>,
        bias: &Tensor<2>,
    ) -> (Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.forward(obs);
        squashed_gaussian(mean, log_std, noise, scale, bias)
    }

    /// The deterministic action tanh(mean) (evaluation).
    pub(crate) fn mean_action(&self, obs: Tensor<2>, scale: &Tensor<2>, bias: &Tensor<2>) -> Tensor<2> {
        let (mean, _) = self.forward(obs);
        tanh(mean) * scale.clone() + bias.clone()
    }
}

/// TD3's actor: tanh(MLP(s)) scaled to the bounds.
#[derive(Module, Debug)]
pub struct DetActor {
    net: Mlp,
}

impl DetActor {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], device: &Device) -> DetActor {
        DetActor {
            net: Mlp::new(obs_dim, hidden, act_dim, device),
        }
    }
    pub fn forward(&self, obs: Tensor<2>, scale: &Tensor<2>, bias: &Tensor<2>) -> Tensor<2> {
        tanh(self.net.forward(obs)) * scale.clone() + bias.clone()
    }

    /// The policy as plain data, with the target smoothing noise (fractions of the action scale).
    pub fn weights(&self, scale: &ActionScale, policy_noise: f32, noise_clip: f32) -> ActorWeights {
        ActorWeights {
            trunk: self.net.weights(),
            policy: TargetPolicy::Td3 {
                policy_noise,
                noise_clip,
            },
            scale: scale.scale.clone(),
            bias: scale.bias.clone(),
        }
    }
}
