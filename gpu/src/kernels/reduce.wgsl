// Reductions to one value per group, one workgroup per group (tree reduction in workgroup
// memory): the squared error of sq_err_grad, mean |x|, and the sum of a whole buffer.
// u0 = (group_len, mode, slot, accumulate); mode 0: sum (x - y[g/per])^2 with u1.x = per, u1.y = len;
// mode 1: mean |x|; mode 2: sum x.
@group(0) @binding(1) var<storage, read> rd_x: array<f32>;
@group(0) @binding(2) var<storage, read> rd_y: array<f32>;
@group(0) @binding(3) var<storage, read_write> rd_out: array<f32>;

var<workgroup> part: array<f32, 256>;

@compute @workgroup_size(256)
fn reduce_groups(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let n = P.u0.x;
    let k = wg.x;
    var acc = 0.0;
    for (var i = lid.x; i < n; i = i + 256u) {
        let idx = k * n + i;
        let v = rd_x[idx];
        if (P.u0.y == 0u) {
            let len = P.u1.y;
            let g = idx / len;
            let d = v - rd_y[(g / P.u1.x) * len + idx % len];
            acc = acc + d * d;
        } else if (P.u0.y == 1u) {
            acc = acc + abs(v);
        } else {
            acc = acc + v;
        }
    }
    part[lid.x] = acc;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s = s >> 1u) {
        if (lid.x < s) { part[lid.x] = part[lid.x] + part[lid.x + s]; }
        workgroupBarrier();
    }
    if (lid.x == 0u) {
        var r = part[0];
        if (P.u0.y == 1u) { r = r / f32(n); }
        let o = P.u0.z + k;
        if (P.u0.w == 1u) { rd_out[o] = rd_out[o] + r; } else { rd_out[o] = r; }
    }
}
