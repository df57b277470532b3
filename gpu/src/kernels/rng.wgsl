// The counter-based generator of visor-core's tensor::rng, bit for bit: PCG hash, two words
// per stream position, Box–Muller (cosine branch). u0 = (len, key, lo, mode), mode 0 normal
// (f0.x = std), 1 uniform [f0.x, f0.y), 2 indices in [0, u1.x); the block is written from
// element u1.y on (one dispatch per stacked agent, each with its own key).
@group(0) @binding(1) var<storage, read_write> rn_f: array<f32>;
@group(0) @binding(1) var<storage, read_write> rn_u: array<u32>;

fn pcg(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

fn unit(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}

@compute @workgroup_size(256)
fn fill_float(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    let key = P.u0.y;
    let x1 = pcg((P.u0.z + i) ^ key);
    let x2 = pcg(x1 ^ key ^ 0x9e3779b9u);
    if (P.u0.w == 0u) {
        let u1 = 1.0 - unit(x1);
        let u2 = unit(x2);
        rn_f[P.u1.y + i] = P.f0.x * sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
    } else {
        rn_f[P.u1.y + i] = P.f0.x + (P.f0.y - P.f0.x) * unit(x1);
    }
}

@compute @workgroup_size(256)
fn fill_index(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    let key = P.u0.y;
    let x1 = pcg((P.u0.z + i) ^ key);
    // Lemire's multiply-shift: the high 32 bits of x1 · n, from 16-bit halves (no u64 in WGSL).
    let n = P.u1.x;
    let a_lo = x1 & 0xffffu; let a_hi = x1 >> 16u;
    let b_lo = n & 0xffffu; let b_hi = n >> 16u;
    let lo_lo = a_lo * b_lo;
    let hi_lo = a_hi * b_lo;
    let lo_hi = a_lo * b_hi;
    let hi_hi = a_hi * b_hi;
    let cross = (lo_lo >> 16u) + (hi_lo & 0xffffu) + (lo_hi & 0xffffu);
    rn_u[P.u1.y + i] = hi_hi + (hi_lo >> 16u) + (lo_hi >> 16u) + (cross >> 16u);
}
