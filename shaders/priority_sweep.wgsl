// DEER's whole-buffer priority sweep, fused: one workgroup takes TILE transitions through every
// network of the sweep (the actor at s', the twin target critics at (s', a'), the twin live critics
// and the twin snapshot critics at (s, a)) and writes |TD|, DoE and the sum-tree leaf p^alpha.
//
// The host prepends the compile-time sizes:
//   const TILE: u32  rows per workgroup (a multiple of 4, at most 64)
//   const XW: u32    input width, pad4(obs_dim + act_dim)
//   const HW: u32    widest layer output, padded to 4
//   const MAXB: u32  4-column blocks each thread owns per layer
//   const OD, AD, STRIDE: u32  obs and action widths, floats per stored row
// Every layer is a tiled matrix product: activations live in workgroup memory as [feature][row]
// (vec4 = 4 consecutive rows), each thread accumulates a 4-row x (4 x MAXB)-column block in
// registers, reading weights as vec4 rows of W (row-major [fan_in][fan_out], zero-padded to 4).
// Equations: y = r + gamma (1 - done) min(Q'1, Q'2)(s', a'); |TD| = max_i |y - Q_i(s, a)|;
// DoE (Eq. 10) = |min(Q1, Q2) - min(Q1s, Q2s)|; p from Eqs. 15-16 or |TD|; leaf = (p + eps)^alpha.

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
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> rows: array<f32>;
@group(0) @binding(1) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> layers: array<Layer>;
@group(0) @binding(3) var<uniform> params: Params;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

var<workgroup> xs: array<vec4<f32>, XW * RG>;
var<workgroup> hs: array<vec4<f32>, HW * RG>;
var<workgroup> qs: array<f32, 6u * TILE>;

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
        let pre = hs[j * RG + r / 4u][r % 4u];
        let a = tanh_acc(pre) * weights[params.scale + j / 4u][j % 4u] + weights[params.bias + j / 4u][j % 4u];
        xs[(OD + j) * RG + r / 4u][r % 4u] = a;
    }
    workgroupBarrier();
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
        let y = reward + params.gamma * (1.0 - done) * min(qs[lid], qs[TILE + lid]);
        let td = max(abs(y - q1), abs(y - q2));
        var doe = 0.0;
        if (params.has_snapshot != 0u) {
            doe = abs(min(q1, q2) - min(qs[4u * TILE + lid], qs[5u * TILE + lid]));  // Eq. 10
        }
        var p = td;
        if (params.has_boundary != 0u) {
            let pre = step_hi < params.boundary_hi
                || (step_hi == params.boundary_hi && step_lo <= params.boundary_lo);
            if (pre) {
                p = 2.0 / (1.0 + exp(doe));  // Eq. 15: 2 sig(-DoE)
            } else if (params.variant == 0u) {
                let s = params.s_weight;  // Eq. 16
                p = s * centred_sigmoid(doe) + (1.0 - s) * centred_sigmoid(td);
            } else if (params.variant == 1u) {
                p = 0.5 * centred_sigmoid(doe) + 0.5 * centred_sigmoid(td);
            } else if (params.variant == 2u) {
                p = centred_sigmoid(td);
            } else {
                p = centred_sigmoid(doe);
            }
        }
        out[3u * row] = td;
        out[3u * row + 1u] = doe;
        out[3u * row + 2u] = pow(p + params.eps, params.alpha);  // Eq. 17's p^alpha
    }
}
