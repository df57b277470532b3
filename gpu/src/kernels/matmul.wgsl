// C[g] (+)= op(A[g / a_div]) · op(B[g / b_div]), 16 × 16 tiles through workgroup memory.
// u0 = (batch, m, n, k), u1 = (a_t, b_t, a_div, b_div), f0.x = accumulate (0 or 1).
@group(0) @binding(1) var<storage, read> A: array<f32>;
@group(0) @binding(2) var<storage, read> B: array<f32>;
@group(0) @binding(3) var<storage, read_write> C: array<f32>;

var<workgroup> As: array<array<f32, 16>, 16>;
var<workgroup> Bs: array<array<f32, 16>, 16>;

@compute @workgroup_size(16, 16, 1)
fn matmul(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let m = P.u0.y; let n = P.u0.z; let k = P.u0.w;
    let g = wg.z;
    let row = wg.y * 16u + lid.y;
    let col = wg.x * 16u + lid.x;
    let ga = (g / P.u1.z) * m * k;
    let gb = (g / P.u1.w) * k * n;
    var acc = 0.0;
    let tiles = (k + 15u) / 16u;
    for (var t = 0u; t < tiles; t = t + 1u) {
        let ka = t * 16u + lid.x;
        var av = 0.0;
        if (row < m && ka < k) {
            if (P.u1.x == 1u) { av = A[ga + ka * m + row]; } else { av = A[ga + row * k + ka]; }
        }
        As[lid.y][lid.x] = av;
        let kb = t * 16u + lid.y;
        var bv = 0.0;
        if (kb < k && col < n) {
            if (P.u1.y == 1u) { bv = B[gb + col * k + kb]; } else { bv = B[gb + kb * n + col]; }
        }
        Bs[lid.y][lid.x] = bv;
        workgroupBarrier();
        for (var i = 0u; i < 16u; i = i + 1u) {
            acc = acc + As[lid.y][i] * Bs[i][lid.x];
        }
        workgroupBarrier();
    }
    if (row < m && col < n) {
        let idx = g * m * n + row * n + col;
        if (P.f0.x > 0.5) { C[idx] = C[idx] + acc; } else { C[idx] = acc; }
    }
}
