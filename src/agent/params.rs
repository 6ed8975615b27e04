//! Whole-module parameter operations: Polyak (soft) target updates, flat f32 views of the weights,
//! and saving/loading modules and optimizers for checkpoints.

use anyhow::{Result, bail};
use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::prelude::*;

use crate::checkpoint::{Reader, Writer};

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

/// Adds two gradient sets of one module parameter by parameter (each half of a batch's gradient).
struct SumGrads {
    a: burn::optim::GradientsParams,
    b: burn::optim::GradientsParams,
    out: burn::optim::GradientsParams,
}

impl ModuleVisitor for SumGrads {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let id = param.id;
        match (self.a.remove::<D>(id), self.b.remove::<D>(id)) {
            (Some(x), Some(y)) => self.out.register(id, x + y),
            (Some(x), None) | (None, Some(x)) => self.out.register(id, x),
            (None, None) => {}
        }
    }
}

/// The sum of two gradient sets of `module` (gradients of two halves of one loss).
pub(crate) fn sum_grads<M: Module>(
    a: burn::optim::GradientsParams,
    b: burn::optim::GradientsParams,
    module: &M,
) -> burn::optim::GradientsParams {
    let mut s = SumGrads {
        a,
        b,
        out: burn::optim::GradientsParams::new(),
    };
    module.visit(&mut s);
    s.out
}

/// Collects each float parameter's id and element count, in visiting order.
struct Ids {
    ids: Vec<u64>,
    lens: Vec<u64>,
}

impl ModuleVisitor for Ids {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.ids.push(param.id.val());
        self.lens.push(param.val().shape().num_elements() as u64);
    }
}

/// Replaces each parameter's values and id with the stored ones, keeping device and autodiff state.
struct Restore {
    values: Vec<f32>,
    at: usize,
    ids: std::vec::IntoIter<u64>,
}

impl ModuleMapper for Restore {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let shape = param.val().shape();
        let device = param.val().device();
        let n = shape.num_elements();
        let data = TensorData::new(self.values[self.at..self.at + n].to_vec(), shape);
        self.at += n;
        let id = self.ids.next().expect("ids checked against the module");
        param.transform_for_load(Tensor::from_data(data, &device), burn::module::ParamId::from(id))
    }
}

/// Store a module's parameters with their ids under `prefix` (the ids key the optimizer's state).
pub(crate) fn save_module<M: Module>(m: &M, w: &mut Writer, prefix: &str) {
    let mut ids = Ids {
        ids: Vec::new(),
        lens: Vec::new(),
    };
    m.visit(&mut ids);
    w.array(&format!("{prefix}.ids"), &ids.ids);
    w.array(&format!("{prefix}.lens"), &ids.lens);
    w.array(&format!("{prefix}.values"), &flat_params(m));
}

/// Load what `save_module` stored into a module of the same architecture.
pub(crate) fn load_module<M: Module>(m: M, r: &Reader, prefix: &str) -> Result<M> {
    let mut have = Ids {
        ids: Vec::new(),
        lens: Vec::new(),
    };
    m.visit(&mut have);
    let lens = r.array::<u64>(&format!("{prefix}.lens"))?;
    let ids = r.array::<u64>(&format!("{prefix}.ids"))?;
    let values = r.array::<f32>(&format!("{prefix}.values"))?;
    if lens != have.lens || ids.len() != lens.len() || values.len() as u64 != lens.iter().sum::<u64>() {
        bail!(
            "{prefix}: the checkpoint's network has parameter sizes {lens:?}, this config builds {:?} \
             (was agent.hidden changed?)",
            have.lens
        );
    }
    let mut restore = Restore {
        values,
        at: 0,
        ids: ids.into_iter(),
    };
    Ok(m.map(&mut restore))
}

/// Store an optimizer's state (Adam moments and step counts, keyed by parameter id).
pub(crate) fn save_optimizer(opt: &ModuleOptimizer, w: &mut Writer, name: &str) -> Result<()> {
    let bytes = opt
        .to_record()
        .into_bytes()
        .map_err(|e| anyhow::anyhow!("serialising optimizer {name}: {e:?}"))?;
    w.bytes(name, bytes.to_vec());
    Ok(())
}

pub(crate) fn load_optimizer(opt: ModuleOptimizer, r: &Reader, name: &str) -> Result<ModuleOptimizer> {
    let bytes = burn::tensor::Bytes::from_bytes_vec(r.bytes(name)?.to_vec());
    let record = OptimizerRecord::from_bytes(bytes)
        .map_err(|e| anyhow::anyhow!("checkpoint optimizer {name}: {e:?}"))?;
    Ok(opt.load_record(record))
}
