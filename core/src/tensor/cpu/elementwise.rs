//! Elementwise ops and reductions on slices.

use crate::tensor::backend::{Act, StackReduce};

pub fn bias_grad(dy: &[f32], db: &mut [f32], groups: usize, rows: usize, cols: usize) {
    for g in 0..groups {
        let out = &mut db[g * cols..(g + 1) * cols];
        out.fill(0.0);
        for row in dy[g * rows * cols..(g + 1) * rows * cols].chunks_exact(cols) {
            out.iter_mut().zip(row).for_each(|(o, &v)| *o += v);
        }
    }
}

pub fn reduce_stack(x: &[f32], per: usize, len: usize, op: StackReduce, out: &mut [f32]) {
    let groups = x.len() / (per * len);
    for k in 0..groups {
        let o = &mut out[k * len..(k + 1) * len];
        o.copy_from_slice(&x[k * per * len..][..len]);
        for j in 1..per {
            let src = &x[(k * per + j) * len..][..len];
            match op {
                StackReduce::Min => o.iter_mut().zip(src).for_each(|(o, &v)| *o = o.min(v)),
                StackReduce::Mean | StackReduce::Sum => {
                    o.iter_mut().zip(src).for_each(|(o, &v)| *o += v)
                }
            }
        }
        if op == StackReduce::Mean {
            let inv = 1.0 / per as f32;
            o.iter_mut().for_each(|v| *v *= inv);
        }
    }
}

pub fn sq_err_grad(
    x: &[f32],
    y: &[f32],
    per: usize,
    len: usize,
    scale: f32,
    out: &mut [f32],
    loss: &mut [f32],
) {
    let g_total = x.len() / len;
    for k in 0..g_total / per {
        let mut acc = 0.0f32;
        let target = &y[k * len..(k + 1) * len];
        for j in 0..per {
            let g = k * per + j;
            let xs = &x[g * len..(g + 1) * len];
            let os = &mut out[g * len..(g + 1) * len];
            for ((o, &x), &t) in os.iter_mut().zip(xs).zip(target) {
                let d = x - t;
                acc += d * d;
                *o = scale * d;
            }
        }
        loss[k] = acc;
    }
}

/// Runs `$body` compiled for AVX2+FMA when the CPU has them, else for the baseline target:
/// the same source, vectorised 8-wide where it can be.
macro_rules! multiversion {
    ($name:ident, ($($arg:ident : $ty:ty),*), $body:block) => {
        pub fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn fast($($arg: $ty),*) $body
                if super::simd::Simd::detect() >= super::simd::Simd::Avx2 {
                    // SAFETY: the CPU supports the enabled features (checked just above).
                    return unsafe { fast($($arg),*) };
                }
            }
            $body
        }
    };
}

// `x = act(x + bias)` on whole rows of a `[G, rows, cols]` buffer: `x` holds rows `r0..` (row r
// belongs to group `r / rows`, whose bias is `bias[g·cols..]`). Built for AVX2 too: forward
// products run it on every block they finish.
multiversion!(bias_act_rows, (x: &mut [f32], r0: usize, bias: &[f32], rows: usize, cols: usize, act: Act), {
    for (i, row) in x.chunks_exact_mut(cols).enumerate() {
        let g = (r0 + i) / rows;
        let b = &bias[g * cols..(g + 1) * cols];
        match act {
            Act::Identity => row.iter_mut().zip(b).for_each(|(v, &b)| *v += b),
            Act::Relu => row
                .iter_mut()
                .zip(b)
                .for_each(|(v, &b)| *v = (*v + b).max(0.0)),
            Act::Tanh => row
                .iter_mut()
                .zip(b)
                .for_each(|(v, &b)| *v = (*v + b).tanh()),
        }
    }
});

multiversion!(act_backward, (dy: &mut [f32], y: &[f32], act: Act), {
    match act {
        Act::Identity => {}
        // Branch-free so that it vectorises.
        Act::Relu => dy.iter_mut().zip(y).for_each(|(d, &y)| *d = if y > 0.0 { *d } else { 0.0 }),
        Act::Tanh => dy.iter_mut().zip(y).for_each(|(d, &y)| *d *= 1.0 - y * y),
    }
});

multiversion!(axpby, (a: f32, x: &[f32], b: f32, y: &mut [f32]), {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = a * x + b * *y;
    }
});
