//! The networks as the WGSL refresh reads them: each layer's shape, checked to chain from the
//! observation (and action) to the outputs, and every layer packed into one buffer of vec4s with
//! zero padding, in the shader's order.

use anyhow::{Result, bail};

use crate::adapt::refresh::RefreshNets;
use crate::agent::weights::{Dense, MlpWeights, TargetPolicy};

pub(crate) fn pad4(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// The shapes of the networks, fixed for a run: each layer's (fan_in, fan_out).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Shapes {
    pub(crate) actor: Vec<(usize, usize)>,
    pub(crate) critic: Vec<(usize, usize)>,
}

pub(crate) fn shapes_of(m: &MlpWeights) -> Vec<(usize, usize)> {
    m.layers.iter().map(|d| (d.fan_in, d.fan_out)).collect()
}

/// The actor's layers as the shader runs them: the trunk, then for SAC one layer holding the mean
/// and log-std heads side by side (`[mean | log_std]`, 2 * act_dim outputs).
fn actor_layers(nets: &RefreshNets) -> Vec<Dense> {
    let a = &nets.actor;
    let mut layers = a.trunk.layers.clone();
    if let TargetPolicy::Sac { mean, log_std, .. } = &a.policy {
        let (fi, ad) = (mean.fan_in, mean.fan_out);
        let mut w = Vec::with_capacity(fi * 2 * ad);
        for i in 0..fi {
            w.extend_from_slice(&mean.w[i * ad..(i + 1) * ad]);
            w.extend_from_slice(&log_std.w[i * ad..(i + 1) * ad]);
        }
        let b = [mean.b.as_slice(), log_std.b.as_slice()].concat();
        layers.push(Dense {
            w,
            b,
            fan_in: fi,
            fan_out: 2 * ad,
        });
    }
    layers
}

impl Shapes {
    pub(crate) fn of(nets: &RefreshNets) -> Shapes {
        Shapes {
            actor: actor_layers(nets).iter().map(|d| (d.fan_in, d.fan_out)).collect(),
            critic: shapes_of(&nets.critic.q1),
        }
    }

    pub(crate) fn check(&self, od: usize, ad: usize, sac: bool) -> Result<()> {
        let chain = |l: &[(usize, usize)], input: usize, output: usize, what: &str| -> Result<()> {
            let ok = !l.is_empty()
                && l[0].0 == input
                && l.last().unwrap().1 == output
                && l.windows(2).all(|w| w[0].1 == w[1].0);
            if !ok {
                bail!("GPU refresh: the {what} layers {l:?} do not chain {input} -> {output}");
            }
            Ok(())
        };
        chain(&self.actor, od, if sac { 2 * ad } else { ad }, "actor")?;
        chain(&self.critic, od + ad, 1, "critic")
    }
}

/// Offsets (in vec4 units) of every layer in the packed weight buffer, in the shader's order: the
/// actor's layers, then target Q1, Q2, live Q1, Q2, snapshot Q1, Q2; the action scale and bias last.
pub(crate) struct Packing {
    /// (fan_in_pad, fan_out_pad, w offset, b offset) per layer.
    pub(crate) table: Vec<[u32; 4]>,
    pub(crate) scale: usize,
    pub(crate) bias: usize,
    pub(crate) vec4s: usize,
}

impl Packing {
    pub(crate) fn new(s: &Shapes, ad: usize) -> Packing {
        let mut table = Vec::new();
        let mut at = 0usize;
        let layers = s.actor.iter().chain((0..6).flat_map(|_| s.critic.iter()));
        for &(i, o) in layers {
            let (ip, op) = (pad4(i), pad4(o));
            let w = at;
            at += ip * op / 4;
            table.push([ip as u32, op as u32, w as u32, at as u32]);
            at += op / 4;
        }
        let scale = at;
        let bias = scale + pad4(ad) / 4;
        Packing {
            table,
            scale,
            bias,
            vec4s: bias + pad4(ad) / 4,
        }
    }

    /// The weights as the shader reads them (zero padding to multiples of 4).
    pub(crate) fn pack(&self, nets: &RefreshNets) -> Vec<f32> {
        let mut buf = vec![0f32; self.vec4s * 4];
        let snap: Vec<&MlpWeights> = nets
            .snapshot
            .as_ref()
            .map(|s| vec![&s.q1, &s.q2])
            .unwrap_or_default();
        let actor = actor_layers(nets);
        let mut dense: Vec<&Dense> = actor.iter().collect();
        for m in [&nets.target.q1, &nets.target.q2, &nets.critic.q1, &nets.critic.q2]
            .into_iter()
            .chain(snap)
        {
            dense.extend(m.layers.iter());
        }
        for (d, t) in dense.iter().zip(&self.table) {
            let (op, w, b) = (t[1] as usize, t[2] as usize * 4, t[3] as usize * 4);
            for i in 0..d.fan_in {
                buf[w + i * op..w + i * op + d.fan_out]
                    .copy_from_slice(&d.w[i * d.fan_out..(i + 1) * d.fan_out]);
            }
            buf[b..b + d.fan_out].copy_from_slice(&d.b);
        }
        let ad = nets.actor.scale.len();
        buf[self.scale * 4..self.scale * 4 + ad].copy_from_slice(&nets.actor.scale);
        buf[self.bias * 4..self.bias * 4 + ad].copy_from_slice(&nets.actor.bias);
        buf
    }
}
