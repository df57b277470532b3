// torch.optim.Adam, as the CPU backend (moments below 1e-30 flushed to zero).
// u0.x = len, u1.x = bitcast sqrt(1 - beta2^t); f0 = (lr / (1 - beta1^t), beta1, beta2, eps).
@group(0) @binding(1) var<storage, read> ad_g: array<f32>;
@group(0) @binding(2) var<storage, read_write> ad_p: array<f32>;
@group(0) @binding(3) var<storage, read_write> ad_m: array<f32>;
@group(0) @binding(4) var<storage, read_write> ad_v: array<f32>;

@compute @workgroup_size(256)
fn adam(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    let g = ad_g[i];
    let b1 = P.f0.y; let b2 = P.f0.z;
    var m = b1 * ad_m[i] + (1.0 - b1) * g;
    var v = b2 * ad_v[i] + (1.0 - b2) * g * g;
    if (abs(m) < 1e-30) { m = 0.0; }
    if (v < 1e-30) { v = 0.0; }
    ad_m[i] = m;
    ad_v[i] = v;
    let denom = sqrt(v) / bitcast<f32>(P.u1.x) + P.f0.w;
    ad_p[i] = ad_p[i] - P.f0.x * m / denom;
}
