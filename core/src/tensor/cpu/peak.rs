//! The machine's fp32 FMA peak, measured: benchmark figures are reported as a fraction of it,
//! because these machines differ (AVX2 with 128-bit FMA units, AVX-512 with two 512-bit ones)
//! and a spec-sheet number says nothing about a shared virtual core.

use std::time::{Duration, Instant};

use super::simd::Simd;

/// GFLOP/s of independent FMA chains at `simd`'s width on `threads` threads at once (each
/// thread runs for about `time`). Twelve chains cover the FMA latency × ports of current cores.
pub fn peak_gflops(simd: Simd, threads: usize, time: Duration) -> f64 {
    let simd = simd.capped();
    let threads = threads.max(1);
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|_| s.spawn(move || one_thread(simd, time)))
            .collect();
        hs.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    })
}

fn one_thread(simd: Simd, time: Duration) -> f64 {
    let t0 = Instant::now();
    let mut flops = 0f64;
    let mut sink = 0f32;
    while t0.elapsed() < time {
        let (f, s) = burst(simd, 1 << 20);
        flops += f;
        sink += s;
    }
    std::hint::black_box(sink);
    flops / t0.elapsed().as_secs_f64() / 1e9
}

/// `iters` rounds of 12 FMAs; returns (FLOPs, a value that depends on every chain).
#[cfg_attr(not(target_arch = "x86_64"), allow(unused_variables))]
fn burst(simd: Simd, iters: usize) -> (f64, f32) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `simd` was capped at the detected level.
        unsafe {
            match simd {
                Simd::Avx512 => return (iters as f64 * 12.0 * 32.0, fma512(iters)),
                Simd::Avx2 => return (iters as f64 * 12.0 * 16.0, fma256(iters)),
                Simd::Scalar => {}
            }
        }
    }
    let mut a = [1f32; 12];
    for _ in 0..iters {
        for v in &mut a {
            *v = v.mul_add(0.999_999, 1e-7);
        }
        std::hint::black_box(&mut a);
    }
    (iters as f64 * 12.0 * 2.0, a.iter().sum())
}

macro_rules! fma_chains {
    ($name:ident, $feat:literal, $ty:ty, $set1:ident, $fma:ident, $first:ident) => {
        /// # Safety
        /// The CPU must support the enabled features.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feat)]
        unsafe fn $name(iters: usize) -> f32 {
            use std::arch::x86_64::*;
            let b = $set1(0.999_999);
            let c = $set1(1e-7);
            let mut a: [$ty; 12] = [$set1(1.0); 12];
            for _ in 0..iters {
                for v in &mut a {
                    *v = $fma(*v, b, c);
                }
            }
            let mut s = 0f32;
            for v in a {
                s += $first(v);
            }
            s
        }
    };
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn first512(v: std::arch::x86_64::__m512) -> f32 {
    std::arch::x86_64::_mm512_reduce_add_ps(v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn first256(v: std::arch::x86_64::__m256) -> f32 {
    std::arch::x86_64::_mm256_cvtss_f32(v)
}

fma_chains!(
    fma512,
    "avx512f",
    __m512,
    _mm512_set1_ps,
    _mm512_fmadd_ps,
    first512
);
fma_chains!(
    fma256,
    "avx2,fma",
    __m256,
    _mm256_set1_ps,
    _mm256_fmadd_ps,
    first256
);

/// GB/s of a STREAM-style triad (`a = b + s · c`, counted as 12 bytes an element: two reads and
/// one write) over arrays far larger than any cache, on `threads` threads at once, each for
/// about `time`. The memory-traffic counterpart of [`peak_gflops`]: stacked agents at batch 8
/// stream every agent's weights, gradients and moments each step, so their throughput is
/// bounded by this, not by FLOPs.
pub fn stream_gbps(threads: usize, time: Duration) -> f64 {
    /// Elements per array: 3 × 32 MiB a thread, well past the last-level cache.
    const LEN: usize = 8 << 20;
    let threads = threads.max(1);
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(move || {
                    let b = vec![1.0f32; LEN];
                    let c = vec![2.0f32; LEN];
                    let mut a = vec![0.0f32; LEN];
                    // One untimed pass faults the pages in.
                    triad(&mut a, &b, &c, 0.5);
                    let t0 = Instant::now();
                    let mut passes = 0u64;
                    while t0.elapsed() < time || passes == 0 {
                        triad(&mut a, &b, &c, 0.5);
                        passes += 1;
                    }
                    std::hint::black_box(&a);
                    (passes * LEN as u64 * 12) as f64 / t0.elapsed().as_secs_f64() / 1e9
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap_or(0.0)).sum()
    })
}

fn triad(a: &mut [f32], b: &[f32], c: &[f32], s: f32) {
    for ((a, &b), &c) in a.iter_mut().zip(b).zip(c) {
        *a = b + s * c;
    }
}
