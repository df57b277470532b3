//! A counter-based random generator, identical on every backend.
//!
//! Element `i` of a fill with `(seed, counter)` is a pure function of `(seed, counter + i)`, so
//! the CPU and a GPU kernel draw the same numbers without sharing state, and a resumed run draws
//! what an uninterrupted one would. 32-bit arithmetic only (the PCG hash of Jarzynski & Olano),
//! because WGSL has no 64-bit integers.

/// The PCG-RXS-M-XS 32-bit hash.
#[inline]
pub fn pcg(v: u32) -> u32 {
    let s = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let w = ((s >> ((s >> 28) + 4)) ^ s).wrapping_mul(277_803_737);
    (w >> 22) ^ w
}

/// Per-call key from the seed and the counter's high word (computed on the host).
#[inline]
pub fn key(seed: u64, counter: u64) -> u32 {
    pcg((seed as u32) ^ pcg(((seed >> 32) as u32) ^ pcg((counter >> 32) as u32 ^ 0x85eb_ca6b)))
}

/// Two independent 32-bit words for stream position `lo` under `key`.
#[inline]
pub fn words(key: u32, lo: u32) -> (u32, u32) {
    let x1 = pcg(lo ^ key);
    let x2 = pcg(x1 ^ key ^ 0x9e37_79b9);
    (x1, x2)
}

/// Uniform in [0, 1) with 24 bits.
#[inline]
pub fn unit(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Standard normal for stream position `lo` (Box–Muller, cosine branch).
#[inline]
pub fn normal(key: u32, lo: u32) -> f32 {
    let (a, b) = words(key, lo);
    let u1 = 1.0 - unit(a);
    let u2 = unit(b);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Integer in [0, n) (Lemire's multiply-shift).
#[inline]
pub fn index(key: u32, lo: u32, n: u32) -> u32 {
    ((words(key, lo).0 as u64 * n as u64) >> 32) as u32
}
