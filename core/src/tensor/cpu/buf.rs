//! The CPU backend's buffer: f32s that start on a cache line.
//!
//! A `Vec<f32>` of more than a few pages comes from `mmap` behind a 16-byte malloc header, so
//! every weight row of a 256-wide layer started 16 bytes into a cache line and every 64-byte
//! load of it touched two lines. Buffers the backend makes itself are built from whole 64-byte
//! lines instead. A host vector handed over with [`CpuBuf::from_vec`] (a dataset the trainer
//! takes without a copy) is kept as it is: rows gathered from it are copied anyway, and holding
//! gigabytes of data twice would cost far more than the alignment gains.

use std::fmt;
use std::ops::{Deref, DerefMut};

/// One cache line of f32s; the alignment is what the storage is for.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct Line([f32; 16]);

const LINE: usize = 16;

#[derive(Clone)]
enum Store {
    /// Whole lines, the first `len` elements in use.
    Aligned(Vec<Line>),
    /// A host vector taken as it is.
    Host(Vec<f32>),
}

/// A flat buffer of f32s; derefs to `[f32]`. Made by the backend, it starts on a 64-byte
/// boundary.
#[derive(Clone)]
pub struct CpuBuf {
    store: Store,
    len: usize,
}

impl CpuBuf {
    /// An empty buffer (no allocation), for scratch space that grows on first use.
    pub const fn new() -> Self {
        CpuBuf {
            store: Store::Aligned(Vec::new()),
            len: 0,
        }
    }

    /// At least `len` elements of scratch space: a shorter buffer is replaced by `len` zeros, so
    /// what it held is lost (scratch is written before it is read).
    pub(super) fn make_room(&mut self, len: usize) {
        if self.len < len {
            *self = CpuBuf::zeros(len);
        }
    }

    /// `len` zeros, cache-line aligned.
    pub fn zeros(len: usize) -> Self {
        CpuBuf {
            store: Store::Aligned(vec![Line([0.0; LINE]); len.div_ceil(LINE)]),
            len,
        }
    }

    /// A cache-line aligned copy of `data`.
    pub fn from_slice(data: &[f32]) -> Self {
        let mut buf = CpuBuf::zeros(data.len());
        buf.copy_from_slice(data);
        buf
    }

    /// Takes a host vector without copying it (and without the alignment).
    pub fn from_vec(data: Vec<f32>) -> Self {
        CpuBuf {
            len: data.len(),
            store: Store::Host(data),
        }
    }

    /// The elements as a host vector (a copy unless the buffer was a host vector).
    pub fn into_vec(self) -> Vec<f32> {
        match self.store {
            Store::Host(v) => v,
            Store::Aligned(_) => self.to_vec(),
        }
    }
}

impl Deref for CpuBuf {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        match &self.store {
            // SAFETY: `Line` is `repr(C)` around 16 f32s with no padding (64 bytes, align 64),
            // so the lines are `16 · lines.len() ≥ len` contiguous, initialised f32s.
            Store::Aligned(lines) => unsafe {
                std::slice::from_raw_parts(lines.as_ptr().cast::<f32>(), self.len)
            },
            Store::Host(v) => v,
        }
    }
}

impl DerefMut for CpuBuf {
    fn deref_mut(&mut self) -> &mut [f32] {
        match &mut self.store {
            // SAFETY: as in `deref`, through the unique borrow of the lines.
            Store::Aligned(lines) => unsafe {
                std::slice::from_raw_parts_mut(lines.as_mut_ptr().cast::<f32>(), self.len)
            },
            Store::Host(v) => v,
        }
    }
}

impl Default for CpuBuf {
    fn default() -> Self {
        CpuBuf::new()
    }
}

impl fmt::Debug for CpuBuf {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl PartialEq for CpuBuf {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl<'a> IntoIterator for &'a CpuBuf {
    type Item = &'a f32;
    type IntoIter = std::slice::Iter<'a, f32>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

impl<'a> IntoIterator for &'a mut CpuBuf {
    type Item = &'a mut f32;
    type IntoIter = std::slice::IterMut<'a, f32>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn made_buffers_start_on_a_cache_line_and_hold_what_was_put_in() {
        let aligned = |b: &CpuBuf| (b.as_ptr() as usize).is_multiple_of(64);
        for len in [0, 1, 15, 16, 17, 1000, 65_536 + 3] {
            let data: Vec<f32> = (0..len).map(|i| i as f32 * 0.5 - 3.0).collect();
            let b = CpuBuf::from_slice(&data);
            assert!(aligned(&b), "len {len}");
            assert_eq!(b.len(), len);
            assert_eq!(&*b, &data[..]);
            let z = CpuBuf::zeros(len);
            assert!(aligned(&z));
            assert!(z.iter().all(|&x| x == 0.0) && z.len() == len);
            assert_eq!(b.clone().into_vec(), data);
            assert!(aligned(&b.clone()), "a clone is aligned too");
        }
    }

    #[test]
    fn a_host_vector_is_kept_without_a_copy() {
        let v = vec![1.0f32, 2.0, 3.0];
        let p = v.as_ptr();
        let mut b = CpuBuf::from_vec(v);
        b[1] = 5.0;
        assert_eq!(&*b, &[1.0, 5.0, 3.0]);
        let back = b.into_vec();
        assert_eq!(back.as_ptr(), p);
    }
}
