//! One conformance suite for every backend: each op against the reference CPU backend (one
//! thread, plain loops and `matrixmultiply`: no hand-written kernels) on fresh random inputs with
//! explicit tolerances, and whole training steps from identical weights and batches. The CPU
//! backend's fast paths (SIMD kernels, both cores) run it in core's tests; visor-gpu runs it on
//! wgpu.

use super::{Act, AdamStep, Backend, Cpu, CpuBuf, MatMul, Simd, StackReduce, rng};
use crate::algo::{Algo, TrainConfig, Trainer};
use crate::dataset::Transitions;

/// Fresh inputs in [−1, 1) from the shared generator (never zeros, never a constant), in a
/// buffer the CPU backend takes as it is.
pub fn rand_vec(len: usize, seed: u32) -> CpuBuf {
    let key = rng::pcg(seed ^ 0x51ed);
    let v: Vec<f32> = (0..len)
        .map(|i| rng::unit(rng::words(key, i as u32).0) * 2.0 - 1.0)
        .collect();
    CpuBuf::from_slice(&v)
}

fn close(what: &str, got: &[f32], want: &[f32], rel: f32, abs: f32) -> Result<(), String> {
    if got.len() != want.len() {
        return Err(format!("{what}: length {} vs {}", got.len(), want.len()));
    }
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        if !((g - w).abs() <= abs + rel * w.abs()) {
            return Err(format!(
                "{what}: element {i} is {g}, the CPU gives {w} (tolerance {abs} + {rel}·|x|)"
            ));
        }
    }
    Ok(())
}

/// What every backend is compared with.
pub fn reference() -> Cpu {
    Cpu::new().with_simd(Simd::Scalar)
}

/// Runs a unary-in-place op on both backends and compares.
fn both<B: Backend>(
    be: &mut B,
    what: &str,
    init: &[f32],
    rel: f32,
    abs: f32,
    f_b: impl Fn(&mut B, &mut B::Buf),
    f_c: impl Fn(&mut Cpu, &mut CpuBuf),
) -> Result<(), String> {
    let mut x = be.upload(init);
    f_b(be, &mut x);
    let got = be.read(&x);
    let mut cpu = reference();
    let mut y = CpuBuf::from_slice(init);
    f_c(&mut cpu, &mut y);
    close(what, &got, &y, rel, abs)
}

/// The Adam step the suite's optimiser checks take at step t.
fn adam_step(t: u32) -> AdamStep {
    AdamStep {
        lr: 1e-2,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        t,
    }
}

/// Every op of the trait against the CPU backend.
pub fn ops<B: Backend>(be: &mut B) -> Result<(), String> {
    let mut cpu = reference();
    let mut seed = 100;
    // Matmul in every layout, with sharing and accumulation, at sizes that cover tile edges.
    for &(m, n, k) in &[
        (8, 256, 12),
        (8, 3, 256),
        (17, 33, 9),
        (1, 1, 1),
        (64, 40, 8),
        // Whole 16 × 16 blocks and edges of the transposed copy of B (A·Bᵀ with 64+ rows).
        (64, 40, 36),
    ] {
        for (a_t, b_t) in [(false, false), (true, false), (false, true)] {
            for (batch, a_div, accumulate) in [(1, 1, false), (3, 3, true), (4, 2, false)] {
                seed += 3;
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
                let b = rand_vec(batch * k * n, seed + 1);
                let c0 = rand_vec(batch * m * n, seed + 2);
                let (ab, bb) = (be.upload(&a), be.upload(&b));
                let mut cb = be.upload(&c0);
                be.matmul(&mm, &ab, &bb, &mut cb);
                let mut cc = c0.clone();
                cpu.matmul(&mm, &a, &b, &mut cc);
                close(
                    &format!("matmul {mm:?}"),
                    &be.read(&cb),
                    &cc,
                    1e-4,
                    1e-4 * (k as f32).sqrt(),
                )?;
            }
        }
    }
    let (g, r, c) = (3, 5, 7);
    let x0 = rand_vec(g * r * c, 1);
    let bias = rand_vec(g * c, 2);
    for act in [Act::Identity, Act::Relu, Act::Tanh] {
        let bb = be.upload(&bias);
        both(
            be,
            &format!("bias_act {act:?}"),
            &x0,
            1e-5,
            1e-6,
            |be, x| be.bias_act(x, &bb, g, r, c, act),
            |cp, x| cp.bias_act(x, &bias, g, r, c, act),
        )?;
        let y = rand_vec(g * r * c, 3);
        let yb = be.upload(&y);
        both(
            be,
            &format!("act_backward {act:?}"),
            &x0,
            1e-5,
            1e-6,
            |be, d| be.act_backward(d, &yb, act),
            |cp, d| cp.act_backward(d, &y, act),
        )?;
    }
    {
        let xb = be.upload(&x0);
        let mut db = be.zeros(g * c);
        be.bias_grad(&xb, &mut db, g, r, c);
        let mut dc = CpuBuf::zeros(g * c);
        cpu.bias_grad(&x0, &mut dc, g, r, c);
        close("bias_grad", &be.read(&db), &dc, 1e-5, 1e-5)?;
    }
    let src = rand_vec(40, 4);
    let sb = be.upload(&src);
    both(
        be,
        "copy_cols",
        &rand_vec(8 * 6, 5),
        0.0,
        0.0,
        |be, d| be.copy_cols(&sb, 5, 1, d, 6, 2, 3, 8),
        |cp, d| cp.copy_cols(&src, 5, 1, d, 6, 2, 3, 8),
    )?;
    both(
        be,
        "axpby",
        &rand_vec(40, 6),
        1e-6,
        1e-6,
        |be, y| be.axpby(0.3, &sb, -1.7, y),
        |cp, y| cp.axpby(0.3, &src, -1.7, y),
    )?;
    both(
        be,
        "clamp",
        &rand_vec(40, 7),
        0.0,
        0.0,
        |be, x| be.clamp(x, -0.2, 0.5),
        |cp, x| cp.clamp(x, -0.2, 0.5),
    )?;
    both(
        be,
        "fill",
        &rand_vec(40, 8),
        0.0,
        0.0,
        |be, x| be.fill(x, 0.25),
        |cp, x| cp.fill(x, 0.25),
    )?;
    both(
        be,
        "copy",
        &rand_vec(40, 9),
        0.0,
        0.0,
        |be, x| be.copy(&sb, x),
        |cp, x| cp.copy(&src, x),
    )?;
    {
        let data = rand_vec(50 * 4, 10);
        let db = be.upload(&data);
        let mut ib = be.idx_zeros(12);
        be.fill_indices(&mut ib, &[9, 4], 3 << 32, 50);
        let mut ic = vec![0u32; 12];
        cpu.fill_indices(&mut ic, &[9, 4], 3 << 32, 50);
        if be.read_idx(&ib) != ic {
            return Err("fill_indices: indices differ from the CPU's".into());
        }
        let mut out = be.zeros(48);
        be.gather_rows(&db, 4, &ib, &mut out);
        let mut oc = CpuBuf::zeros(48);
        cpu.gather_rows(&data, 4, &ic, &mut oc);
        close("gather_rows", &be.read(&out), &oc, 0.0, 0.0)?;
    }
    let st = rand_vec(6 * 8, 11);
    let stb = be.upload(&st);
    for op in [StackReduce::Mean, StackReduce::Min, StackReduce::Sum] {
        let mut o = be.zeros(16);
        be.reduce_stack(&stb, 3, 8, op, &mut o);
        let mut oc = CpuBuf::zeros(16);
        cpu.reduce_stack(&st, 3, 8, op, &mut oc);
        close(
            &format!("reduce_stack {op:?}"),
            &be.read(&o),
            &oc,
            1e-6,
            1e-6,
        )?;
    }
    {
        let y = rand_vec(2 * 8, 12);
        let yb = be.upload(&y);
        let (mut ob, mut lb) = (be.zeros(48), be.zeros(2));
        be.sq_err_grad(&stb, &yb, 3, 8, 0.7, &mut ob, &mut lb);
        let (mut oc, mut lc) = (CpuBuf::zeros(48), CpuBuf::zeros(2));
        cpu.sq_err_grad(&st, &y, 3, 8, 0.7, &mut oc, &mut lc);
        close("sq_err_grad", &be.read(&ob), &oc, 1e-6, 1e-6)?;
        close("sq_err_grad loss", &be.read(&lb), &lc, 1e-5, 1e-5)?;
        let (r, t) = (rand_vec(16, 13), CpuBuf::from_vec([0.0f32, 1.0].repeat(8)));
        let (rb, tb) = (be.upload(&r), be.upload(&t));
        both(
            be,
            "td_target",
            &y,
            1e-6,
            1e-6,
            |be, q| be.td_target(q, &rb, &tb, 0.9),
            |cp, q| cp.td_target(q, &r, &t, 0.9),
        )?;
        let mut mb = be.zeros(2);
        be.mean_abs(&yb, 2, &mut mb);
        let mut mc = CpuBuf::zeros(2);
        cpu.mean_abs(&y, 2, &mut mc);
        close("mean_abs", &be.read(&mb), &mc, 1e-5, 1e-6)?;
        let mbv = CpuBuf::from_vec(be.read(&mb));
        let mbb = be.upload(&mbv);
        both(
            be,
            "scale_by_inv",
            &rand_vec(16, 14),
            1e-5,
            1e-6,
            |be, x| be.scale_by_inv(x, &mbb, 2, 2.5, 1e-6),
            |cp, x| cp.scale_by_inv(x, &mbv, 2, 2.5, 1e-6),
        )?;
        let mut sb2 = be.upload(&[1.0, 2.0]);
        be.sum_into(&stb, &mut sb2, 1, true);
        let mut sc = CpuBuf::from_slice(&[1.0, 2.0]);
        cpu.sum_into(&st, &mut sc, 1, true);
        close("sum_into", &be.read(&sb2), &sc, 1e-5, 1e-5)?;
    }
    {
        let mut nb = be.zeros(4096);
        be.fill_normal(&mut nb, &[5, 6, 7, 8], 7 << 32, 0.5);
        let mut nc = CpuBuf::zeros(4096);
        cpu.fill_normal(&mut nc, &[5, 6, 7, 8], 7 << 32, 0.5);
        close("fill_normal", &be.read(&nb), &nc, 1e-4, 1e-5)?;
        be.fill_uniform(&mut nb, &[5], 9, -1.0, 3.0);
        cpu.fill_uniform(&mut nc, &[5], 9, -1.0, 3.0);
        close("fill_uniform", &be.read(&nb), &nc, 1e-6, 1e-6)?;
    }
    {
        let n = 1000;
        let (p0, g0) = (rand_vec(n, 15), rand_vec(n, 16));
        let (mut pb, gb, mut mb, mut vb) =
            (be.upload(&p0), be.upload(&g0), be.zeros(n), be.zeros(n));
        let (mut pc, mut mc, mut vc) = (p0.clone(), CpuBuf::zeros(n), CpuBuf::zeros(n));
        for t in 1..=3 {
            let st = adam_step(t);
            be.adam(&mut pb, &gb, &mut mb, &mut vb, &st);
            cpu.adam(&mut pc, &g0, &mut mc, &mut vc, &st);
        }
        close("adam", &be.read(&pb), &pc, 1e-5, 1e-6)?;
        close("adam m", &be.read(&mb), &mc, 1e-5, 1e-7)?;
    }
    // A layer's forward pass with its bias and activation (fused where the backend can): thin
    // products of an odd and an even stack (their k summed in halves by the CPU), a tall one
    // (split by rows) and a transposed layout.
    for (groups, m, n, k, a_t, act) in [
        (3usize, 8usize, 40usize, 50usize, false, Act::Relu),
        (2, 8, 40, 50, false, Act::Tanh),
        (3, 70, 24, 30, false, Act::Relu),
        (2, 16, 24, 30, true, Act::Identity),
    ] {
        let mm = MatMul {
            a_t,
            ..MatMul::new(groups, m, n, k)
        };
        let (a, b, bias) = (
            rand_vec(groups * m * k, 24),
            rand_vec(groups * k * n, 25),
            rand_vec(groups * n, 26),
        );
        let (ab, bb, biasb) = (be.upload(&a), be.upload(&b), be.upload(&bias));
        let mut cb = be.zeros(groups * m * n);
        be.matmul_bias_act(&mm, &ab, &bb, &mut cb, &biasb, act);
        let mut cc = CpuBuf::zeros(groups * m * n);
        cpu.matmul(&mm, &a, &b, &mut cc);
        cpu.bias_act(&mut cc, &bias, groups, m, n, act);
        close(
            &format!("matmul_bias_act {mm:?} {act:?}"),
            &be.read(&cb),
            &cc,
            1e-5,
            1e-5,
        )?;
    }
    // An input gradient through the activation below (fused where the backend can): thin and
    // tall (the CPU's transposed copy) products of an odd stack split by columns between the
    // cores, and a plain layout, which the CPU finishes after both parts.
    for (groups, m, n, k, b_t, act) in [
        (3usize, 8usize, 40usize, 50usize, true, Act::Relu),
        (3, 70, 33, 20, true, Act::Relu),
        (2, 8, 40, 50, true, Act::Tanh),
        (2, 8, 24, 30, false, Act::Relu),
    ] {
        let mm = MatMul {
            b_t,
            ..MatMul::new(groups, m, n, k)
        };
        let (a, b, y) = (
            rand_vec(groups * m * k, 27),
            rand_vec(groups * k * n, 28),
            rand_vec(groups * m * n, 29),
        );
        let (ab, bb, yb) = (be.upload(&a), be.upload(&b), be.upload(&y));
        let mut cb = be.zeros(groups * m * n);
        be.matmul_act_backward(&mm, (&ab, &bb, &mut cb), &yb, act);
        let mut cc = CpuBuf::zeros(groups * m * n);
        cpu.matmul(&mm, &a, &b, &mut cc);
        cpu.act_backward(&mut cc, &y, act);
        close(
            &format!("matmul_act_backward {mm:?} {act:?}"),
            &be.read(&cb),
            &cc,
            1e-5,
            1e-5,
        )?;
    }
    // A weight gradient fed to Adam (fused where the backend can): 3 stacked layers sharing one
    // input, a width the fused CPU kernel takes (32) and one it does not (6).
    for (inp, out) in [(20usize, 32usize), (20, 6)] {
        let (rows, groups) = (8, 3);
        let mm = MatMul {
            a_t: true,
            a_div: groups,
            ..MatMul::new(groups, inp, out, rows)
        };
        let (x, d) = (rand_vec(rows * inp, 17), rand_vec(groups * rows * out, 18));
        let p0 = rand_vec(groups * inp * out, 19);
        let n = p0.len();
        let (xb, db) = (be.upload(&x), be.upload(&d));
        let (mut gb, mut pb, mut mb, mut vb) =
            (be.zeros(n), be.upload(&p0), be.zeros(n), be.zeros(n));
        let (mut gc, mut pc, mut mc, mut vc) = (
            CpuBuf::zeros(n),
            p0.clone(),
            CpuBuf::zeros(n),
            CpuBuf::zeros(n),
        );
        let t0 = rand_vec(n, 20);
        let (mut tb, mut tc) = (be.upload(&t0), t0.clone());
        for t in 1..=3 {
            let st = adam_step(t);
            // The soft update on odd steps, as the trainer runs it every d-th step.
            let soft = t % 2 == 1;
            let tb_soft = soft.then_some((&mut tb, 0.3));
            be.matmul_adam(
                &mm,
                &xb,
                &db,
                &mut gb,
                (&mut pb, &mut mb, &mut vb),
                &st,
                tb_soft,
            );
            cpu.matmul(&mm, &x, &d, &mut gc);
            cpu.adam(&mut pc, &gc, &mut mc, &mut vc, &st);
            if soft {
                cpu.soft_update(&pc, &mut tc, 0.3);
            }
        }
        close(
            &format!("matmul_adam {mm:?}"),
            &be.read(&pb),
            &pc,
            1e-5,
            1e-6,
        )?;
        close("matmul_adam m", &be.read(&mb), &mc, 1e-5, 1e-7)?;
        close("matmul_adam v", &be.read(&vb), &vc, 1e-4, 1e-9)?;
        close("matmul_adam soft update", &be.read(&tb), &tc, 1e-5, 1e-6)?;
    }
    // A layer's bias update from its dY (fused where the backend can), with the soft update on
    // odd steps: a stack's hidden biases and its 1-wide output ones.
    for (g, r, c) in [(3usize, 8usize, 32usize), (3, 8, 1)] {
        let n = g * c;
        let dy = rand_vec(n * r, 21);
        let (p0, t0) = (rand_vec(n, 22), rand_vec(n, 23));
        let dyb = be.upload(&dy);
        let (mut gb, mut pb, mut mb, mut vb, mut tb) = (
            be.zeros(n),
            be.upload(&p0),
            be.zeros(n),
            be.zeros(n),
            be.upload(&t0),
        );
        let (mut gc, mut pc, mut mc, mut vc, mut tc) = (
            CpuBuf::zeros(n),
            p0.clone(),
            CpuBuf::zeros(n),
            CpuBuf::zeros(n),
            t0.clone(),
        );
        for t in 1..=3 {
            let st = adam_step(t);
            let soft = t % 2 == 1;
            let tb_soft = soft.then_some((&mut tb, 0.3));
            be.bias_adam(
                (&dyb, &mut gb),
                (g, r, c),
                (&mut pb, &mut mb, &mut vb),
                &st,
                tb_soft,
            );
            cpu.bias_grad(&dy, &mut gc, g, r, c);
            cpu.adam(&mut pc, &gc, &mut mc, &mut vc, &st);
            if soft {
                cpu.soft_update(&pc, &mut tc, 0.3);
            }
        }
        let what = format!("bias_adam [{g}, {r}, {c}]");
        close(&what, &be.read(&pb), &pc, 1e-5, 1e-6)?;
        close(&format!("{what} m"), &be.read(&mb), &mc, 1e-5, 1e-7)?;
        close(&format!("{what} v"), &be.read(&vb), &vc, 1e-4, 1e-9)?;
        close(
            &format!("{what} soft update"),
            &be.read(&tb),
            &tc,
            1e-5,
            1e-6,
        )?;
    }
    if let Some(e) = be.error() {
        return Err(e);
    }
    Ok(())
}

/// A small dataset of visor's puma560 layout (9-D states, 3-D actions).
pub fn toy_transitions(n: usize) -> Transitions {
    let mut t = Transitions {
        state_dim: 9,
        action_dim: 3,
        ..Default::default()
    };
    let s = rand_vec(n * 9, 20);
    let s2 = rand_vec(n * 9, 21);
    t.observations = s.iter().map(|v| v * 300.0 + 500.0).collect();
    t.next_observations = s2.iter().map(|v| v * 300.0 + 500.0).collect();
    t.actions = rand_vec(n * 3, 22).iter().map(|v| v * 0.04).collect();
    t.rewards = rand_vec(n, 23).iter().map(|v| v - 1.0).collect();
    t.terminals = vec![0; n];
    t.offsets = vec![1; n];
    t
}

/// `steps` training steps on `be` and on the CPU from identical weights and batches: every
/// weight of agent 0's actor and critics must stay within `tol` (relative to the largest weight
/// of its layer).
pub fn training<B: Backend>(
    be: &mut B,
    algo: Algo,
    agents: usize,
    steps: u64,
    tol: f32,
) -> Result<(), String> {
    let data = toy_transitions(256);
    let cfg = TrainConfig {
        steps,
        batch: 16,
        hidden: vec![32, 32],
        ..TrainConfig::preset(algo)
    };
    let mut cpu = reference();
    let mut a = Trainer::new(be, cfg.clone(), agents, &data, 0.05).map_err(|e| e.to_string())?;
    let mut b = Trainer::new(&mut cpu, cfg, agents, &data, 0.05).map_err(|e| e.to_string())?;
    for _ in 0..steps {
        a.step(be);
        b.step(&mut cpu);
    }
    if let Some(e) = be.error() {
        return Err(e);
    }
    for (name, na, nb) in [
        ("actor", &a.actor, &b.actor),
        ("critic", &a.critic, &b.critic),
        ("critic_target", &a.critic_target, &b.critic_target),
    ] {
        for (l, (la, lb)) in na.layers.iter().zip(&nb.layers).enumerate() {
            let (wa, wb) = (be.read(&la.w), lb.w.clone());
            let scale = wb.iter().fold(0f32, |m, v| m.max(v.abs()));
            close(
                &format!("{name} layer {l} weights after {steps} steps"),
                &wa,
                &wb,
                0.0,
                tol * scale,
            )?;
        }
    }
    let (sa, sb) = (a.stats(be), b.stats(&mut cpu));
    close(
        "critic loss",
        &[sa.critic_loss],
        &[sb.critic_loss],
        1e-2,
        1e-5,
    )?;
    Ok(())
}

/// A run past the backend's limits (its memory, its longest buffer) is refused by
/// `Trainer::new` with an error that names the settings, before anything is allocated; the
/// limits a backend does not report are not checked.
pub fn limits<B: Backend>(be: &mut B) -> Result<(), String> {
    let data = toy_transitions(64);
    let base = TrainConfig {
        hidden: vec![32, 32],
        ..TrainConfig::preset(Algo::Mnmd3bc)
    };
    let refused = |be: &mut B, cfg: TrainConfig, want: &[&str]| -> Result<(), String> {
        match Trainer::new(be, cfg, 1, &data, 0.05) {
            Ok(_) => Err("a run past the backend's limits was accepted".into()),
            Err(e) => {
                let e = e.to_string();
                match want.iter().find(|w| !e.contains(*w)) {
                    Some(w) => Err(format!("the refusal does not say `{w}`: {e}")),
                    None => Ok(()),
                }
            }
        }
    };
    if let Some(have) = be.memory_available() {
        // Hidden layers whose critics alone (3 × width², five copies) need 60 times what is
        // available.
        let width = ((have as f64).sqrt() as usize).max(1 << 12);
        let cfg = TrainConfig {
            hidden: vec![width, width],
            ..base.clone()
        };
        refused(be, cfg, &["hidden", "GiB", "available"])?;
    }
    if let Some(max) = be.max_buffer_len() {
        // The critics' activations, 3 × batch × 32 values, one past the longest buffer.
        let cfg = TrainConfig {
            batch: (max / (3 * 32)) as usize + 1,
            ..base.clone()
        };
        refused(be, cfg, &["batch", "allows at most"])?;
    }
    Trainer::new(be, base, 1, &data, 0.05)
        .map(|_| ())
        .map_err(|e| format!("a small run was refused: {e}"))?;
    be.error().map_or(Ok(()), Err)
}
