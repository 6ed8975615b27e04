//! Adam (Kingma & Ba, 2015) with burn's arithmetic, fused into one pass per parameter on the CPU.
//!
//! burn's `Adam` updates a parameter with about a dozen tensor operations, each a pass over the
//! parameter that allocates its result; on the flex (CPU) backend that was 13 % of an SAC gradient
//! step. `FusedAdam` does the same float operations in the same order element by element, in place,
//! so the result is bit for bit burn's (`tests/agents.rs` compares the two), and keeps burn's state
//! type, so an optimizer record (a checkpoint) is the same either way. On any other device it is
//! burn's `Adam`.

use burn::optim::{
    Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::prelude::*;

/// Adam's constants (burn's defaults for the betas; CleanRL's / PyTorch's epsilon 1e-8).
#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// burn's own Adam with the same constants, for devices other than the CPU.
    burn: Adam,
}

impl FusedAdam {
    /// The optimizer every agent uses: betas (0.9, 0.999), epsilon 1e-8.
    pub fn module_optimizer() -> ModuleOptimizer {
        ModuleOptimizer::from(FusedAdam::new(0.9, 0.999, 1e-8))
    }

    pub fn new(beta_1: f32, beta_2: f32, epsilon: f32) -> FusedAdam {
        let burn = AdamConfig::new()
            .with_beta_1(beta_1)
            .with_beta_2(beta_2)
            .with_epsilon(epsilon)
            .build();
        FusedAdam {
            beta_1,
            beta_2,
            epsilon,
            burn,
        }
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<AdamState<D>>,
    ) -> (Tensor<D>, Option<AdamState<D>>) {
        let device = tensor.device();
        if device != Device::flex() {
            return self.burn.step(lr, tensor, grad, state);
        }
        let shape = tensor.shape();
        let (time, moments) = match state {
            Some(s) => (
                s.momentum.time + 1,
                Some([s.momentum.moment_1.into_data(), s.momentum.moment_2.into_data()]),
            ),
            None => (1, None),
        };
        // as_mut_slice borrows the buffer when this step holds it alone, else copies it (copy on write)
        let mut param = tensor.into_data();
        let grad = grad.into_data();
        let g = grad.as_slice::<f32>().expect("f32 gradient");
        let [mut m, mut v] = match moments {
            Some(mv) => mv,
            None => [(); 2].map(|_| TensorData::new(vec![0f32; g.len()], shape.clone())),
        };
        StepConstants::new(self, lr, time).apply_split(
            param.as_mut_slice::<f32>().expect("f32 parameter"),
            g,
            m.as_mut_slice::<f32>().expect("f32 moment"),
            v.as_mut_slice::<f32>().expect("f32 moment"),
        );
        let [param, m, v] = [param, m, v].map(|d| Tensor::<D>::from_data(d, &device));
        let momentum = AdaptiveMomentumState::new(time, m, v);
        (param, Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(state: AdamState<D>, device: &Device) -> AdamState<D> {
        Adam::to_device(state, device)
    }
}

/// One Adam step's scalars, shared by every element of a parameter.
#[derive(Clone, Copy)]
struct StepConstants {
    b1: f32,
    b2: f32,
    combined: f32,
    eps: f32,
    lr: f32,
    first: bool,
}

/// Parameters at least this long are updated in two halves on two threads (element-wise, so the
/// result is the same): a hidden layer's weights (256 x 256) are most of a network.
const SPLIT_LEN: usize = 1 << 14;

impl StepConstants {
    /// Step `time` (1 for the first) of `adam`: c = sqrt(1 - b2^t) / (1 - b1^t) and the epsilon
    /// scaled by sqrt(1 - b2^t), as burn computes them.
    fn new(adam: &FusedAdam, lr: LearningRate, time: usize) -> StepConstants {
        let (b1, b2) = (adam.beta_1, adam.beta_2);
        let t = time as i32;
        let bias_correction2_sqrt = (1.0 - b2.powi(t)).sqrt();
        StepConstants {
            b1,
            b2,
            combined: bias_correction2_sqrt / (1.0 - b1.powi(t)),
            eps: adam.epsilon * bias_correction2_sqrt,
            lr: lr as f32,
            first: time == 1,
        }
    }

    /// `apply` over the whole parameter, in two halves on two threads if it is long.
    fn apply_split(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        if p.len() < SPLIT_LEN {
            return self.apply(p, g, m, v);
        }
        let h = p.len() / 2;
        let ((p1, p2), (g1, g2)) = (p.split_at_mut(h), g.split_at(h));
        let ((m1, m2), (v1, v2)) = (m.split_at_mut(h), v.split_at_mut(h));
        rayon::join(|| self.apply(p1, g1, m1, v1), || self.apply(p2, g2, m2, v2));
    }

    /// One Adam step of every element, with burn's order of operations: m = b1 m + (1 - b1) g,
    /// v = b2 v + (1 - b2) g^2 (at the first step m = (1 - b1) g, v = (1 - b2) g^2),
    /// p -= lr (m c) / (sqrt(v) + eps).
    fn apply(self, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
        let (f1, f2) = (1.0 - self.b1, 1.0 - self.b2);
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g2 = g * g;
            (*m, *v) = if self.first {
                (g * f1, g2 * f2)
            } else {
                (*m * self.b1 + g * f1, *v * self.b2 + g2 * f2)
            };
            *p -= (*m * self.combined) / (v.sqrt() + self.eps) * self.lr;
        }
    }
}
