// Elementwise ops, one entry point each. Binding 0 is the parameter block (common.wgsl); then
// the read-only buffers, then the read-write ones. Variables of different entry points may share
// binding numbers (WGSL allows it when no entry point uses both).

// --- bias_act: x[g, r, c] = act(x + bias[g, c]); u0 = (groups, rows, cols, act), act 0 id, 1 relu, 2 tanh.
@group(0) @binding(1) var<storage, read> ba_bias: array<f32>;
@group(0) @binding(2) var<storage, read_write> ba_x: array<f32>;
@compute @workgroup_size(256)
fn bias_act(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let rows = P.u0.y; let cols = P.u0.z;
    if (i >= P.u0.x * rows * cols) { return; }
    let g = i / (rows * cols);
    let c = i % cols;
    let z = ba_x[i] + ba_bias[g * cols + c];
    if (P.u0.w == 1u) { ba_x[i] = max(z, 0.0); } else if (P.u0.w == 2u) { ba_x[i] = tanh(z); } else { ba_x[i] = z; }
}

// --- act_backward: dy *= act'(y); u0 = (len, act).
@group(0) @binding(1) var<storage, read> ab_y: array<f32>;
@group(0) @binding(2) var<storage, read_write> ab_dy: array<f32>;
@compute @workgroup_size(256)
fn act_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    if (P.u0.y == 1u) {
        if (ab_y[i] <= 0.0) { ab_dy[i] = 0.0; }
    } else if (P.u0.y == 2u) {
        let y = ab_y[i];
        ab_dy[i] = ab_dy[i] * (1.0 - y * y);
    }
}

// --- axpby: y = a x + b y; u0.x = len, f0 = (a, b).
@group(0) @binding(1) var<storage, read> ax_x: array<f32>;
@group(0) @binding(2) var<storage, read_write> ax_y: array<f32>;
@compute @workgroup_size(256)
fn axpby(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    ax_y[i] = P.f0.x * ax_x[i] + P.f0.y * ax_y[i];
}

// --- copy: dst = src; u0.x = len.
@group(0) @binding(1) var<storage, read> cp_src: array<f32>;
@group(0) @binding(2) var<storage, read_write> cp_dst: array<f32>;
@compute @workgroup_size(256)
fn copy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    cp_dst[i] = cp_src[i];
}

// --- fill / clamp on one buffer: u0 = (len, mode), mode 0 fill f0.x, 1 clamp [f0.x, f0.y].
@group(0) @binding(1) var<storage, read_write> fc_x: array<f32>;
@compute @workgroup_size(256)
fn fill_clamp(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    if (P.u0.y == 0u) { fc_x[i] = P.f0.x; } else { fc_x[i] = clamp(fc_x[i], P.f0.x, P.f0.y); }
}

// --- td_target: q = r + gamma (1 - term) q; u0.x = len, f0.x = gamma.
@group(0) @binding(1) var<storage, read> td_r: array<f32>;
@group(0) @binding(2) var<storage, read> td_term: array<f32>;
@group(0) @binding(3) var<storage, read_write> td_q: array<f32>;
@compute @workgroup_size(256)
fn td_target(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    td_q[i] = td_r[i] + P.f0.x * (1.0 - td_term[i]) * td_q[i];
}

// --- scale_by_inv: x[k, :] *= coef / max(s[k], floor); u0 = (groups, len per group), f0 = (coef, floor).
@group(0) @binding(1) var<storage, read> si_s: array<f32>;
@group(0) @binding(2) var<storage, read_write> si_x: array<f32>;
@compute @workgroup_size(256)
fn scale_by_inv(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let len = P.u0.y;
    if (i >= P.u0.x * len) { return; }
    si_x[i] = si_x[i] * (P.f0.x / max(si_s[i / len], P.f0.y));
}

// --- copy_cols: u0 = (src_cols, src_off, dst_cols, dst_off), u1 = (width, rows).
@group(0) @binding(1) var<storage, read> cc_src: array<f32>;
@group(0) @binding(2) var<storage, read_write> cc_dst: array<f32>;
@compute @workgroup_size(256)
fn copy_cols(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let width = P.u1.x;
    if (i >= width * P.u1.y) { return; }
    let r = i / width; let j = i % width;
    cc_dst[r * P.u0.z + P.u0.w + j] = cc_src[r * P.u0.x + P.u0.y + j];
}

// --- gather_rows: dst[i, :] = src[idx[i], :]; u0 = (cols, count).
@group(0) @binding(1) var<storage, read> gr_src: array<f32>;
@group(0) @binding(2) var<storage, read> gr_idx: array<u32>;
@group(0) @binding(3) var<storage, read_write> gr_dst: array<f32>;
@compute @workgroup_size(256)
fn gather_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let cols = P.u0.x;
    if (i >= cols * P.u0.y) { return; }
    let r = i / cols; let c = i % cols;
    gr_dst[i] = gr_src[gr_idx[r] * cols + c];
}

// --- sq_err_grad (elementwise part): out[g, i] = scale (x[g, i] - y[g / per, i]); u0 = (total, per, len), f0.x = scale.
@group(0) @binding(1) var<storage, read> se_x: array<f32>;
@group(0) @binding(2) var<storage, read> se_y: array<f32>;
@group(0) @binding(3) var<storage, read_write> se_out: array<f32>;
@compute @workgroup_size(256)
fn sq_err_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    if (i >= P.u0.x) { return; }
    let len = P.u0.z;
    let g = i / len;
    let t = (g / P.u0.y) * len + i % len;
    se_out[i] = P.f0.x * (se_x[i] - se_y[t]);
}

// --- reduce_stack: out[k, i] = red_j x[(k per + j), i]; u0 = (groups, per, len, op), op 0 mean, 1 min, 2 sum.
@group(0) @binding(1) var<storage, read> rs_x: array<f32>;
@group(0) @binding(2) var<storage, read_write> rs_out: array<f32>;
@compute @workgroup_size(256)
fn reduce_stack(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let per = P.u0.y; let len = P.u0.z;
    if (i >= P.u0.x * len) { return; }
    let k = i / len; let e = i % len;
    var acc = rs_x[(k * per) * len + e];
    for (var j = 1u; j < per; j = j + 1u) {
        let v = rs_x[(k * per + j) * len + e];
        if (P.u0.w == 1u) { acc = min(acc, v); } else { acc = acc + v; }
    }
    if (P.u0.w == 0u) { acc = acc / f32(per); }
    rs_out[i] = acc;
}

// --- bias_grad: db[g, c] = sum_r dy[g, r, c]; u0 = (groups, rows, cols).
@group(0) @binding(1) var<storage, read> bg_dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> bg_db: array<f32>;
@compute @workgroup_size(256)
fn bias_grad(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat(gid, nwg);
    let rows = P.u0.y; let cols = P.u0.z;
    if (i >= P.u0.x * cols) { return; }
    let g = i / cols; let c = i % cols;
    var acc = 0.0;
    for (var r = 0u; r < rows; r = r + 1u) { acc = acc + bg_dy[(g * rows + r) * cols + c]; }
    bg_db[i] = acc;
}
