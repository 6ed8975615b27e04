// DEER's whole-buffer priority refresh, fused: one workgroup takes TILE transitions through every
// network of the refresh (the actor at s', the twin target critics at (s', a'), the twin live critics
// and the twin snapshot critics at (s, a)) and writes |TD|, DoE, the sum-tree leaf p^alpha and the
// snapshot's min(Q1s, Q2s)(s, a).
//
// The host prepends the compile-time sizes:
//   const TILE: u32  rows per workgroup (a multiple of 4, at most 64)
//   const XW: u32    input width, pad4(obs_dim + act_dim)
//   const HW: u32    widest layer output, padded to 4
//   const MAXB: u32  4-column blocks each thread owns per layer
//   const OD, AD, STRIDE: u32  obs and action widths, floats per stored row
//   const LOG_STD_MIN, LOG_STD_MAX: f32  SAC's log-std range
// A stored row: obs, action, next obs, reward, done, insertion step (lo, hi bits), id (lo, hi bits).
// Every layer is a tiled matrix product: activations live in workgroup memory as [feature][row]
// (vec4 = 4 consecutive rows), each thread accumulates a 4-row x (4 x MAXB)-column block in
// registers, reading weights as vec4 rows of W (row-major [fan_in][fan_out], zero-padded to 4).
// Equations: a' and its noise z as the critic's training target draws them (z from the counter-based
// `TargetNoise`, keyed by the step and the transition's id); SAC: a' = tanh(mu + e^ls z) scale + bias
// and y = r + gamma (1 - done) (min(Q'1, Q'2)(s', a') - alpha log pi(a'|s')); TD3: a' = clamp(tanh(mu')
// scale + bias + clip(z pn, -nc, nc) scale, low, high) and y = r + gamma (1 - done) min(Q'1, Q'2)(s', a');
// |TD| = max_i |y - Q_i(s, a)| (Eq. 8); DoE (Eq. 10) = |min(Q1, Q2) - min(Q1s, Q2s)|; p from Eqs. 15-16
// or |TD|; leaf = (p + eps)^alpha (Eq. 17).

const THREADS: u32 = 256u;
const RG: u32 = TILE / 4u;          // row groups of 4
const CG: u32 = THREADS / RG;       // column groups

struct Layer {
    fan_in: u32,   // padded to 4
    fan_out: u32,  // padded to 4
    w: u32,        // offset of W in vec4 units
    b: u32,        // offset of the bias in vec4 units
}

struct Params {
    rows: u32,          // transitions in this chunk
    actor_layers: u32,
    critic_layers: u32,
    has_snapshot: u32,
    gamma: f32,
    alpha: f32,
    eps: f32,
    s_weight: f32,      // Eq. 16's S, already mapped into [0, 1]
    variant: u32,       // 0 full, 1 w/o DW, 2 TD-only, 3 DoE-only
    has_boundary: u32,
    boundary_lo: u32,   // the newest change point (global env step), split into u32 halves
    boundary_hi: u32,
    scale: u32,         // actor action scale, vec4 offset
    bias: u32,          // actor action bias, vec4 offset
    sac: u32,           // 1: SAC (the last actor layer holds [mean | log_std]), 0: TD3
    noise_base: u32,    // TargetNoise's base word for this step
    ent_alpha: f32,     // SAC's temperature
    policy_noise: f32,  // TD3's target smoothing noise and its clip (fractions of the scale)
    noise_clip: f32,
    inv_scale: f32,     // 1 / s: Eqs. 15-16 read DoE / s and |TD| / s (1: the paper's rule)
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
    _pad4: u32,
}

@group(0) @binding(0) var<storage, read> rows: array<f32>;
@group(0) @binding(1) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> layers: array<Layer>;
@group(0) @binding(3) var<uniform> params: Params;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

var<workgroup> xs: array<vec4<f32>, XW * RG>;
var<workgroup> hs: array<vec4<f32>, HW * RG>;
var<workgroup> qs: array<f32, 7u * TILE>;   // Q'1, Q'2, Q1, Q2, Q1s, Q2s, SAC's log pi
var<workgroup> lps: array<f32, AD * TILE>;  // SAC's log pi terms per action dimension

// One dense layer for the tile: hs <- act(src W + b), src = xs (first layer) or hs (in place:
// every thread finishes reading before any writes).
fn dense(l: u32, from_x: bool, relu: bool, rg: u32, cg: u32) {
    let layer = layers[l];
    let nb = layer.fan_out / 4u;
    var acc: array<vec4<f32>, 4u * MAXB>;
    for (var i = 0u; i < layer.fan_in; i++) {
        var x: vec4<f32>;
        if (from_x) {
            x = xs[i * RG + rg];
        } else {
            x = hs[i * RG + rg];
        }
        let wrow = layer.w + i * nb;
        for (var b = 0u; b < MAXB; b++) {
            let cb = cg + b * CG;
            if (cb < nb) {
                let w = weights[wrow + cb];
                acc[b * 4u + 0u] += x.x * w;
                acc[b * 4u + 1u] += x.y * w;
                acc[b * 4u + 2u] += x.z * w;
                acc[b * 4u + 3u] += x.w * w;
            }
        }
    }
    workgroupBarrier();
    for (var b = 0u; b < MAXB; b++) {
        let cb = cg + b * CG;
        if (cb < nb) {
            let bias = weights[layer.b + cb];
            var v0 = acc[b * 4u + 0u] + bias;
            var v1 = acc[b * 4u + 1u] + bias;
            var v2 = acc[b * 4u + 2u] + bias;
            var v3 = acc[b * 4u + 3u] + bias;
            if (relu) {
                v0 = max(v0, vec4<f32>(0.0));
                v1 = max(v1, vec4<f32>(0.0));
                v2 = max(v2, vec4<f32>(0.0));
                v3 = max(v3, vec4<f32>(0.0));
            }
            // column c = 4 cb + k of rows 4 rg .. 4 rg + 3
            hs[(cb * 4u + 0u) * RG + rg] = vec4<f32>(v0.x, v1.x, v2.x, v3.x);
            hs[(cb * 4u + 1u) * RG + rg] = vec4<f32>(v0.y, v1.y, v2.y, v3.y);
            hs[(cb * 4u + 2u) * RG + rg] = vec4<f32>(v0.z, v1.z, v2.z, v3.z);
            hs[(cb * 4u + 3u) * RG + rg] = vec4<f32>(v0.w, v1.w, v2.w, v3.w);
        }
    }
    workgroupBarrier();
}

// A critic: `critic_layers` dense layers from xs, ReLU between; its scalar output goes to qs[slot].
fn critic(first: u32, slot: u32, lid: u32, rg: u32, cg: u32) {
    let n = params.critic_layers;
    for (var l = 0u; l < n; l++) {
        dense(first + l, l == 0u, l + 1u < n, rg, cg);
    }
    if (lid < TILE) {
        qs[slot * TILE + lid] = hs[lid / 4u][lid % 4u];
    }
    workgroupBarrier();
}

// Fill xs columns [col, col + width) with the stored floats at `offset` of each row (0 past the end).
fn load(base: u32, offset: u32, col: u32, width: u32, lid: u32) {
    for (var e = lid; e < TILE * width; e += THREADS) {
        let r = e / width;
        let i = e % width;
        var v = 0.0;
        if (base + r < params.rows) {
            v = rows[(base + r) * STRIDE + offset + i];
        }
        xs[(col + i) * RG + r / 4u][r % 4u] = v;
    }
}

// tanh without the cancellation of (e^x - e^-x) / (e^x + e^-x) near 0 (the precision Vulkan allows
// for the builtin): a Taylor series below 0.3 (truncation < 2e-8 relative), 1 - 2 / (e^2x + 1) above.
fn tanh_acc(x: f32) -> f32 {
    let a = abs(x);
    if (a < 0.3) {
        let x2 = x * x;
        return x * (1.0 + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0 + x2 * (62.0 / 2835.0)))));
    }
    let t = 1.0 - 2.0 / (exp(2.0 * min(a, 15.0)) + 1.0);
    return select(t, -t, x < 0.0);
}

// PCG's output permutation (Jarzynski and Olano 2020), as `rng::pcg_hash`.
fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// `TargetNoise::normal`: Box-Muller from two 24-bit uniforms in (0, 1].
fn target_noise(id_lo: u32, id_hi: u32, j: u32) -> f32 {
    let row = pcg(params.noise_base ^ pcg(id_lo ^ pcg(id_hi)));
    let u0 = f32((pcg(row ^ pcg(2u * j)) >> 8u) + 1u) * (1.0 / 16777216.0);
    let u1 = f32((pcg(row ^ pcg(2u * j + 1u)) >> 8u) + 1u) * (1.0 / 16777216.0);
    return sqrt(-2.0 * log(u0)) * cos(6.2831855 * u1);
}

// 2 sig(x) - 1 = tanh(x / 2), accurate for small x (|TD| and DoE are often near 0).
fn centred_sigmoid(x: f32) -> f32 {
    return tanh_acc(0.5 * x);
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let base = wid.x * TILE;
    let rg = lid / CG;
    let cg = lid % CG;
    let na = params.actor_layers;
    let nc = params.critic_layers;

    // a' = tanh(actor(s')) * scale + bias, written next to s' in xs
    for (var e = lid; e < XW * RG; e += THREADS) {
        xs[e] = vec4<f32>(0.0);
    }
    workgroupBarrier();
    load(base, OD + AD, 0u, OD, lid);
    workgroupBarrier();
    for (var l = 0u; l < na; l++) {
        dense(l, l == 0u, l + 1u < na, rg, cg);
    }
    for (var e = lid; e < TILE * AD; e += THREADS) {
        let r = e / AD;
        let j = e % AD;
        let scale = weights[params.scale + j / 4u][j % 4u];
        let bias = weights[params.bias + j / 4u][j % 4u];
        var z = 0.0;
        if (base + r < params.rows) {
            let at = (base + r) * STRIDE + 2u * OD + AD;
            z = target_noise(bitcast<u32>(rows[at + 4u]), bitcast<u32>(rows[at + 5u]), j);
        }
        let pre = hs[j * RG + r / 4u][r % 4u];
        var a: f32;
        if (params.sac != 0u) {
            // as GaussianActor::sample, with log_std squashed into [LOG_STD_MIN, LOG_STD_MAX]
            let ls = (tanh_acc(hs[(AD + j) * RG + r / 4u][r % 4u]) + 1.0) * (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) + LOG_STD_MIN;
            let y = tanh_acc(pre + exp(ls) * z);
            a = y * scale + bias;
            lps[j * TILE + r] = -0.5 * z * z - ls - 0.9189385 - log(scale * (1.0 - y * y) + 1e-6);
        } else {
            let noise = clamp(z * params.policy_noise, -params.noise_clip, params.noise_clip) * scale;
            a = clamp(tanh_acc(pre) * scale + bias + noise, bias - scale, bias + scale);
        }
        xs[(OD + j) * RG + r / 4u][r % 4u] = a;
    }
    workgroupBarrier();
    if (lid < TILE) {
        var lp = 0.0;
        for (var j = 0u; j < AD; j++) {
            lp += lps[j * TILE + lid];
        }
        qs[6u * TILE + lid] = lp;
    }
    critic(na, 0u, lid, rg, cg);            // target Q'1
    critic(na + nc, 1u, lid, rg, cg);       // target Q'2

    // (s, a)
    load(base, 0u, 0u, OD + AD, lid);
    workgroupBarrier();
    critic(na + 2u * nc, 2u, lid, rg, cg);  // Q1
    critic(na + 3u * nc, 3u, lid, rg, cg);  // Q2
    if (params.has_snapshot != 0u) {
        critic(na + 4u * nc, 4u, lid, rg, cg);  // snapshot Q1
        critic(na + 5u * nc, 5u, lid, rg, cg);  // snapshot Q2
    }

    let row = base + lid;
    if (lid < TILE && row < params.rows) {
        let at = row * STRIDE + 2u * OD + AD;
        let reward = rows[at];
        let done = rows[at + 1u];
        let step_lo = bitcast<u32>(rows[at + 2u]);
        let step_hi = bitcast<u32>(rows[at + 3u]);
        let q1 = qs[2u * TILE + lid];
        let q2 = qs[3u * TILE + lid];
        var v = min(qs[lid], qs[TILE + lid]);
        if (params.sac != 0u) {
            v -= params.ent_alpha * qs[6u * TILE + lid];
        }
        let y = reward + params.gamma * (1.0 - done) * v;
        let td = max(abs(y - q1), abs(y - q2));
        var doe = 0.0;
        var q_snap = 0.0;
        if (params.has_snapshot != 0u) {
            q_snap = min(qs[4u * TILE + lid], qs[5u * TILE + lid]);
            doe = abs(min(q1, q2) - q_snap);  // Eq. 10
        }
        var p = td;
        if (params.has_boundary != 0u) {
            let pre = step_hi < params.boundary_hi
                || (step_hi == params.boundary_hi && step_lo <= params.boundary_lo);
            let doe_s = doe * params.inv_scale;
            let td_s = td * params.inv_scale;
            if (pre) {
                p = 2.0 / (1.0 + exp(doe_s));  // Eq. 15: 2 sig(-DoE)
            } else if (params.variant == 0u) {
                let s = params.s_weight;  // Eq. 16
                p = s * centred_sigmoid(doe_s) + (1.0 - s) * centred_sigmoid(td_s);
            } else if (params.variant == 1u) {
                p = 0.5 * centred_sigmoid(doe_s) + 0.5 * centred_sigmoid(td_s);
            } else if (params.variant == 2u) {
                p = centred_sigmoid(td_s);
            } else {
                p = centred_sigmoid(doe_s);
            }
        }
        out[4u * row] = td;
        out[4u * row + 1u] = doe;
        out[4u * row + 2u] = pow(p + params.eps, params.alpha);  // Eq. 17's p^alpha
        out[4u * row + 3u] = q_snap;
    }
}
