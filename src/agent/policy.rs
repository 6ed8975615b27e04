//! A trained policy that leaves the trainer: `policy.safetensors` (burn's own store) holding the
//! actor's tensors and, in its metadata, everything needed to run it elsewhere (dims, hidden sizes,
//! activation, action scale and bias, algorithm, task). Loaded back as a `Policy` for `deer eval`.
//!
//! Tensors (burn's layout: each `weight` is `[fan_in, fan_out]`, i.e. the transpose of a PyTorch
//! `nn.Linear.weight`): SAC `trunk.layers.<i>.{weight,bias}`, `mean.{weight,bias}`,
//! `log_std.{weight,bias}`; TD3 `net.layers.<i>.{weight,bias}`. The deterministic action is
//! `tanh(head(relu(...relu(x W0 + b0)...))) * action_scale + action_bias`, with SAC's head the mean.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use burn::store::{ModuleSnapshot, SafetensorsStore};

use super::nets::{ActionScale, DetActor, GaussianActor};
use super::{Algo, matrix, to_vec};

/// What a policy file says about itself (its safetensors metadata).
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyMeta {
    pub algo: Algo,
    pub task: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub hidden: Vec<usize>,
    pub action_scale: Vec<f32>,
    pub action_bias: Vec<f32>,
}

impl PolicyMeta {
    fn to_map(&self) -> Vec<(&'static str, String)> {
        vec![
            ("deer_policy", "1".into()),
            ("algo", self.algo.name().into()),
            ("task", self.task.clone()),
            ("obs_dim", self.obs_dim.to_string()),
            ("act_dim", self.act_dim.to_string()),
            ("hidden", json(&self.hidden)),
            ("activation", "relu".into()),
            ("output", "tanh(head) * action_scale + action_bias".into()),
            ("weight_layout", "[fan_in, fan_out] (x @ weight + bias)".into()),
            ("action_scale", json(&self.action_scale)),
            ("action_bias", json(&self.action_bias)),
        ]
    }

    fn from_map(m: &HashMap<String, String>, path: &Path) -> Result<PolicyMeta> {
        let get = |k: &str| {
            m.get(k)
                .with_context(|| format!("{}: not a deer policy (no '{k}' in its metadata)", path.display()))
        };
        let parse = |k: &str| -> Result<serde_json::Value> {
            serde_json::from_str(get(k)?).with_context(|| format!("{}: metadata '{k}'", path.display()))
        };
        let algo = match get("algo")?.as_str() {
            "sac" => Algo::Sac,
            "td3" => Algo::Td3,
            other => bail!("{}: algo '{other}' (expected sac or td3)", path.display()),
        };
        let floats = |k: &str| -> Result<Vec<f32>> {
            serde_json::from_value(parse(k)?).with_context(|| format!("{}: metadata '{k}'", path.display()))
        };
        Ok(PolicyMeta {
            algo,
            task: get("task")?.clone(),
            obs_dim: get("obs_dim")?.parse().context("obs_dim")?,
            act_dim: get("act_dim")?.parse().context("act_dim")?,
            hidden: serde_json::from_value(parse("hidden")?).context("hidden")?,
            action_scale: floats("action_scale")?,
            action_bias: floats("action_bias")?,
        })
    }
}

/// A metadata value (a vector of numbers) as JSON.
fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("numbers serialise")
}

/// The actor of either algorithm, on the inference device.
#[allow(clippy::large_enum_variant)] // one per loaded policy
enum Actor {
    Sac(GaussianActor),
    Td3(DetActor),
}

/// A policy loaded from a file: deterministic actions for observations.
pub struct Policy {
    pub meta: PolicyMeta,
    actor: Actor,
    device: Device,
}

/// Write `actor` (on any device) with `meta` to `path` (atomically: burn's store writes a scratch
/// file and renames it).
pub(crate) fn save_sac(actor: &GaussianActor, meta: &PolicyMeta, path: &Path) -> Result<()> {
    save(actor, meta, path)
}

pub(crate) fn save_td3(actor: &DetActor, meta: &PolicyMeta, path: &Path) -> Result<()> {
    save(actor, meta, path)
}

fn save<M: burn::module::Module>(m: &M, meta: &PolicyMeta, path: &Path) -> Result<()> {
    let mut store = SafetensorsStore::from_file(path).overwrite(true);
    for (k, v) in meta.to_map() {
        store = store.metadata(k, v);
    }
    m.save_into(&mut store)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
}

impl Policy {
    /// Load a policy file written by `deer train` (`policy.safetensors`, `best_policy.safetensors`).
    pub fn load(path: &Path) -> Result<Policy> {
        let bytes = crate::files::read(path, "policy", crate::files::Kind::Log)?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes)
            .map_err(|e| anyhow::anyhow!("{}: not a safetensors file: {e}", path.display()))?;
        let map = header.metadata().clone().unwrap_or_default();
        let meta = PolicyMeta::from_map(&map, path)?;
        let device = Device::flex();
        let mut store = SafetensorsStore::from_file(path);
        let (od, ad, h) = (meta.obs_dim, meta.act_dim, &meta.hidden);
        let actor = match meta.algo {
            Algo::Sac => {
                let mut a = GaussianActor::new(od, ad, h, &device);
                a.load_from(&mut store)
                    .map_err(|e| anyhow::anyhow!("loading {}: {e}", path.display()))?;
                Actor::Sac(a)
            }
            Algo::Td3 => {
                let mut a = DetActor::new(od, ad, h, &device);
                a.load_from(&mut store)
                    .map_err(|e| anyhow::anyhow!("loading {}: {e}", path.display()))?;
                Actor::Td3(a)
            }
        };
        Ok(Policy { meta, actor, device })
    }

    /// Deterministic actions for `n` observations (row-major).
    pub fn act(&self, obs: &[f32], n: usize) -> Result<Vec<f32>> {
        if obs.len() != n * self.meta.obs_dim {
            bail!(
                "{} observation values for {n} rows of {} each",
                obs.len(),
                self.meta.obs_dim
            );
        }
        let scale = ActionScale {
            scale: self.meta.action_scale.clone(),
            bias: self.meta.action_bias.clone(),
        };
        let (s, b) = scale.tensors(&self.device);
        let x = matrix(obs, n, &self.device);
        Ok(to_vec(match &self.actor {
            Actor::Sac(a) => a.mean_action(x, &s, &b),
            Actor::Td3(a) => a.forward(x, &s, &b),
        }))
    }
}
