//! Whole-module parameter operations: Polyak (soft) target updates and flat f32 views of the weights.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

/// Collects a module's float parameters (detached), in visiting order.
struct Collect {
    params: Vec<Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().detach();
        let t = if t.is_autodiff() { t.inner() } else { t };
        self.params.push(t.flatten(0, D - 1));
    }
}

/// Replaces each parameter p of the target by (1 - tau) p + tau q, q the online one in the same place.
struct Blend {
    online: std::vec::IntoIter<Tensor<1>>,
    tau: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let q = self
            .online
            .next()
            .expect("target and online modules have the same parameters");
        let tau = self.tau;
        param.map(|p| {
            let shape = p.shape();
            (p.detach().mul_scalar(1.0 - tau) + q.reshape(shape).mul_scalar(tau)).detach()
        })
    }
}

/// `target <- tau * online + (1 - tau) * target` for every parameter (the target stays detached).
pub fn soft_update<M: Module>(target: M, online: &M, tau: f64) -> M {
    let mut c = Collect { params: Vec::new() };
    online.visit(&mut c);
    let mut b = Blend {
        online: c.params.into_iter(),
        tau,
    };
    target.map(&mut b)
}

/// Every float parameter, flattened and concatenated in visiting order (for checks and uploads).
pub fn flat_params<M: Module>(m: &M) -> Vec<f32> {
    let mut c = Collect { params: Vec::new() };
    m.visit(&mut c);
    c.params
        .into_iter()
        .flat_map(|t| t.into_data().try_into_vec::<f32>().expect("f32 parameters"))
        .collect()
}
