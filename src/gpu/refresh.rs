//! The WGSL priority refresh (`shaders/priority_refresh.wgsl`): the replay buffer mirrored on the GPU in
//! chunk-sized storage buffers (uploaded incrementally: only the slots written since the last refresh),
//! the networks packed into one weight buffer per refresh, one fused dispatch per chunk, and |TD|, DoE
//! and the leaf p^alpha read back once per refresh for the CPU sum-tree rebuild.
//!
//! A chunk is as many rows as the adapter's storage-buffer binding limit (and its workgroup-count
//! limit) allows: one chunk for a 1M buffer on a desktop GPU, several where the limits are small.

use std::time::Instant;

use anyhow::{Context, Result, bail};

use super::GpuContext;
use super::packing::{Packing, Shapes, pad4, shapes_of};
use crate::adapt::refresh::{PriorityParams, RefreshBackend, RefreshNets, RefreshOutput, Transitions};
use crate::agent::weights::TargetPolicy;

const SHADER: &str = include_str!("../../shaders/priority_refresh.wgsl");
const THREADS: usize = 256;

/// The shader's uniform block `Params` (shaders/priority_refresh.wgsl), field for field: 24
/// four-byte words, a multiple of 16 bytes as WGSL's uniform layout asks.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
struct Params {
    rows: u32,
    actor_layers: u32,
    critic_layers: u32,
    has_snapshot: u32,
    gamma: f32,
    alpha: f32,
    eps: f32,
    s_weight: f32,
    variant: u32,
    has_boundary: u32,
    boundary_lo: u32,
    boundary_hi: u32,
    scale: u32,
    bias: u32,
    sac: u32,
    noise_base: u32,
    ent_alpha: f32,
    policy_noise: f32,
    noise_clip: f32,
    inv_scale: f32,
    _pad: [u32; 4],
}

const _: () = assert!(std::mem::size_of::<Params>() == 96);
// SAFETY: repr(C), every field a 4-byte integer or float (any bit pattern valid), no padding
// (the size check above), so the all-zero pattern is valid and the bytes are plain data.
unsafe impl bytemuck::Zeroable for Params {}
// SAFETY: as above.
unsafe impl bytemuck::Pod for Params {}

/// Knobs for tests and tuning; the defaults follow the adapter's limits.
#[derive(Clone, Copy, Debug, Default)]
pub struct GpuRefreshOptions {
    /// At most this many rows per chunk (below the adapter's own limit).
    pub max_chunk_rows: Option<usize>,
    /// Rows per workgroup (4, 8, 16, 32 or 64); default: the largest the workgroup memory holds.
    pub tile: Option<usize>,
}

/// Where each refresh's time went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RefreshTiming {
    /// Packing and writing the weights and per-chunk parameters.
    pub weights_ms: f64,
    /// From submit until every chunk's results are mapped (the compute and the copies).
    pub gpu_ms: f64,
    /// Copying the mapped results out.
    pub read_ms: f64,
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

/// The GPU-resident mirror of one replay buffer and the refresh pipeline for one set of network shapes.
pub struct GpuRefresh {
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
    pub last_timing: RefreshTiming,
}

/// The sizes a refresh pipeline is compiled for: the shader's constants and the rows per chunk.
struct Plan {
    /// Rows per workgroup.
    tile: usize,
    /// The widest layer input (obs + action, padded) and the widest layer output, in floats.
    xw: usize,
    hw: usize,
    /// Vec4 blocks of a layer's output each thread computes.
    maxb: usize,
    stride: usize,
    chunk_rows: usize,
}

impl Plan {
    /// Fit the pipeline to the adapter's limits (workgroup memory, threads, binding sizes).
    fn new(
        ctx: &GpuContext,
        packing: &Packing,
        od: usize,
        ad: usize,
        capacity: usize,
        opts: GpuRefreshOptions,
    ) -> Result<Plan> {
        let xw = pad4(od + ad);
        let hw = packing
            .table
            .iter()
            .map(|t| t[1] as usize)
            .max()
            .unwrap_or(4)
            .max(pad4(ad));
        let tile = choose_tile(ctx, opts.tile, hw, |tile| (xw + hw + 7 + ad) * tile * 4)?;
        let limits = &ctx.limits;
        if (limits.max_compute_invocations_per_workgroup as usize) < THREADS
            || (limits.max_compute_workgroup_size_x as usize) < THREADS
        {
            bail!(
                "GPU refresh: {} cannot run {THREADS}-thread workgroups",
                ctx.adapter
            );
        }
        let maxb = (hw / 4).div_ceil(THREADS / (tile / 4));
        let stride = 2 * od + ad + 6;
        let chunk_rows = chunk_rows(ctx, stride, tile, capacity, opts.max_chunk_rows)?;
        Ok(Plan {
            tile,
            xw,
            hw,
            maxb,
            stride,
            chunk_rows,
        })
    }

    /// The shader's compile-time constants, prepended to its source.
    fn header(&self, od: usize, ad: usize) -> String {
        let (tile, xw, hw, maxb, stride) = (self.tile, self.xw, self.hw, self.maxb, self.stride);
        format!(
            "const TILE: u32 = {tile}u;\nconst XW: u32 = {xw}u;\nconst HW: u32 = {hw}u;\n\
             const MAXB: u32 = {maxb}u;\nconst OD: u32 = {od}u;\nconst AD: u32 = {ad}u;\n\
             const STRIDE: u32 = {stride}u;\nconst LOG_STD_MIN: f32 = {:?};\n\
             const LOG_STD_MAX: f32 = {:?};\n",
            crate::agent::nets::LOG_STD_MIN as f32,
            crate::agent::nets::LOG_STD_MAX as f32
        )
    }
}

/// Rows per workgroup for layers `hw` wide: the one asked for, or the largest whose workgroup
/// memory (`shared(tile)` bytes) the adapter allows.
fn choose_tile(
    ctx: &GpuContext,
    asked: Option<usize>,
    hw: usize,
    shared: impl Fn(usize) -> usize,
) -> Result<usize> {
    let allowed = ctx.limits.max_compute_workgroup_storage_size as usize;
    let tile = match asked {
        Some(t) if [4, 8, 16, 32, 64].contains(&t) => t,
        Some(t) => bail!("GPU refresh: tile {t} must be one of 4, 8, 16, 32, 64"),
        None => *[32, 16, 8, 4].iter().find(|&&t| shared(t) <= allowed).with_context(|| {
            format!(
                "GPU refresh: layers {hw} wide need {} B of workgroup memory even at 4 rows; {} allows {allowed} B",
                shared(4),
                ctx.adapter
            )
        })?,
    };
    if shared(tile) > allowed {
        bail!(
            "GPU refresh: tile {tile} needs {} B of workgroup memory, {} allows {allowed} B",
            shared(tile),
            ctx.adapter
        );
    }
    Ok(tile)
}

/// Rows per chunk: the binding and buffer limits on the row data, the workgroup-count limit, and
/// the caller's cap.
fn chunk_rows(
    ctx: &GpuContext,
    stride: usize,
    tile: usize,
    capacity: usize,
    cap: Option<usize>,
) -> Result<usize> {
    let limits = &ctx.limits;
    let bind_limit = limits.max_storage_buffer_binding_size.min(limits.max_buffer_size) as usize;
    let by_binding = bind_limit / (stride * 4);
    let by_groups = limits.max_compute_workgroups_per_dimension as usize * tile;
    let rows = capacity
        .min(by_binding)
        .min(by_groups)
        .min(cap.unwrap_or(usize::MAX));
    if rows == 0 {
        bail!(
            "GPU refresh: one {stride}-float row exceeds {}'s storage-buffer limit",
            ctx.adapter
        );
    }
    Ok(rows)
}

fn make_buffer(ctx: &GpuContext, label: &str, size: usize, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16) as u64,
        usage,
        mapped_at_creation: false,
    })
}

fn compile(ctx: &GpuContext, header: &str) -> wgpu::ComputePipeline {
    let module = ctx.device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("priority_refresh.wgsl"),
        source: wgpu::ShaderSource::Wgsl(format!("{header}{SHADER}").into()),
    });
    ctx.device
        .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("priority refresh"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        })
}

const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE.union(wgpu::BufferUsages::COPY_DST);

/// One chunk's row, parameter, output and staging buffers, bound with the shared weights and layer
/// table.
fn make_chunk(
    ctx: &GpuContext,
    pipeline: &wgpu::ComputePipeline,
    shared: [&wgpu::Buffer; 2],
    start: usize,
    rows: usize,
    stride: usize,
) -> Chunk {
    use wgpu::BufferUsages as U;
    let data = make_buffer(ctx, "rows", rows * stride * 4, STORAGE);
    let params = make_buffer(ctx, "params", 96, U::UNIFORM | U::COPY_DST);
    let out = make_buffer(ctx, "out", rows * 16, U::STORAGE | U::COPY_SRC);
    let staging = make_buffer(ctx, "staging", rows * 16, U::MAP_READ | U::COPY_DST);
    let bind = ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("priority refresh chunk"),
        layout: &pipeline.get_bind_group_layout(0),
        entries: &[
            entry(0, &data),
            entry(1, shared[0]),
            entry(2, shared[1]),
            entry(3, &params),
            entry(4, &out),
        ],
    });
    Chunk {
        start,
        rows,
        data,
        params,
        out,
        staging,
        bind,
    }
}

impl GpuRefresh {
    /// A mirror for a buffer of `capacity` rows, for networks shaped as `nets`.
    pub fn new(
        ctx: GpuContext,
        nets: &RefreshNets,
        obs_dim: usize,
        act_dim: usize,
        capacity: usize,
        opts: GpuRefreshOptions,
    ) -> Result<GpuRefresh> {
        let shapes = Shapes::of(nets);
        let sac = matches!(nets.actor.policy, TargetPolicy::Sac { .. });
        shapes.check(obs_dim, act_dim, sac)?;
        let packing = Packing::new(&shapes, act_dim);
        let plan = Plan::new(&ctx, &packing, obs_dim, act_dim, capacity, opts)?;
        let pipeline = compile(&ctx, &plan.header(obs_dim, act_dim));
        let weights = make_buffer(&ctx, "weights", packing.vec4s * 16, STORAGE);
        let table: Vec<u32> = packing.table.iter().flatten().copied().collect();
        let layers = make_buffer(&ctx, "layers", table.len() * 4, STORAGE);
        ctx.queue.write_buffer(&layers, 0, bytemuck::cast_slice(&table));
        let chunks = (0..capacity)
            .step_by(plan.chunk_rows)
            .map(|start| {
                let rows = plan.chunk_rows.min(capacity - start);
                make_chunk(&ctx, &pipeline, [&weights, &layers], start, rows, plan.stride)
            })
            .collect();
        Ok(GpuRefresh {
            ctx,
            obs_dim,
            act_dim,
            stride: plan.stride,
            capacity,
            tile: plan.tile,
            shapes,
            packing,
            weights,
            pipeline,
            chunks,
            synced: None,
            last_upload_rows: 0,
            last_timing: RefreshTiming::default(),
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
            bail!("GPU refresh: {n} rows held but {inserted} inserted into a buffer of {cap}");
        }
        if t.obs_dim != self.obs_dim || t.act_dim != self.act_dim {
            bail!(
                "GPU refresh: transitions of widths {}/{}, mirror built for {}/{}",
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

    /// Refresh rows [0, n) of the mirror (call `sync` first): |TD|, DoE and the leaves p^alpha.
    pub fn run(
        &mut self,
        nets: &RefreshNets,
        rule: &PriorityParams,
        n: usize,
    ) -> Result<(RefreshOutput, Vec<f32>)> {
        self.check_run(nets, n)?;
        let t0 = Instant::now();
        let q = &self.ctx.queue;
        q.write_buffer(&self.weights, 0, bytemuck::cast_slice(&self.packing.pack(nets)));
        let active: Vec<(&Chunk, usize)> = self
            .chunks
            .iter()
            .filter(|c| c.start < n)
            .map(|c| (c, (n - c.start).min(c.rows)))
            .collect();
        for &(c, rows) in &active {
            q.write_buffer(&c.params, 0, bytemuck::bytes_of(&self.params(nets, rule, rows)));
        }
        let t1 = Instant::now();
        self.dispatch_and_wait(&active)?;
        let t2 = Instant::now();
        let out = read_back(&active, n, nets.snapshot.is_some())?;
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        self.last_timing = RefreshTiming {
            weights_ms: ms(t0, t1),
            gpu_ms: ms(t1, t2),
            read_ms: ms(t2, t3),
        };
        Ok(out)
    }

    /// The networks still have the mirror's shapes and `n` rows are uploaded.
    fn check_run(&self, nets: &RefreshNets, n: usize) -> Result<()> {
        if Shapes::of(nets) != self.shapes {
            bail!("GPU refresh: the networks changed shape since the mirror was built");
        }
        if let Some(s) = &nets.snapshot
            && (shapes_of(&s.q1) != self.shapes.critic || shapes_of(&s.q2) != self.shapes.critic)
        {
            bail!("GPU refresh: the snapshot's shape differs from the critic's");
        }
        let uploaded = self.synced.map_or(0, |s| s.min(self.capacity as u64));
        if n > self.capacity || self.synced.is_none() || uploaded < n as u64 {
            bail!("GPU refresh: {n} rows asked for, {uploaded} uploaded");
        }
        Ok(())
    }

    /// One chunk's uniform block.
    fn params(&self, nets: &RefreshNets, rule: &PriorityParams, rows: usize) -> Params {
        let variant = match rule.variant {
            crate::adapt::Variant::Full => 0u32,
            crate::adapt::Variant::NoDw => 1,
            crate::adapt::Variant::TdOnly => 2,
            crate::adapt::Variant::DoeOnly => 3,
        };
        let (sac, ent_alpha, policy_noise, noise_clip) = match &nets.actor.policy {
            TargetPolicy::Sac { alpha, .. } => (1u32, *alpha, 0.0f32, 0.0f32),
            TargetPolicy::Td3 {
                policy_noise,
                noise_clip,
            } => (0, 0.0, *policy_noise, *noise_clip),
        };
        let b = rule.boundary.unwrap_or(0);
        Params {
            rows: rows as u32,
            actor_layers: self.shapes.actor.len() as u32,
            critic_layers: self.shapes.critic.len() as u32,
            has_snapshot: u32::from(nets.snapshot.is_some()),
            gamma: nets.gamma,
            alpha: rule.alpha as f32,
            eps: rule.eps as f32,
            s_weight: rule.s_weight as f32,
            variant,
            has_boundary: u32::from(rule.boundary.is_some()),
            boundary_lo: b as u32,
            boundary_hi: (b >> 32) as u32,
            scale: self.packing.scale as u32,
            bias: self.packing.bias as u32,
            sac,
            noise_base: nets.noise.base(),
            ent_alpha,
            policy_noise,
            noise_clip,
            inv_scale: (1.0 / rule.scale) as f32,
            _pad: [0; 4],
        }
    }

    /// One dispatch per chunk, the results copied to the staging buffers, mapped, and waited for.
    fn dispatch_and_wait(&self, active: &[(&Chunk, usize)]) -> Result<()> {
        let mut enc = self.ctx.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.pipeline);
            for &(c, rows) in active {
                pass.set_bind_group(0, &c.bind, &[]);
                pass.dispatch_workgroups(rows.div_ceil(self.tile) as u32, 1, 1);
            }
        }
        for &(c, rows) in active {
            enc.copy_buffer_to_buffer(&c.out, 0, &c.staging, 0, (rows * 16) as u64);
        }
        self.ctx.queue.submit([enc.finish()]);
        for &(c, rows) in active {
            c.staging
                .map_async(wgpu::MapMode::Read, ..(rows * 16) as u64, |r| {
                    if let Err(e) = r {
                        tracing::error!("GPU refresh: mapping the results failed: {e}");
                    }
                });
        }
        self.ctx
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .context("GPU refresh: waiting for the device")?;
        Ok(())
    }
}

/// The mapped results, four floats per row (|TD|, DoE, leaf, snapshot value), split into the
/// refresh's output and the leaves; every staging buffer unmapped again.
fn read_back(active: &[(&Chunk, usize)], n: usize, snapshot: bool) -> Result<(RefreshOutput, Vec<f32>)> {
    let mut out = RefreshOutput {
        abs_td: Vec::with_capacity(n),
        doe: Vec::with_capacity(n),
        q_snap: Vec::with_capacity(if snapshot { n } else { 0 }),
    };
    let mut leaves = Vec::with_capacity(n);
    for &(c, rows) in active {
        {
            let view = c
                .staging
                .get_mapped_range(..(rows * 16) as u64)
                .context("GPU refresh: reading the results back")?;
            for r in bytemuck::cast_slice::<u8, f32>(&view).chunks_exact(4) {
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
    Ok((out, leaves))
}

fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry {
        binding,
        resource: buffer.as_entire_binding(),
    }
}

impl RefreshBackend for GpuRefresh {
    fn name(&self) -> String {
        format!("gpu ({})", self.adapter())
    }
    fn refresh(
        &mut self,
        t: &Transitions,
        inserted: u64,
        nets: &RefreshNets,
        rule: &PriorityParams,
        n: usize,
    ) -> Result<(RefreshOutput, Vec<f64>)> {
        self.sync(t, inserted)?;
        let (out, leaves) = self.run(nets, rule, n)?;
        Ok((out, leaves.into_iter().map(f64::from).collect()))
    }
}
