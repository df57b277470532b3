//! Elementwise ops and reductions on slices.

use crate::tensor::backend::{Act, StackReduce};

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

// Biases `lo..lo + out.len()` of a `[G, cols]` bias gradient of `dy` `[G, rows, cols]`:
// `out[b − lo] = Σ_r dy[g, r, c]` for bias b = g·cols + c, each summed over the rows in order
// from zero, so any cut of the biases between the cores gives the same bits. Run on one core,
// this pass over dY was 1.2% of a batch-256 step (`visor bench train --profile`); split between
// the two (`Cpu::bias_grad`) it takes about half the time.
multiversion!(bias_grad_range, (dy: &[f32], out: &mut [f32], lo: usize, rows: usize, cols: usize), {
    let mut b = lo;
    let mut rest = out;
    while !rest.is_empty() {
        let (g, c0) = (b / cols, b % cols);
        let take = (cols - c0).min(rest.len());
        let (seg, tail) = rest.split_at_mut(take);
        seg.fill(0.0);
        for r in 0..rows {
            let at = (g * rows + r) * cols + c0;
            seg.iter_mut().zip(&dy[at..at + take]).for_each(|(o, &v)| *o += v);
        }
        b += take;
        rest = tail;
    }
});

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

multiversion!(tanh_backward, (dy: &mut [f32], y: &[f32]), {
    dy.iter_mut().zip(y).for_each(|(d, &y)| *d *= 1.0 - y * y);
});

/// `dy ⊙= act'(y)` with `y = act(x)`.
pub fn act_backward(dy: &mut [f32], y: &[f32], act: Act) {
    match act {
        Act::Identity => {}
        Act::Relu => relu_backward(dy, y),
        Act::Tanh => tanh_backward(dy, y),
    }
}

/// `dy = 0` where `y ≤ 0`. Written as a select (`if y > 0 { d } else { 0 }`), LLVM stores the
/// zeros with a masked store (`vmaskmovps`), microcoded on AMD: 2.4 cycles an element and 4–5%
/// of a batch-256 step on a Zen 4. The AVX2 path masks with an AND and stores every lane; the
/// bits are the same (+0.0 where y ≤ 0, d elsewhere).
fn relu_backward(dy: &mut [f32], y: &[f32]) {
    let n = dy.len().min(y.len());
    #[cfg(target_arch = "x86_64")]
    let done = if super::simd::Simd::detect() >= super::simd::Simd::Avx2 {
        // SAFETY: AVX2 was detected; both slices hold n elements.
        unsafe { relu_backward_avx2(&mut dy[..n], &y[..n]) }
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    dy[done..n]
        .iter_mut()
        .zip(&y[done..n])
        .for_each(|(d, &y)| *d = if y > 0.0 { *d } else { 0.0 });
}

/// Whole 8-lane blocks of [`relu_backward`]; returns how many elements it did.
///
/// # Safety
/// The CPU must support AVX2; the slices have the same length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_backward_avx2(dy: &mut [f32], y: &[f32]) -> usize {
    use std::arch::x86_64::*;
    let n = dy.len() / 8 * 8;
    let (dp, yp) = (dy.as_mut_ptr(), y.as_ptr());
    let zero = _mm256_setzero_ps();
    // SAFETY: i + 8 <= n <= both lengths.
    unsafe {
        for i in (0..n).step_by(8) {
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(yp.add(i)), zero);
            _mm256_storeu_ps(dp.add(i), _mm256_and_ps(_mm256_loadu_ps(dp.add(i)), keep));
        }
    }
    n
}

multiversion!(axpby, (a: f32, x: &[f32], b: f32, y: &mut [f32]), {
    for (y, &x) in y.iter_mut().zip(x) {
        *y = a * x + b * *y;
    }
});

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector ReLU backward against the select it replaces, bit for bit: signed zeros,
    /// NaN, infinities and subnormals in `y` and `d`, at lengths with and without a tail.
    #[test]
    fn relu_backward_is_the_select_bit_for_bit() {
        let specials = [
            0.0f32,
            -0.0,
            1.0,
            -1.0,
            f32::NAN,
            f32::INFINITY,
            -f32::INFINITY,
            1e-40,
        ];
        for n in [0, 7, 8, 61] {
            let y: Vec<f32> = (0..n)
                .map(|i| specials[(i * 5 + 1) % specials.len()])
                .collect();
            let d0: Vec<f32> = (0..n).map(|i| specials[(i * 3) % specials.len()]).collect();
            let mut d = d0.clone();
            relu_backward(&mut d, &y);
            for i in 0..n {
                let want = if y[i] > 0.0 { d0[i] } else { 0.0 };
                assert_eq!(d[i].to_bits(), want.to_bits(), "n = {n}, element {i}");
            }
        }
    }
}
