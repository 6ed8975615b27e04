//! Critic losses per TD error x = Q(s, a) - y, as the samplers ask for them (LAP: Fujimoto et al.,
//! "An Equivalence between Loss Functions and Non-Uniform Sampling in Experience Replay", 2020; LA3P:
//! Saglam et al., following its official code).

use burn::prelude::*;

use crate::replay::CriticLoss;

/// PER's importance-weighted squared error, Eq. 19: mean_k w_k x_k^2.
pub(crate) fn weighted_mse(x: Tensor<2>, w: Tensor<2>) -> Tensor<1> {
    (x.powf_scalar(2.0) * w).mean()
}

/// LAP's Huber loss (min_priority 1): 0.5 x^2 where |x| < 1, else |x|; averaged.
pub(crate) fn lap_huber(x: Tensor<2>) -> Tensor<1> {
    let a = x.abs();
    let quad = a.clone().powf_scalar(2.0).mul_scalar(0.5);
    a.clone().mask_where(a.lower_elem(1.0), quad).mean()
}

/// LA3P's PAL loss (min_priority 1): 0.5 x^2 where |x| < 1, else |x|^(1+alpha)/(1+alpha); averaged.
pub(crate) fn pal(x: Tensor<2>, alpha: f64) -> Tensor<1> {
    let a = x.abs();
    let quad = a.clone().powf_scalar(2.0).mul_scalar(0.5);
    let lin = a.clone().powf_scalar(1.0 + alpha).div_scalar(1.0 + alpha);
    lin.mask_where(a.lower_elem(1.0), quad).mean()
}

/// LA3P's PAL normaliser mean(max(|x1|, |x2|).clamp(min = 1)^alpha), detached (it couples the two
/// critics' losses through a constant only).
pub(crate) fn pal_normaliser(x1: Tensor<2>, x2: Tensor<2>, alpha: f64) -> Tensor<1> {
    x1.abs()
        .max_pair(x2.abs())
        .clamp_min(1.0)
        .powf_scalar(alpha)
        .mean()
        .detach()
}

/// One critic's loss under the batch's rule (`norm`: PAL's normaliser, for `CriticLoss::Pal`); the
/// critic step's total is the sum over both critics.
pub(crate) fn one_critic_loss(
    rule: CriticLoss,
    x: Tensor<2>,
    w: Tensor<2>,
    norm: Option<Tensor<1>>,
) -> Tensor<1> {
    match rule {
        CriticLoss::Mse => weighted_mse(x, w),
        CriticLoss::Huber => lap_huber(x),
        CriticLoss::Pal { alpha } => pal(x, alpha) / norm.expect("PAL needs its normaliser"),
    }
}
