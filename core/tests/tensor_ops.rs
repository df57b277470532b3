//! CPU backend ops against plain reference loops, on fresh random inputs.

use visor_core::nn::StackedMlp;
use visor_core::tensor::conformance::rand_vec;
use visor_core::tensor::{Act, AdamStep, Backend, Cpu, CpuBuf, MatMul, Simd, StackReduce};

/// Element (i, kk) of group g's op(A) and element (kk, j) of its op(B), in `mm`'s layouts.
fn operands(
    mm: &MatMul,
    (a, b): (&[f32], &[f32]),
    g: usize,
    i: usize,
    j: usize,
    kk: usize,
) -> (f32, f32) {
    let (m, n, k) = (mm.m, mm.n, mm.k);
    let ao = (g / mm.a_div) * m * k;
    let bo = (g / mm.b_div) * k * n;
    let av = if mm.a_t {
        a[ao + kk * m + i]
    } else {
        a[ao + i * k + kk]
    };
    let bv = if mm.b_t {
        b[bo + j * k + kk]
    } else {
        b[bo + kk * n + j]
    };
    (av, bv)
}

fn naive(mm: &MatMul, a: &[f32], b: &[f32], c0: &[f32]) -> Vec<f32> {
    let (m, n, k) = (mm.m, mm.n, mm.k);
    let mut c = c0.to_vec();
    for g in 0..mm.batch {
        for i in 0..m {
            for j in 0..n {
                let mut s = 0f64;
                for kk in 0..k {
                    let (av, bv) = operands(mm, (a, b), g, i, j, kk);
                    s += av as f64 * bv as f64;
                }
                let dst = &mut c[g * m * n + i * n + j];
                *dst = if mm.accumulate {
                    *dst + s as f32
                } else {
                    s as f32
                };
            }
        }
    }
    c
}

/// Every kernel path (AVX-512, AVX2, plain + matrixmultiply, as far as this CPU goes) on one and
/// two threads against the f64 reference; one and two threads must also agree bit for bit.
#[test]
fn matmul_matches_reference_in_every_layout() {
    let levels = [Simd::Scalar, Simd::Avx2, Simd::Avx512];
    let mut backends: Vec<Cpu> = levels
        .iter()
        .flat_map(|&s| {
            [
                Cpu::with_threads(1).with_simd(s),
                Cpu::with_threads(2).with_simd(s),
            ]
        })
        .collect();
    let mut seed = 1;
    // Sizes hit the small-batch kernels (with and without remainders), the packed sgemm, and the
    // split of a stacked weight's rows between the two parts (with and without a cut group).
    for &(m, n, k) in &[
        (8, 256, 12),
        (8, 16, 256),
        (5, 19, 7),
        (64, 40, 8),
        (33, 35, 37),
        (1, 1, 1),
        (8, 3, 256),
        (8, 256, 256),
        (8, 1, 256),
        (12, 18, 256),
        (96, 48, 40),
        // Dot-product tiles over whole 16-lane chunks of k and a masked tail.
        (8, 10, 40),
    ] {
        for a_t in [false, true] {
            for b_t in [false, true] {
                for (batch, a_div) in [(1, 1), (3, 3), (4, 2)] {
                    for accumulate in [false, true] {
                        seed += 1;
                        let mm = MatMul {
                            batch,
                            m,
                            n,
                            k,
                            a_t,
                            b_t,
                            a_div,
                            b_div: 1,
                            accumulate,
                        };
                        let a = rand_vec(batch / a_div * m * k, seed);
                        let b = rand_vec(batch * k * n, seed + 1000);
                        let c0 = rand_vec(batch * m * n, seed + 2000);
                        let want = naive(&mm, &a, &b, &c0);
                        let mut got = Vec::new();
                        for be in &mut backends {
                            let mut c = c0.clone();
                            be.matmul(&mm, &a, &b, &mut c);
                            // Host vectors taken as they are (not on a cache line) give the
                            // same bits as the backend's own buffers.
                            let host = |x: &CpuBuf| CpuBuf::from_vec(x.to_vec());
                            let mut ch = host(&c0);
                            be.matmul(&mm, &host(&a), &host(&b), &mut ch);
                            assert!(ch == c, "{mm:?}: host vectors give other bits");
                            for (i, (x, y)) in c.iter().zip(&want).enumerate() {
                                assert!(
                                    (x - y).abs() <= 1e-4 * (1.0 + y.abs()) * (k as f32).sqrt(),
                                    "{:?} {} threads, {mm:?} at {i}: {x} vs {y}",
                                    be.simd(),
                                    be.threads()
                                );
                            }
                            got.push(c);
                        }
                        for pair in got.chunks(2) {
                            assert!(pair[0] == pair[1], "{mm:?}: 1 and 2 threads differ");
                        }
                    }
                }
            }
        }
    }
}

/// Each group of a stacked product has the bits of the same product run alone, at every SIMD
/// level, layout and thread count: the cut between the two parts falls inside a group of an odd
/// stack (for 3 groups of 18 columns, after column 9 of the second), and no element's sum may
/// depend on where the cut puts it. This is what lets a stacked agent train as its lone run.
#[test]
fn stacked_products_give_each_group_its_lone_bits() {
    let mut seed = 500;
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for threads in [1, 2] {
            let mut be = Cpu::with_threads(threads).with_simd(simd);
            for &(m, n, k) in &[
                (8, 18, 256),
                (8, 256, 18),
                (32, 18, 32),
                (5, 19, 7),
                (9, 13, 40),
                (40, 21, 36),
                (70, 40, 50),
            ] {
                for a_t in [false, true] {
                    for b_t in [false, true] {
                        let batch = 3;
                        seed += 1;
                        let mm = MatMul {
                            a_t,
                            b_t,
                            ..MatMul::new(batch, m, n, k)
                        };
                        let a = rand_vec(batch * m * k, seed);
                        let b = rand_vec(batch * k * n, seed + 1000);
                        let mut c = be.zeros(batch * m * n);
                        be.matmul(&mm, &a, &b, &mut c);
                        let one = MatMul { batch: 1, ..mm };
                        for g in 0..batch {
                            let part = |x: &CpuBuf, len: usize| {
                                CpuBuf::from_slice(&x[g * len..(g + 1) * len])
                            };
                            let mut alone = be.zeros(m * n);
                            be.matmul(&one, &part(&a, m * k), &part(&b, k * n), &mut alone);
                            assert!(
                                alone[..] == c[g * m * n..(g + 1) * m * n],
                                "{simd:?}, {threads} threads, {mm:?}: group {g} differs alone"
                            );
                        }
                    }
                }
            }
        }
    }
}

/// On the AVX2 and AVX-512 kernels, every element of a thin `op(A)·B` product is one chain of
/// f32 FMAs over k in order from zero (a forward product's two halves of k each so, then added,
/// where it has under 64 rows and k of at least 32), then `+ C` when accumulating: whichever
/// tile computes it. The shapes put elements in the 4 × 16 tiles (AVX-512's 8 × 48 and masked
/// ones), the narrower tiles of the last rows, the row-lane tiles of the last columns (which
/// AVX-512 takes from AVX2: eight rows a vector; four vectors a tile for a weight gradient's Aᵀ
/// and a forward product's single column, two for its few, from 32 and 16 rows) and the scalar
/// corner, on one and two threads. A lane tile that summed in another order would still pass the
/// f64 test above, and would change what a stacked agent or a different batch trains.
#[test]
fn thin_products_sum_every_element_as_one_fma_chain() {
    let mut seed = 900;
    on_levels(&[Simd::Avx2, Simd::Avx512], |be| {
        for &(m, n, k, a_t) in &[
            (8, 1, 256, false),
            (8, 3, 256, false),
            // 4 × 24 tiles (the assembly one and its 1–3-row tails) beside 4 × 16 strips:
            // 64 columns are two 24-wide strips and one 16-wide, 112 four and one.
            (8, 256, 256, false),
            (8, 64, 20, false),
            // A batch-8 critic stack's first layer (12 inputs): under 32 of k, summed whole and
            // split by rows.
            (8, 256, 12, false),
            (7, 112, 9, false),
            (3, 50, 5, false),
            (8, 19, 7, false),
            // Row-lane tiles of 4 and 3 columns side by side.
            (8, 7, 30, false),
            (13, 21, 20, false),
            // From 64 rows on, forward products are summed whole and split by rows (a batch-256
            // critic's 1-wide output, an actor's 3-wide one, through the row-lane tiles).
            (256, 1, 256, false),
            (256, 3, 256, false),
            // Row-lane tiles of four, two and one row vectors (40 = 32 + 8, 56 = 32 + 16 + 8
            // rows; 48 rows of 2 columns = 2 × 16 + 16), over a k with a tail past its 8 × 8
            // transposes.
            (40, 1, 43, false),
            (56, 1, 43, false),
            (48, 2, 43, false),
            (16, 3, 256, false),
            (72, 3, 20, false),
            (100, 5, 9, false),
            (9, 256, 8, true),
            (6, 48, 3, true),
            (256, 1, 8, true),
            (40, 3, 8, true),
            (13, 21, 20, true),
        ] {
            for accumulate in [false, true] {
                seed += 1;
                let mm = MatMul {
                    a_t,
                    accumulate,
                    ..MatMul::new(2, m, n, k)
                };
                // Forward products with few rows (under 64) over a k of 32 or more are summed in
                // two halves of k (`matmul`'s notes on thin forward products).
                let halves = if a_t || m >= 64 || k < 32 {
                    vec![(0, k)]
                } else {
                    vec![(0, k / 2), (k / 2, k)]
                };
                assert_fma_chains(be, &mm, seed, &halves);
            }
        }
    });
}

/// A critic stack's first layer at batch 8 and 48 (3 groups sharing one input, k under 32), which
/// the AVX2 and AVX-512 paths split by each group's columns, the middle group's among them: every
/// element is one FMA chain over the whole of k, on one and two threads, with and without
/// accumulating.
#[test]
fn first_layers_of_a_stack_sum_every_element_as_one_fma_chain() {
    let mut seed = 1900;
    on_levels(&[Simd::Avx2, Simd::Avx512], |be| {
        for &(groups, m, n, k) in &[
            (3, 8, 256, 12),
            (3, 48, 256, 12),
            (3, 8, 37, 9),
            (1, 8, 256, 9),
        ] {
            for accumulate in [false, true] {
                seed += 1;
                let mm = MatMul {
                    a_div: groups,
                    accumulate,
                    ..MatMul::new(groups, m, n, k)
                };
                assert_fma_chains(be, &mm, seed, &[(0, k)]);
            }
        }
    });
}

/// On the AVX2 kernels, every element of a thin input gradient (`A·Bᵀ`, the dot-product kernel)
/// is summed as eight lanes over k's whole chunks of 8 (lane l an f32 FMA chain over elements
/// l, l + 8, ... in order), those lanes added as `((l0 + l4) + (l2 + l6)) + ((l1 + l5) + (l3 +
/// l7))`, then the k tail's chain, then `+ C` when accumulating, whichever tile it falls in. The
/// shapes reach the 4 × 3 tiles (the assembly one), the 4 × 2 and 4 × 1 tiles of the last
/// columns, the last rows, and k with and without a tail, in stacks of 2 and 3 whose split
/// between the cores cuts a group at a column that is not a multiple of 3; and k under 8 (the
/// output layers' input gradients, k = 1 and 3), which the broadcast kernel takes (on a
/// transposed B where k > 1) and must sum as the same chain.
#[test]
fn input_gradients_sum_every_element_as_lanes_then_tail() {
    let mut seed = 2900;
    on_levels(&[Simd::Avx2], |be| {
        for &(groups, m, n, k) in &[
            (3, 8, 256, 256),
            (2, 8, 14, 20),
            (3, 7, 13, 33),
            (2, 5, 3, 8),
            (3, 9, 12, 7),
            (3, 8, 256, 1),
            (1, 8, 256, 3),
            (2, 5, 19, 1),
            (3, 6, 27, 5),
        ] {
            for accumulate in [false, true] {
                seed += 1;
                let mm = MatMul {
                    b_t: true,
                    accumulate,
                    ..MatMul::new(groups, m, n, k)
                };
                let a = rand_vec(groups * m * k, seed);
                let b = rand_vec(groups * k * n, seed + 1000);
                let c0 = rand_vec(groups * m * n, seed + 2000);
                let mut c = CpuBuf::from_slice(&c0);
                be.matmul(&mm, &a, &b, &mut c);
                let k8 = k / 8 * 8;
                for g in 0..groups {
                    for i in 0..m {
                        for j in 0..n {
                            let prod = |kk| operands(&mm, (&a, &b), g, i, j, kk);
                            let l: Vec<f32> = (0..8)
                                .map(|lane| {
                                    (lane..k8).step_by(8).fold(0f32, |s, kk| {
                                        let (av, bv) = prod(kk);
                                        av.mul_add(bv, s)
                                    })
                                })
                                .collect();
                            let lanes =
                                ((l[0] + l[4]) + (l[2] + l[6])) + ((l[1] + l[5]) + (l[3] + l[7]));
                            let tail = (k8..k).fold(0f32, |s, kk| {
                                let (av, bv) = prod(kk);
                                av.mul_add(bv, s)
                            });
                            let at = g * m * n + i * n + j;
                            let want = if accumulate {
                                c0[at] + (lanes + tail)
                            } else {
                                lanes + tail
                            };
                            assert!(
                                c[at].to_bits() == want.to_bits(),
                                "{} threads, {mm:?}: element ({g}, {i}, {j}) is {} where the \
                                 lanes and the tail give {want}",
                                be.threads(),
                                c[at]
                            );
                        }
                    }
                }
            }
        }
    });
}

/// The bias gradient sums each column over the rows in order from zero, bit for bit, however
/// the biases are cut between the cores (here inside a group, past the two-thread threshold)
/// and at every SIMD level.
#[test]
fn bias_gradients_sum_each_column_in_order_on_any_split() {
    for (g, r, c) in [(3, 300, 37), (2, 256, 256), (1, 5, 3), (4, 0, 8)] {
        let dy = rand_vec(g * r * c, 77);
        for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
            for threads in [1, 2] {
                let mut be = Cpu::with_threads(threads).with_simd(simd);
                let mut db = CpuBuf::from_slice(&vec![7.0; g * c]);
                be.bias_grad(&dy, &mut db, g, r, c);
                for gg in 0..g {
                    for cc in 0..c {
                        let want = (0..r).fold(0f32, |s, rr| s + dy[(gg * r + rr) * c + cc]);
                        assert_eq!(
                            db[gg * c + cc].to_bits(),
                            want.to_bits(),
                            "[{g}, {r}, {c}] bias {gg}·{cc}, {simd:?}, {threads} threads"
                        );
                    }
                }
            }
        }
    }
}

/// Runs `f` at each of `levels` this CPU has (the others are skipped), on one and two threads.
fn on_levels(levels: &[Simd], mut f: impl FnMut(&mut Cpu)) {
    for &simd in levels.iter().filter(|&&l| l.capped() == l) {
        for threads in [1, 2] {
            f(&mut Cpu::with_threads(threads).with_simd(simd));
        }
    }
}

/// Runs `mm` on random inputs from `seed` and checks every element of C against the chain of f32
/// FMAs over each of `halves` of k in order from zero: C's old value (when accumulating) joins
/// the first half's sum, the others are added after.
fn assert_fma_chains(be: &mut Cpu, mm: &MatMul, seed: u32, halves: &[(usize, usize)]) {
    let (groups, m, n, k) = (mm.batch, mm.m, mm.n, mm.k);
    let a = rand_vec(groups * m * k, seed);
    let b = rand_vec(groups * k * n, seed + 1000);
    let c0 = rand_vec(groups * m * n, seed + 2000);
    let mut c = CpuBuf::from_slice(&c0);
    be.matmul(mm, &a, &b, &mut c);
    for g in 0..groups {
        for i in 0..m {
            for j in 0..n {
                let at = g * m * n + i * n + j;
                let mut want = None;
                for &(k0, k1) in halves {
                    let s = (k0..k1).fold(0f32, |s, kk| {
                        let (av, bv) = operands(mm, (&a, &b), g, i, j, kk);
                        av.mul_add(bv, s)
                    });
                    want = Some(match want {
                        None if mm.accumulate => c0[at] + s,
                        None => s,
                        Some(w) => w + s,
                    });
                }
                let want = want.unwrap_or(0.0);
                assert!(
                    c[at].to_bits() == want.to_bits(),
                    "{} threads, {mm:?}: element ({g}, {i}, {j}) is {} where the FMA chain \
                     gives {want}",
                    be.threads(),
                    c[at]
                );
            }
        }
    }
}

/// On the AVX2 kernels, every element of a product large in every dimension (the packed strips
/// of batch 256) is one chain of f32 FMAs over k in order from zero, then `+ C` when
/// accumulating, as the thin kernels sum it, so a stacked agent whose split falls elsewhere
/// trains as its lone run. The shapes reach the 6 × 16 tiles and their last 1–5 rows, a
/// transposed A packed in tiles of 6 (with a last partial tile), a plain B packed whole and a
/// transposed one strip by strip (with a k tail past the 8 × 8 transposes), masked last columns
/// (8 to 15, and fewer over rows that are not whole 8-row blocks) and the row-lane tiles of a
/// few last columns, in stacks of 3 whose split cuts a group, and products past the packing
/// space's limit, on one and two threads.
#[test]
fn large_products_sum_every_element_as_one_fma_chain() {
    let mut seed = 1900;
    on_levels(&[Simd::Avx2], |be| {
        // (m, n, k, a_t, b_t): forward products have m ≥ 64, so their rows are split, not k.
        for &(m, n, k, a_t, b_t) in &[
            (70, 40, 50, false, false),
            (80, 21, 37, false, false),
            (96, 20, 40, false, false),
            (128, 48, 256, false, false),
            (40, 19, 33, true, false),
            (45, 24, 36, true, false),
            (64, 33, 130, true, false),
            (50, 40, 35, false, true),
            (64, 13, 48, false, true),
            (33, 5, 40, false, true),
            (72, 6, 34, false, true),
            (48, 64, 65, false, true),
        ] {
            assert_stack_chains(be, (m, n, k, a_t, b_t), &mut seed);
        }
        // Past the packing limit (2²⁰ elements): a plain B packed strip by strip, and a
        // transposed A in blocks of 504 rows.
        for &(m, n, k, a_t) in &[(70, 520, 2050, false), (1200, 20, 2000, true)] {
            seed += 1;
            let mm = MatMul {
                a_t,
                ..MatMul::new(1, m, n, k)
            };
            assert_fma_chains(be, &mm, seed, &[(0, k)]);
        }
    });
}

/// Big products over a large batch go in chunks that a core done with its own half takes from
/// the other's: whichever core computes a chunk, and wherever a chunk's rows (or an input
/// gradient's columns) cross from one member of the stack to the next, every element is still
/// one chain of FMAs over k, computed once (an element computed twice, or skipped, would show in
/// the accumulating runs), on one thread and two.
#[test]
fn stolen_chunks_sum_every_element_as_one_fma_chain() {
    let mut seed = 2300;
    on_levels(&[Simd::Avx2, Simd::Avx512], |be| {
        // (m, n, k, a_t, b_t), three members each, each past 16 MFLOP with a batch of 64 rows
        // or more (k for a weight gradient), and sizes that 32-row chunks do not divide.
        for &(m, n, k, a_t, b_t) in &[
            (100, 260, 110, false, false),
            (130, 80, 300, true, false),
            (96, 150, 200, false, true),
        ] {
            assert!(
                6 * (m * n * k) as u64 >= visor_core::tensor::cpu::STEAL_FLOPS,
                "{m}×{n}×{k} is too small to be stolen"
            );
            assert_stack_chains(be, (m, n, k, a_t, b_t), &mut seed);
        }
    });
}

/// A stack of three `(m, n, k, a_t, b_t)` products, overwriting and accumulating, each element
/// checked against one FMA chain over the whole of k.
fn assert_stack_chains(be: &mut Cpu, (m, n, k, a_t, b_t): Shape, seed: &mut u32) {
    for accumulate in [false, true] {
        *seed += 1;
        let mm = MatMul {
            a_t,
            b_t,
            accumulate,
            ..MatMul::new(3, m, n, k)
        };
        assert_fma_chains(be, &mm, *seed, &[(0, k)]);
    }
}

/// `(m, n, k, a_t, b_t)` of a product.
type Shape = (usize, usize, usize, bool, bool);

/// The backend's own buffers, a network's weights among them, start on a cache line, so a
/// 16-lane load of a weight row touches one line, not two.
#[test]
fn cpu_buffers_start_on_a_cache_line() {
    let mut be = Cpu::new();
    let aligned = |b: &CpuBuf| (b.as_ptr() as usize).is_multiple_of(64);
    for len in [1, 17, 4096, 65_536 + 5] {
        assert!(aligned(&be.zeros(len)) && aligned(&be.upload(&vec![1.0; len])));
    }
    let mlp = StackedMlp::new(
        &mut be,
        8,
        &[12, 256, 256, 1],
        Act::Identity,
        &[(1, 0); 3],
        true,
    );
    for l in &mlp.layers {
        assert!(aligned(&l.w) && aligned(&l.b));
    }
    assert!(mlp.h.iter().chain(&mlp.d).all(aligned) && aligned(&mlp.dx));
}

#[test]
fn elementwise_and_reductions() {
    let mut be = Cpu::new();
    let (g, r, c) = (3, 4, 5);
    let x0 = rand_vec(g * r * c, 7);
    let bias = rand_vec(g * c, 8);
    for act in [Act::Identity, Act::Relu, Act::Tanh] {
        let mut x = x0.clone();
        be.bias_act(&mut x, &bias, g, r, c, act);
        for i in 0..x.len() {
            let z = x0[i] + bias[(i / (r * c)) * c + i % c];
            let want = match act {
                Act::Identity => z,
                Act::Relu => z.max(0.0),
                Act::Tanh => z.tanh(),
            };
            assert!((x[i] - want).abs() < 1e-6);
        }
    }
    let mut db = CpuBuf::zeros(g * c);
    be.bias_grad(&x0, &mut db, g, r, c);
    for gg in 0..g {
        for cc in 0..c {
            let want: f32 = (0..r).map(|rr| x0[gg * r * c + rr * c + cc]).sum();
            assert!((db[gg * c + cc] - want).abs() < 1e-5);
        }
    }
    // Stack reductions over groups of 3 of a [6, 4] buffer.
    let s = rand_vec(24, 9);
    for op in [StackReduce::Mean, StackReduce::Min, StackReduce::Sum] {
        let mut out = CpuBuf::zeros(8);
        be.reduce_stack(&s, 3, 4, op, &mut out);
        for k in 0..2 {
            for i in 0..4 {
                let vals: Vec<f32> = (0..3).map(|j| s[(k * 3 + j) * 4 + i]).collect();
                let want = match op {
                    StackReduce::Mean => vals.iter().sum::<f32>() / 3.0,
                    StackReduce::Min => vals.iter().cloned().fold(f32::INFINITY, f32::min),
                    StackReduce::Sum => vals.iter().sum(),
                };
                assert!((out[k * 4 + i] - want).abs() < 1e-6, "{op:?}");
            }
        }
    }
    // Squared-error gradient against a target shared by 2 stacked predictions.
    let x = rand_vec(12, 10);
    let y = rand_vec(6, 11);
    let (mut out, mut loss) = (CpuBuf::zeros(12), CpuBuf::zeros(1));
    be.sq_err_grad(&x, &y, 2, 6, 0.5, &mut out, &mut loss);
    let mut want_loss = 0.0;
    for gg in 0..2 {
        for i in 0..6 {
            let d = x[gg * 6 + i] - y[i];
            want_loss += d * d;
            assert!((out[gg * 6 + i] - 0.5 * d).abs() < 1e-6);
        }
    }
    assert!((loss[0] - want_loss).abs() < 1e-5);
    // Gather and column copies.
    let src = rand_vec(10 * 3, 12);
    let idx = vec![4u32, 0, 9, 4];
    let mut dst = CpuBuf::zeros(12);
    be.gather_rows(&src, 3, &idx, &mut dst);
    for (i, &r) in idx.iter().enumerate() {
        assert_eq!(
            &dst[i * 3..i * 3 + 3],
            &src[r as usize * 3..r as usize * 3 + 3]
        );
    }
    let mut wide = CpuBuf::zeros(4 * 5);
    be.copy_cols(&dst, 3, 1, &mut wide, 5, 2, 2, 4);
    for r in 0..4 {
        assert_eq!(&wide[r * 5 + 2..r * 5 + 4], &dst[r * 3 + 1..r * 3 + 3]);
        assert_eq!(wide[r * 5], 0.0);
    }
    let mut q = CpuBuf::from_slice(&[2.0, 3.0]);
    be.td_target(
        &mut q,
        &CpuBuf::from_slice(&[1.0, 1.0]),
        &CpuBuf::from_slice(&[0.0, 1.0]),
        0.5,
    );
    assert_eq!(*q, [2.0, 1.0]);
    let mut ma = CpuBuf::zeros(2);
    be.mean_abs(&CpuBuf::from_slice(&[-1.0, 3.0, 2.0, -2.0]), 2, &mut ma);
    assert_eq!(*ma, [2.0, 2.0]);
}

#[test]
fn random_fills_are_seeded_and_distributed() {
    let mut be = Cpu::new();
    let mut a = CpuBuf::zeros(20000);
    let mut b = CpuBuf::zeros(20000);
    be.fill_normal(&mut a, &[5], 7 << 32, 2.0);
    be.fill_normal(&mut b, &[5], 7 << 32, 2.0);
    assert_eq!(a, b);
    let mean = a.iter().sum::<f32>() / a.len() as f32;
    let sd = (a.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / a.len() as f32).sqrt();
    assert!(
        mean.abs() < 0.05 && (sd - 2.0).abs() < 0.05,
        "mean {mean} sd {sd}"
    );
    be.fill_normal(&mut b, &[6], 7 << 32, 2.0);
    assert_ne!(a, b);
    let mut idx = vec![0u32; 10000];
    be.fill_indices(&mut idx, &[1], 0, 7);
    let mut counts = [0; 7];
    idx.iter().for_each(|&i| counts[i as usize] += 1);
    assert!(
        counts.iter().all(|&c| (1200..1700).contains(&c)),
        "{counts:?}"
    );
    be.fill_uniform(&mut a, &[3], 0, -1.0, 1.0);
    assert!(a.iter().all(|&v| (-1.0..1.0).contains(&v)));
}

/// Adam against the update computed by hand with torch.optim.Adam's formulas (in f64).
#[test]
fn adam_matches_torch_semantics() {
    let mut be = Cpu::new();
    let mut p = CpuBuf::from_slice(&[0.5, -1.0, 2.0]);
    let (mut m, mut v) = (CpuBuf::zeros(3), CpuBuf::zeros(3));
    let grads = [[0.1f32, -0.2, 0.0], [0.3, 0.1, -0.5], [-0.2, 0.05, 0.4]];
    let (lr, b1, b2, eps) = (1e-2f64, 0.9f64, 0.999f64, 1e-8f64);
    let mut pr = [0.5f64, -1.0, 2.0];
    let (mut mr, mut vr) = ([0f64; 3], [0f64; 3]);
    for (t, g) in grads.iter().enumerate() {
        let st = AdamStep {
            lr: lr as f32,
            beta1: b1 as f32,
            beta2: b2 as f32,
            eps: eps as f32,
            t: t as u32 + 1,
        };
        be.adam(&mut p, &CpuBuf::from_slice(g), &mut m, &mut v, &st);
        let tt = (t + 1) as i32;
        for i in 0..3 {
            let gi = g[i] as f64;
            mr[i] = b1 * mr[i] + (1.0 - b1) * gi;
            vr[i] = b2 * vr[i] + (1.0 - b2) * gi * gi;
            let denom = vr[i].sqrt() / (1.0 - b2.powi(tt)).sqrt() + eps;
            pr[i] -= lr / (1.0 - b1.powi(tt)) * mr[i] / denom;
        }
    }
    for i in 0..3 {
        assert!(
            (p[i] as f64 - pr[i]).abs() < 1e-6,
            "{i}: {} vs {}",
            p[i],
            pr[i]
        );
    }
    // First step moves every parameter with a non-zero gradient by exactly lr.
    assert!((p[2] as f64 - pr[2]).abs() < 1e-6);
}

/// The SIMD Adam paths (the division, and with AVX-512 the square root, from refined hardware
/// estimates; AVX2's moments in `lerp` form) against torch's formulas in f64, on arrays long
/// enough for whole vectors plus a tail, with zero gradients (v = 0, where v·rsqrt(v) must give
/// 0, not NaN) and gradients of every scale.
#[test]
fn simd_adam_matches_torch_semantics() {
    let n = 16 * 70 + 7;
    let grads: Vec<Vec<f32>> = (0..4)
        .map(|t| {
            rand_vec(n, 40 + t)
                .iter()
                .enumerate()
                .map(|(i, g)| match i % 5 {
                    0 => 0.0,
                    1 => g * 1e-6,
                    2 => g * 1e3,
                    _ => *g,
                })
                .collect()
        })
        .collect();
    let (lr, b1, b2, eps) = (3e-4f64, 0.9f64, 0.999f64, 1e-8f64);
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for threads in [1, 2] {
            let mut be = Cpu::with_threads(threads).with_simd(simd);
            let p0 = rand_vec(n, 39);
            let mut p = p0.clone();
            let (mut m, mut v) = (CpuBuf::zeros(n), CpuBuf::zeros(n));
            let mut pr: Vec<f64> = p0.iter().map(|&x| x as f64).collect();
            let (mut mr, mut vr) = (vec![0f64; n], vec![0f64; n]);
            for (t, g) in grads.iter().enumerate() {
                let st = AdamStep {
                    lr: lr as f32,
                    beta1: b1 as f32,
                    beta2: b2 as f32,
                    eps: eps as f32,
                    t: t as u32 + 1,
                };
                be.adam(&mut p, &CpuBuf::from_slice(g), &mut m, &mut v, &st);
                let tt = (t + 1) as i32;
                for i in 0..n {
                    let gi = g[i] as f64;
                    mr[i] = b1 * mr[i] + (1.0 - b1) * gi;
                    vr[i] = b2 * vr[i] + (1.0 - b2) * gi * gi;
                    let denom = vr[i].sqrt() / (1.0 - b2.powi(tt)).sqrt() + eps;
                    pr[i] -= lr / (1.0 - b1.powi(tt)) * mr[i] / denom;
                }
            }
            for i in 0..n {
                let moved = (pr[i] - p0[i] as f64).abs();
                assert!(
                    (p[i] as f64 - pr[i]).abs() <= 2e-7 * pr[i].abs() + 1e-4 * moved + 1e-12,
                    "{simd:?} {threads} threads, {i}: {} vs {}",
                    p[i],
                    pr[i]
                );
            }
        }
    }
}

/// The CPU's input gradient through the activation below (`matmul_act_backward`, applied by
/// each core to the columns it wrote) leaves the same bits as `matmul` then `act_backward`, on
/// every kernel level and thread count: thin (batch 8, the dot-product kernel) and tall (the
/// transposed copy) products, odd and even stacks.
#[test]
fn fused_act_backward_gives_the_same_bits() {
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for threads in [1, 2] {
            let mut be = Cpu::with_threads(threads).with_simd(simd);
            for (groups, m, n, k, act, accumulate) in [
                (3, 8, 256, 256, Act::Relu, false),
                (2, 8, 36, 256, Act::Tanh, false),
                (3, 96, 64, 48, Act::Relu, false),
                // Outer products (k = 1, a critic's 1-wide output layer), which the AVX2 and
                // AVX-512 paths take through the ReLU in one pass: a stack of 3 whose split cuts
                // a group, a column count with a tail of 5, and adding into C.
                (3, 8, 256, 1, Act::Relu, false),
                (2, 13, 37, 1, Act::Relu, false),
                (3, 8, 256, 1, Act::Relu, true),
                (3, 8, 256, 1, Act::Tanh, false),
            ] {
                let mm = MatMul {
                    b_t: true,
                    accumulate,
                    ..MatMul::new(groups, m, n, k)
                };
                let a = rand_vec(groups * m * k, 61);
                let b = rand_vec(groups * n * k, 62);
                // y ≤ 0 (the ReLU's dead units, +0.0 and −0.0 among them) on about half of C.
                let mut y = rand_vec(groups * m * n, 63);
                y.iter_mut().step_by(7).for_each(|v| *v = 0.0);
                y.iter_mut().skip(3).step_by(11).for_each(|v| *v = -0.0);
                let c0 = rand_vec(groups * m * n, 64);
                let mut fused = c0.clone();
                be.matmul_act_backward(&mm, (&a, &b, &mut fused), &y, act);
                let mut apart = c0.clone();
                be.matmul(&mm, &a, &b, &mut apart);
                be.act_backward(&mut apart, &y, act);
                let same = fused
                    .iter()
                    .zip(&apart)
                    .all(|(x, z)| x.to_bits() == z.to_bits());
                assert!(same, "{simd:?}, {threads} threads, {mm:?}");
            }
        }
    }
}

/// `bias_adam` (one pass, split by biases from 2,048 elements of dY) leaves the bits of
/// `bias_grad`, `adam` and `soft_update` in turn, on every kernel level and thread count: a
/// batch-8 critic stack's hidden and output biases, an actor's, and a batch-256 layer's.
#[test]
fn fused_bias_adam_gives_the_same_bits() {
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for threads in [1, 2] {
            let mut be = Cpu::with_threads(threads).with_simd(simd);
            for (g, r, c) in [
                (3, 8, 256),
                (3, 8, 1),
                (1, 8, 3),
                (1, 8, 256),
                (3, 256, 256),
                (2, 5, 37),
            ] {
                let n = g * c;
                let dy = rand_vec(n * r, 71);
                let p0 = rand_vec(n, 72);
                let t0 = rand_vec(n, 73);
                let (mut fp, mut fm, mut fv, mut ft) =
                    (p0.clone(), CpuBuf::zeros(n), CpuBuf::zeros(n), t0.clone());
                let (mut pp, mut pm, mut pv, mut pt) =
                    (p0.clone(), CpuBuf::zeros(n), CpuBuf::zeros(n), t0.clone());
                let (mut fg, mut pg) = (CpuBuf::zeros(n), CpuBuf::zeros(n));
                for t in 1..=3 {
                    let st = step_at(t);
                    let soft = t % 2 == 1;
                    be.bias_adam(
                        (&dy, &mut fg),
                        (g, r, c),
                        (&mut fp, &mut fm, &mut fv),
                        &st,
                        soft.then_some((&mut ft, 0.005)),
                    );
                    be.bias_grad(&dy, &mut pg, g, r, c);
                    be.adam(&mut pp, &pg, &mut pm, &mut pv, &st);
                    if soft {
                        be.soft_update(&pp, &mut pt, 0.005);
                    }
                }
                let what = format!("{simd:?}, {threads} threads, [{g}, {r}, {c}]");
                assert!(fg == pg, "{what}: gradients differ");
                assert!(fp == pp && ft == pt, "{what}: biases or targets differ");
                assert!(fm == pm && fv == pv, "{what}: moments differ");
            }
        }
    }
}

/// The paper's critic step size with torch's default betas and eps, at step `t`.
fn step_at(t: u32) -> AdamStep {
    AdamStep {
        lr: 3e-4,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        t,
    }
}

/// An element's SIMD Adam update does not depend on where it sits: the flat pass takes several
/// vectors per call (interleaved) and a lone vector or a padded tail otherwise, and a stack's
/// small last layers train as lone runs only if all of these give the same bits.
#[test]
fn simd_adam_bits_do_not_depend_on_position() {
    let n = 16 * 9 + 5;
    let st = step_at(3);
    for simd in [Simd::Avx2, Simd::Avx512] {
        let mut be = Cpu::new().with_simd(simd);
        let g = rand_vec(n, 51);
        let (p0, m0) = (rand_vec(n, 52), rand_vec(n, 53));
        let v0 = CpuBuf::from_vec(rand_vec(n, 54).iter().map(|x| x * x).collect());
        let (mut p, mut m, mut v) = (p0.clone(), m0.clone(), v0.clone());
        be.adam(&mut p, &g, &mut m, &mut v, &st);
        // The same elements a piece at a time: whole vectors, then shorter tails.
        for (lo, hi) in [(0, 16), (16, 48), (48, 112), (112, 140), (140, n)] {
            let (mut pp, mut mp, mut vp) = (
                CpuBuf::from_slice(&p0[lo..hi]),
                CpuBuf::from_slice(&m0[lo..hi]),
                CpuBuf::from_slice(&v0[lo..hi]),
            );
            let gp = CpuBuf::from_slice(&g[lo..hi]);
            be.adam(&mut pp, &gp, &mut mp, &mut vp, &st);
            for (got, want) in [(&pp, &p), (&mp, &m), (&vp, &v)] {
                let same = got
                    .iter()
                    .zip(&want[lo..hi])
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(
                    same,
                    "{simd:?}: elements {lo}..{hi} alone differ from the whole pass"
                );
            }
        }
    }
}

/// The MLP's hand-written backward (weights and inputs) against central finite differences of
/// `L = Σ c ⊙ out` in f64-accumulated f32.
#[test]
fn mlp_backward_matches_finite_differences() {
    for out_act in [Act::Identity, Act::Tanh] {
        let mut be = Cpu::new();
        let (rows, sizes) = (5, [4usize, 7, 6, 3]);
        let streams = [(1u64, 0u64), (2, 0)];
        let mut net = StackedMlp::new(&mut be, rows, &sizes, out_act, &streams, true);
        let x = rand_vec(2 * rows * 4, 21);
        let c = rand_vec(2 * rows * 3, 22);
        let loss = |net: &mut StackedMlp<Cpu>, be: &mut Cpu| -> f64 {
            let out = net.forward(be, &x, 1).clone();
            out.iter().zip(&c).map(|(o, c)| *o as f64 * *c as f64).sum()
        };
        loss(&mut net, &mut be);
        net.grad_out().copy_from_slice(&c);
        net.backward(&mut be, &x, true, true);
        let h = 1e-3f32;
        for l in 0..3 {
            let gw = net.layers[l].grads.as_ref().unwrap().gw.clone();
            let gb = net.layers[l].grads.as_ref().unwrap().gb.clone();
            for i in (0..gw.len()).step_by(7) {
                let orig = net.layers[l].w[i];
                net.layers[l].w[i] = orig + h;
                let lp = loss(&mut net, &mut be);
                net.layers[l].w[i] = orig - h;
                let lm = loss(&mut net, &mut be);
                net.layers[l].w[i] = orig;
                let fd = (lp - lm) / (2.0 * h as f64);
                assert!(
                    (fd - gw[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                    "{out_act:?} layer {l} w[{i}]: fd {fd} vs {}",
                    gw[i]
                );
            }
            for i in 0..gb.len() {
                let orig = net.layers[l].b[i];
                net.layers[l].b[i] = orig + h;
                let lp = loss(&mut net, &mut be);
                net.layers[l].b[i] = orig - h;
                let lm = loss(&mut net, &mut be);
                net.layers[l].b[i] = orig;
                let fd = (lp - lm) / (2.0 * h as f64);
                assert!(
                    (fd - gb[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                    "layer {l} b[{i}]"
                );
            }
        }
        let dx = net.dx.clone();
        let mut xp = x.clone();
        for i in 0..x.len() {
            let orig = xp[i];
            xp[i] = orig + h;
            let out = net.forward(&mut be, &xp, 1).clone();
            let lp: f64 = out.iter().zip(&c).map(|(o, c)| *o as f64 * *c as f64).sum();
            xp[i] = orig - h;
            let out = net.forward(&mut be, &xp, 1).clone();
            let lm: f64 = out.iter().zip(&c).map(|(o, c)| *o as f64 * *c as f64).sum();
            xp[i] = orig;
            let fd = (lp - lm) / (2.0 * h as f64);
            assert!(
                (fd - dx[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
                "dx[{i}]: fd {fd} vs {}",
                dx[i]
            );
        }
    }
}

/// `backward_adam` (the weight gradient fed straight into Adam and the soft update: fused in the
/// product's tile on AVX-512, a block at a time on AVX2 at thin batches) leaves the same bits in
/// every weight, moment and target weight as `backward`, `adam` and `soft_update_from`, on every
/// kernel level and thread count, for layers the fused kernel takes (widths of 16 lanes) and
/// those it does not (the 1- and 6-wide output layers), with the input shared by the stack
/// (`x_div`) as the critics share it, and for a layer wider than an AVX2 block (2,100 columns,
/// cut into runs of one row) above one of 2,100 rows (many blocks of whole rows).
#[test]
fn fused_backward_adam_gives_the_same_bits() {
    let st = step_at(3);
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for threads in [1, 2] {
            for (rows, sizes, x_div) in [
                (8usize, vec![12usize, 256, 256, 1], 3usize),
                (8, vec![9, 256, 256, 6], 1),
                (37, vec![20, 48, 32, 6], 2),
                // 9-row layers over 6 members: the split cuts a member after 3 rows, so the AVX2
                // kernel has rows left over from its 4-row tiles.
                (8, vec![9, 32, 16, 6], 1),
                (8, vec![5, 2100, 24, 3], 1),
                // A 64-row batch whose 256-wide products go in stolen chunks.
                (64, vec![12, 256, 256, 1], 3),
            ] {
                let mut be = Cpu::with_threads(threads).with_simd(simd);
                let streams: Vec<(u64, u64)> = (0..6).map(|g| (g as u64, 0)).collect();
                let mut fused = StackedMlp::new(&mut be, rows, &sizes, Act::Tanh, &streams, true);
                let mut plain = StackedMlp::new(&mut be, rows, &sizes, Act::Tanh, &streams, true);
                let target = |be: &mut Cpu| {
                    let streams: Vec<(u64, u64)> = (0..6).map(|g| (g as u64 + 9, 0)).collect();
                    StackedMlp::new(be, rows, &sizes, Act::Tanh, &streams, false)
                };
                let (mut fused_t, mut plain_t) = (target(&mut be), target(&mut be));
                let x = rand_vec(6 / x_div * rows * sizes[0], 31);
                let c = rand_vec(6 * rows * sizes[3], 32);
                for step in 0..3 {
                    let st = AdamStep {
                        t: st.t + step,
                        ..st
                    };
                    fused.forward(&mut be, &x, x_div);
                    fused.grad_out().copy_from_slice(&c);
                    // The soft update on every other step, as the policy delay has it.
                    let soft = step % 2 == 0;
                    fused.backward_adam(&mut be, &x, &st, soft.then_some((&mut fused_t, 0.005)));
                    plain.forward(&mut be, &x, x_div);
                    plain.grad_out().copy_from_slice(&c);
                    plain.backward(&mut be, &x, true, false);
                    plain.adam(&mut be, &st);
                    if soft {
                        plain_t.soft_update_from(&mut be, &plain, 0.005);
                    }
                }
                for (l, (f, p)) in fused_t.layers.iter().zip(&plain_t.layers).enumerate() {
                    assert!(
                        f.w == p.w && f.b == p.b,
                        "{simd:?}, {threads} threads, {sizes:?}, layer {l}: targets differ"
                    );
                }
                for (l, (f, p)) in fused.layers.iter().zip(&plain.layers).enumerate() {
                    let (fg, pg) = (f.grads.as_ref().unwrap(), p.grads.as_ref().unwrap());
                    let what = format!("{simd:?}, {threads} threads, {sizes:?}, layer {l}");
                    assert!(f.w == p.w && f.b == p.b, "{what}: weights differ");
                    assert!(fg.mw == pg.mw && fg.vw == pg.vw, "{what}: moments differ");
                    assert!(
                        fg.mb == pg.mb && fg.vb == pg.vb,
                        "{what}: bias moments differ"
                    );
                }
            }
        }
    }
}

/// `matmul_bias_act` (the bias and activation applied by the part that computed each block)
/// gives the bits of `matmul` then `bias_act` on every kernel level and thread count: thin
/// stacks of odd and even size (the middle group of an odd stack straddles the two parts), a
/// shared input, a tall product and a transposed one.
#[test]
fn fused_forward_gives_the_same_bits() {
    for simd in [Simd::Scalar, Simd::Avx2, Simd::Avx512] {
        for threads in [1, 2] {
            let mut be = Cpu::with_threads(threads).with_simd(simd);
            for (groups, m, n, k, a_t, a_div, act) in [
                (3usize, 8usize, 256usize, 256usize, false, 1usize, Act::Relu),
                (3, 8, 256, 12, false, 3, Act::Relu),
                (4, 8, 96, 64, false, 1, Act::Tanh),
                (1, 8, 256, 256, false, 1, Act::Relu),
                (2, 96, 64, 48, false, 1, Act::Tanh),
                (2, 64, 48, 40, true, 1, Act::Identity),
            ] {
                let mm = MatMul {
                    a_t,
                    a_div,
                    ..MatMul::new(groups, m, n, k)
                };
                let a = rand_vec(groups / a_div * m * k, 41);
                let b = rand_vec(groups * k * n, 42);
                let bias = rand_vec(groups * n, 43);
                let mut fused = CpuBuf::zeros(groups * m * n);
                be.matmul_bias_act(&mm, &a, &b, &mut fused, &bias, act);
                let mut plain = CpuBuf::zeros(groups * m * n);
                be.matmul(&mm, &a, &b, &mut plain);
                be.bias_act(&mut plain, &bias, groups, m, n, act);
                assert!(
                    fused == plain,
                    "{simd:?}, {threads} threads, {mm:?}, {act:?}: the fused forward differs"
                );
            }
        }
    }
}
