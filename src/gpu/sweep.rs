//! The WGSL priority sweep (`shaders/priority_sweep.wgsl`): the replay buffer mirrored on the GPU in
//! chunk-sized storage buffers (uploaded incrementally: only the slots written since the last sweep),
//! the networks packed into one weight buffer per sweep, one fused dispatch per chunk, and |TD|, DoE
//! and the leaf p^alpha read back once per sweep for the CPU sum-tree rebuild.
//!
//! A chunk is as many rows as the adapter's storage-buffer binding limit (and its workgroup-count
//! limit) allows: one chunk for a 1M buffer on a desktop GPU, several where the limits are small.

use std::time::Instant;

use anyhow::{Context, Result, bail};

use super::GpuContext;
use crate::agent::weights::{Dense, MlpWeights, TargetPolicy};
use crate::deer::refresh::{PriorityParams, RefreshBackend, SweepNets, SweepOutput, Transitions};

const SHADER: &str = include_str!("../../shaders/priority_sweep.wgsl");
const THREADS: usize = 256;

fn pad4(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// Knobs for tests and tuning; the defaults follow the adapter's limits.
#[derive(Clone, Copy, Debug, Default)]
pub struct GpuSweepOptions {
    /// At most this many rows per chunk (below the adapter's own limit).
    pub max_chunk_rows: Option<usize>,
    /// Rows per workgroup (4, 8, 16, 32 or 64); default: the largest the workgroup memory holds.
    pub tile: Option<usize>,
}

/// Where each sweep's time went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SweepTiming {
    /// Packing and writing the weights and per-chunk parameters.
    pub weights_ms: f64,
    /// From submit until every chunk's results are mapped (the compute and the copies).
    pub gpu_ms: f64,
    /// Copying the mapped results out.
    pub read_ms: f64,
}

/// The shapes of the networks, fixed for a run: each layer's (fan_in, fan_out).
#[derive(Clone, Debug, PartialEq)]
struct Shapes {
    actor: Vec<(usize, usize)>,
    critic: Vec<(usize, usize)>,
}

fn shapes_of(m: &MlpWeights) -> Vec<(usize, usize)> {
    m.layers.iter().map(|d| (d.fan_in, d.fan_out)).collect()
}

/// The actor's layers as the shader runs them: the trunk, then for SAC one layer holding the mean
/// and log-std heads side by side (`[mean | log_std]`, 2 * act_dim outputs).
fn actor_layers(nets: &SweepNets) -> Vec<Dense> {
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
    fn of(nets: &SweepNets) -> Shapes {
        Shapes {
            actor: actor_layers(nets).iter().map(|d| (d.fan_in, d.fan_out)).collect(),
            critic: shapes_of(&nets.critic.q1),
        }
    }

    fn check(&self, od: usize, ad: usize, sac: bool) -> Result<()> {
        let chain = |l: &[(usize, usize)], input: usize, output: usize, what: &str| -> Result<()> {
            let ok = !l.is_empty()
                && l[0].0 == input
                && l.last().unwrap().1 == output
                && l.windows(2).all(|w| w[0].1 == w[1].0);
            if !ok {
                bail!("GPU sweep: the {what} layers {l:?} do not chain {input} -> {output}");
            }
            Ok(())
        };
        chain(&self.actor, od, if sac { 2 * ad } else { ad }, "actor")?;
        chain(&self.critic, od + ad, 1, "critic")
    }
}

/// Offsets (in vec4 units) of every layer in the packed weight buffer, in the shader's order: the
/// actor's layers, then target Q1, Q2, live Q1, Q2, snapshot Q1, Q2; the action scale and bias last.
struct Packing {
    /// (fan_in_pad, fan_out_pad, w offset, b offset) per layer.
    table: Vec<[u32; 4]>,
    scale: usize,
    bias: usize,
    vec4s: usize,
}

impl Packing {
    fn new(s: &Shapes, ad: usize) -> Packing {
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
    fn pack(&self, nets: &SweepNets) -> Vec<f32> {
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

/// One chunk of the mirror: rows [start, start + rows) of the buffer.
struct Chunk {
    start: usize,
    rows: usize,
    data: wgpu::Buffer,
    params: wgpu::Buffer,
    out: wgpu::Buffer,
    staging: wgpu::Buffer,
    bind: wgpu::BindGroup,
}

/// The GPU-resident mirror of one replay buffer and the sweep pipeline for one set of network shapes.
pub struct GpuSweep {
    ctx: GpuContext,
    obs_dim: usize,
    act_dim: usize,
    stride: usize,
    capacity: usize,
    tile: usize,
    shapes: Shapes,
    packing: Packing,
    weights: wgpu::Buffer,
    pipeline: wgpu::ComputePipeline,
    chunks: Vec<Chunk>,
    /// `inserted` at the last upload (None: nothing uploaded yet).
    synced: Option<u64>,
    /// Rows written by the latest `sync` (to check that uploads are incremental).
    pub last_upload_rows: usize,
    pub last_timing: SweepTiming,
}

impl GpuSweep {
    /// A mirror for a buffer of `capacity` rows, for networks shaped as `nets`.
    pub fn new(
        ctx: GpuContext,
        nets: &SweepNets,
        obs_dim: usize,
        act_dim: usize,
        capacity: usize,
        opts: GpuSweepOptions,
    ) -> Result<GpuSweep> {
        let shapes = Shapes::of(nets);
        let sac = matches!(nets.actor.policy, TargetPolicy::Sac { .. });
        shapes.check(obs_dim, act_dim, sac)?;
        let packing = Packing::new(&shapes, act_dim);
        let (od, ad) = (obs_dim, act_dim);
        let stride = 2 * od + ad + 6;
        let xw = pad4(od + ad);
        let hw = packing
            .table
            .iter()
            .map(|t| t[1] as usize)
            .max()
            .unwrap_or(4)
            .max(pad4(ad));
        let limits = &ctx.limits;
        let shared = |tile: usize| (xw + hw + 7 + ad) * tile * 4;
        let tile = match opts.tile {
            Some(t) if [4, 8, 16, 32, 64].contains(&t) => t,
            Some(t) => bail!("GPU sweep: tile {t} must be one of 4, 8, 16, 32, 64"),
            None => *[32, 16, 8, 4]
                .iter()
                .find(|&&t| shared(t) <= limits.max_compute_workgroup_storage_size as usize)
                .with_context(|| {
                    format!(
                        "GPU sweep: layers {hw} wide need {} B of workgroup memory even at 4 rows; {} \
                         allows {} B",
                        shared(4),
                        ctx.adapter,
                        limits.max_compute_workgroup_storage_size
                    )
                })?,
        };
        if shared(tile) > limits.max_compute_workgroup_storage_size as usize {
            bail!(
                "GPU sweep: tile {tile} needs {} B of workgroup memory, {} allows {} B",
                shared(tile),
                ctx.adapter,
                limits.max_compute_workgroup_storage_size
            );
        }
        if (limits.max_compute_invocations_per_workgroup as usize) < THREADS
            || (limits.max_compute_workgroup_size_x as usize) < THREADS
        {
            bail!(
                "GPU sweep: {} cannot run {THREADS}-thread workgroups",
                ctx.adapter
            );
        }
        let cg = THREADS / (tile / 4);
        let maxb = (hw / 4).div_ceil(cg);

        // rows per chunk: the binding and buffer limits on the row data, the workgroup count limit
        let bind_limit = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size) as usize;
        let by_binding = bind_limit / (stride * 4);
        let by_groups = limits.max_compute_workgroups_per_dimension as usize * tile;
        let mut chunk_rows = capacity.min(by_binding).min(by_groups);
        if let Some(m) = opts.max_chunk_rows {
            chunk_rows = chunk_rows.min(m);
        }
        if chunk_rows == 0 {
            bail!(
                "GPU sweep: one {}-float row exceeds {}'s storage-buffer limit",
                stride,
                ctx.adapter
            );
        }

        let header = format!(
            "const TILE: u32 = {tile}u;\nconst XW: u32 = {xw}u;\nconst HW: u32 = {hw}u;\n\
             const MAXB: u32 = {maxb}u;\nconst OD: u32 = {od}u;\nconst AD: u32 = {ad}u;\n\
             const STRIDE: u32 = {stride}u;\nconst LOG_STD_MIN: f32 = {:?};\n\
             const LOG_STD_MAX: f32 = {:?};\n",
            crate::agent::nets::LOG_STD_MIN as f32,
            crate::agent::nets::LOG_STD_MAX as f32
        );
        let device = &ctx.device;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("priority_sweep.wgsl"),
            source: wgpu::ShaderSource::Wgsl(format!("{header}{SHADER}").into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("priority sweep"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });

        let storage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST;
        let buffer = |label: &str, size: usize, usage| {
            device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: size.max(16) as u64,
                usage,
                mapped_at_creation: false,
            })
        };
        let weights = buffer("weights", packing.vec4s * 16, storage);
        let table: Vec<u32> = packing.table.iter().flatten().copied().collect();
        let layers = buffer("layers", table.len() * 4, storage);
        ctx.queue.write_buffer(&layers, 0, bytemuck::cast_slice(&table));
        let layout = pipeline.get_bind_group_layout(0);
        let mut chunks = Vec::new();
        for start in (0..capacity).step_by(chunk_rows) {
            let rows = chunk_rows.min(capacity - start);
            let data = buffer("rows", rows * stride * 4, storage);
            let params = buffer(
                "params",
                96,
                wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            );
            let out = buffer(
                "out",
                rows * 16,
                wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            );
            let staging = buffer(
                "staging",
                rows * 16,
                wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            );
            let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("priority sweep chunk"),
                layout: &layout,
                entries: &[
                    entry(0, &data),
                    entry(1, &weights),
                    entry(2, &layers),
                    entry(3, &params),
                    entry(4, &out),
                ],
            });
            chunks.push(Chunk {
                start,
                rows,
                data,
                params,
                out,
                staging,
                bind,
            });
        }
        Ok(GpuSweep {
            ctx,
            obs_dim,
            act_dim,
            stride,
            capacity,
            tile,
            shapes,
            packing,
            weights,
            pipeline,
            chunks,
            synced: None,
            last_upload_rows: 0,
            last_timing: SweepTiming::default(),
        })
    }

    /// Give the device back (to build another mirror on it).
    pub fn into_context(self) -> GpuContext {
        self.ctx
    }
    pub fn adapter(&self) -> &crate::agent::device::AdapterSummary {
        &self.ctx.adapter
    }
    pub fn chunks(&self) -> usize {
        self.chunks.len()
    }
    pub fn tile(&self) -> usize {
        self.tile
    }

    /// Bring the mirror up to date with a ring buffer of this capacity that has had `inserted`
    /// insertions: only the slots written since the last sync are uploaded (all after a wrap-around
    /// larger than the buffer, or the first time).
    pub fn sync(&mut self, t: &Transitions, inserted: u64) -> Result<()> {
        let n = t.len();
        let cap = self.capacity as u64;
        if n as u64 != inserted.min(cap) {
            bail!("GPU sweep: {n} rows held but {inserted} inserted into a buffer of {cap}");
        }
        if t.obs_dim != self.obs_dim || t.act_dim != self.act_dim {
            bail!(
                "GPU sweep: transitions of widths {}/{}, mirror built for {}/{}",
                t.obs_dim,
                t.act_dim,
                self.obs_dim,
                self.act_dim
            );
        }
        let new = match self.synced {
            Some(s) if s <= inserted && inserted - s < cap => inserted - s,
            _ => n as u64,
        };
        let first = if new == n as u64 {
            0
        } else {
            (inserted - new) % cap
        };
        // the slots [first, first + new) modulo the capacity: at most two contiguous ranges
        let head = new.min(cap - first);
        self.write_rows(t, first as usize, head as usize);
        self.write_rows(t, 0, (new - head) as usize);
        self.synced = Some(inserted);
        self.last_upload_rows = new as usize;
        Ok(())
    }

    /// Interleave rows [start, start + count) and write them into their chunks.
    fn write_rows(&self, t: &Transitions, start: usize, count: usize) {
        let (od, ad, st) = (self.obs_dim, self.act_dim, self.stride);
        for c in &self.chunks {
            let lo = start.max(c.start);
            let hi = (start + count).min(c.start + c.rows);
            // at most 65536 rows per staging copy, to bound host memory
            let mut a = lo;
            while a < hi {
                let b = (a + 65536).min(hi);
                let mut buf = vec![0f32; (b - a) * st];
                for (k, row) in buf.chunks_exact_mut(st).enumerate() {
                    let s = a + k;
                    row[..od].copy_from_slice(&t.obs[s * od..(s + 1) * od]);
                    row[od..od + ad].copy_from_slice(&t.action[s * ad..(s + 1) * ad]);
                    row[od + ad..2 * od + ad].copy_from_slice(&t.next_obs[s * od..(s + 1) * od]);
                    let tail = &mut row[2 * od + ad..];
                    tail[0] = t.reward[s];
                    tail[1] = t.terminated[s] as f32;
                    tail[2] = f32::from_bits(t.step[s] as u32);
                    tail[3] = f32::from_bits((t.step[s] >> 32) as u32);
                    tail[4] = f32::from_bits(t.ids[s] as u32);
                    tail[5] = f32::from_bits((t.ids[s] >> 32) as u32);
                }
                let offset = ((a - c.start) * st * 4) as u64;
                self.ctx
                    .queue
                    .write_buffer(&c.data, offset, bytemuck::cast_slice(&buf));
                a = b;
            }
        }
    }

    /// Sweep rows [0, n) of the mirror (call `sync` first): |TD|, DoE and the leaves p^alpha.
    pub fn run(
        &mut self,
        nets: &SweepNets,
        rule: &PriorityParams,
        n: usize,
    ) -> Result<(SweepOutput, Vec<f32>)> {
        if Shapes::of(nets) != self.shapes {
            bail!("GPU sweep: the networks changed shape since the mirror was built");
        }
        if let Some(s) = &nets.snapshot
            && (shapes_of(&s.q1) != self.shapes.critic || shapes_of(&s.q2) != self.shapes.critic)
        {
            bail!("GPU sweep: the snapshot's shape differs from the critic's");
        }
        if n > self.capacity || self.synced.is_none_or(|s| s.min(self.capacity as u64) < n as u64) {
            bail!(
                "GPU sweep: {n} rows asked for, {} uploaded",
                self.synced.unwrap_or(0).min(self.capacity as u64)
            );
        }
        let t0 = Instant::now();
        let q = &self.ctx.queue;
        q.write_buffer(&self.weights, 0, bytemuck::cast_slice(&self.packing.pack(nets)));
        let (blo, bhi) = rule.boundary.map_or((0, 0), |b| (b as u32, (b >> 32) as u32));
        let variant = match rule.variant {
            crate::deer::Variant::Full => 0u32,
            crate::deer::Variant::NoDw => 1,
            crate::deer::Variant::TdOnly => 2,
            crate::deer::Variant::DoeOnly => 3,
        };
        let active: Vec<(&Chunk, usize)> = self
            .chunks
            .iter()
            .filter(|c| c.start < n)
            .map(|c| (c, (n - c.start).min(c.rows)))
            .collect();
        let (sac, ent_alpha, pn, nc) = match &nets.actor.policy {
            TargetPolicy::Sac { alpha, .. } => (1u32, *alpha, 0.0f32, 0.0f32),
            TargetPolicy::Td3 {
                policy_noise,
                noise_clip,
            } => (0, 0.0, *policy_noise, *noise_clip),
        };
        for &(c, rows) in &active {
            let p: [u32; 24] = [
                rows as u32,
                self.shapes.actor.len() as u32,
                self.shapes.critic.len() as u32,
                u32::from(nets.snapshot.is_some()),
                (nets.gamma).to_bits(),
                (rule.alpha as f32).to_bits(),
                (rule.eps as f32).to_bits(),
                (rule.s_weight as f32).to_bits(),
                variant,
                u32::from(rule.boundary.is_some()),
                blo,
                bhi,
                self.packing.scale as u32,
                self.packing.bias as u32,
                sac,
                nets.noise.base(),
                ent_alpha.to_bits(),
                pn.to_bits(),
                nc.to_bits(),
                0,
                0,
                0,
                0,
                0,
            ];
            q.write_buffer(&c.params, 0, bytemuck::cast_slice(&p));
        }
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.pipeline);
            for &(c, rows) in &active {
                pass.set_bind_group(0, &c.bind, &[]);
                pass.dispatch_workgroups(rows.div_ceil(self.tile) as u32, 1, 1);
            }
        }
        for &(c, rows) in &active {
            enc.copy_buffer_to_buffer(&c.out, 0, &c.staging, 0, (rows * 16) as u64);
        }
        let t1 = Instant::now();
        q.submit([enc.finish()]);
        for &(c, rows) in &active {
            c.staging
                .map_async(wgpu::MapMode::Read, ..(rows * 16) as u64, |r| {
                    if let Err(e) = r {
                        eprintln!("GPU sweep: mapping the results failed: {e}");
                    }
                });
        }
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .context("GPU sweep: waiting for the device")?;
        let t2 = Instant::now();
        let snapshot = nets.snapshot.is_some();
        let mut out = SweepOutput {
            abs_td: Vec::with_capacity(n),
            doe: Vec::with_capacity(n),
            q_snap: Vec::with_capacity(if snapshot { n } else { 0 }),
        };
        let mut leaves = Vec::with_capacity(n);
        for &(c, rows) in &active {
            {
                let view = c
                    .staging
                    .get_mapped_range(..(rows * 16) as u64)
                    .context("GPU sweep: reading the results back")?;
                let v: &[f32] = bytemuck::cast_slice(&view);
                for r in v.chunks_exact(4) {
                    out.abs_td.push(r[0]);
                    out.doe.push(r[1]);
                    leaves.push(r[2]);
                    if snapshot {
                        out.q_snap.push(r[3]);
                    }
                }
            }
            c.staging.unmap();
        }
        let t3 = Instant::now();
        self.last_timing = SweepTiming {
            weights_ms: (t1 - t0).as_secs_f64() * 1e3,
            gpu_ms: (t2 - t1).as_secs_f64() * 1e3,
            read_ms: (t3 - t2).as_secs_f64() * 1e3,
        };
        Ok((out, leaves))
    }
}

fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

impl RefreshBackend for GpuSweep {
    fn name(&self) -> String {
        format!("gpu ({})", self.adapter())
    }
    fn refresh(
        &mut self,
        t: &Transitions,
        inserted: u64,
        nets: &SweepNets,
        rule: &PriorityParams,
        n: usize,
    ) -> Result<(SweepOutput, Vec<f32>)> {
        self.sync(t, inserted)?;
        self.run(nets, rule, n)
    }
}
