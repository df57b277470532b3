//! The `.visor` dataset file: versioned, self-describing, checksummed.
//!
//! Layout (all little-endian):
//! ```text
//! magic  b"VISORDS\0"        8 bytes
//! version u32                 = 1
//! header_len u32
//! header  JSON (DatasetMeta)  header_len bytes; lists every field's name, dtype and shape
//! payload                     the fields, in the header's order, raw
//! crc32  u32                  CRC-32 (IEEE) of every byte before it
//! ```

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::recombine::Transitions;
use super::{Dataset, DatasetMeta};
use crate::error::{Error, Result};
use crate::fsutil::atomic_write_with;

pub const MAGIC: &[u8; 8] = b"VISORDS\0";
pub const VERSION: u32 = 1;

/// One stored array.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldInfo {
    pub name: String,
    /// numpy-style type string: `<f4`, `|u1`, `<u2`.
    pub dtype: String,
    pub shape: Vec<usize>,
}

impl FieldInfo {
    /// `None` where the shape's size overflows (a damaged or hostile header).
    fn bytes(&self) -> Option<u64> {
        let item = match self.dtype.as_str() {
            "<f4" => 4,
            "<u2" => 2,
            _ => 1,
        };
        self.shape
            .iter()
            .try_fold(item, |acc: u64, &d| acc.checked_mul(d as u64))
    }
}

/// The fields a dataset of `n` transitions stores, in file order.
pub fn expected_fields(n: usize, s: usize, a: usize) -> Vec<FieldInfo> {
    let f = |name: &str, dtype: &str, shape: Vec<usize>| FieldInfo {
        name: name.into(),
        dtype: dtype.into(),
        shape,
    };
    vec![
        f("observations", "<f4", vec![n, s]),
        f("actions", "<f4", vec![n, a]),
        f("rewards", "<f4", vec![n]),
        f("next_observations", "<f4", vec![n, s]),
        f("terminals", "|u1", vec![n]),
        f("offsets", "<u2", vec![n]),
    ]
}

#[derive(Serialize, Deserialize)]
struct Header {
    meta: DatasetMeta,
    fields: Vec<FieldInfo>,
}

/// The bytes before the payload (magic, version, header), after checking the shapes.
fn preamble(ds: &Dataset) -> Result<Vec<u8>> {
    let t = &ds.transitions;
    t.check_shapes()?;
    let header = Header {
        meta: ds.meta.clone(),
        fields: expected_fields(t.len(), t.state_dim, t.action_dim),
    };
    let json = serde_json::to_vec(&header)
        .map_err(|e| Error::config("dataset metadata", e.to_string()))?;
    let mut out = Vec::with_capacity(16 + json.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    Ok(out)
}

/// Writes the preamble, the payload and the CRC through `w`, in blocks, so that saving never
/// holds a second copy of the dataset.
fn write_file(preamble: &[u8], t: &Transitions, w: &mut impl Write) -> std::io::Result<()> {
    let mut crc = crc32fast::Hasher::new();
    let mut put = |bytes: &[u8]| -> std::io::Result<()> {
        crc.update(bytes);
        w.write_all(bytes)
    };
    put(preamble)?;
    for field in [
        &t.observations,
        &t.actions,
        &t.rewards,
        &t.next_observations,
    ] {
        write_le(field, f32::to_le_bytes, &mut put)?;
    }
    put(&t.terminals)?;
    write_le(&t.offsets, u16::to_le_bytes, &mut put)?;
    let sum = crc.finalize();
    w.write_all(&sum.to_le_bytes())
}

/// Hands `values` to `put` as little-endian bytes, 16,384 values at a time, so that a writer
/// never holds a byte copy of a whole array.
pub(super) fn write_le<T: Copy, const N: usize>(
    values: &[T],
    le: fn(T) -> [u8; N],
    put: &mut impl FnMut(&[u8]) -> std::io::Result<()>,
) -> std::io::Result<()> {
    const BLOCK: usize = 1 << 14;
    let mut block = Vec::with_capacity(BLOCK * N);
    for chunk in values.chunks(BLOCK) {
        block.clear();
        block.extend(chunk.iter().flat_map(|&x| le(x)));
        put(&block)?;
    }
    Ok(())
}

/// The f32s of little-endian bytes (a length that is not a multiple of 4 drops the rest).
pub(super) fn le_f32s(b: &[u8]) -> impl Iterator<Item = f32> + '_ {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
}

/// The f64s of little-endian bytes (a length that is not a multiple of 8 drops the rest).
pub(super) fn le_f64s(b: &[u8]) -> impl Iterator<Item = f64> + '_ {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
}

/// Reads `bytes` bytes through `read` in blocks of whole `item`-byte values (64 KiB, or all of
/// them when fewer) and hands each block to `put`: how both dataset readers decode an array as
/// it arrives instead of holding its bytes first.
pub(super) fn read_blocks<E>(
    bytes: usize,
    item: usize,
    read: &mut dyn FnMut(&mut [u8]) -> std::result::Result<(), E>,
    put: &mut dyn FnMut(&[u8]),
) -> std::result::Result<(), E> {
    let mut block = vec![0u8; bytes.clamp(8, 1 << 16) / item * item];
    let step = block.len();
    let mut left = bytes;
    while left > 0 {
        let b = &mut block[..left.min(step)];
        read(b)?;
        put(b);
        left -= b.len();
    }
    Ok(())
}

/// The u16s of little-endian bytes.
pub(super) fn le_u16s(b: &[u8]) -> impl Iterator<Item = u16> + '_ {
    b.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]))
}

/// Serialises a dataset to bytes.
pub fn to_bytes(ds: &Dataset) -> Result<Vec<u8>> {
    let pre = preamble(ds)?;
    let t = &ds.transitions;
    let mut out = Vec::with_capacity(
        pre.len() + t.len() * Transitions::row_bytes(t.state_dim, t.action_dim) + 4,
    );
    write_file(&pre, t, &mut out).expect("writing into a Vec<u8> does not fail");
    Ok(out)
}

/// Writes a `.visor` file atomically, streamed to disk.
pub fn save(ds: &Dataset, path: &Path) -> Result<()> {
    let pre = preamble(ds)?;
    atomic_write_with(path, |f| {
        let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
        write_file(&pre, &ds.transitions, &mut w)?;
        w.flush()
    })
}

/// Parses and fully validates `.visor` bytes; `path` only names the file in errors.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Dataset> {
    parse(&mut std::io::Cursor::new(bytes), bytes.len() as u64, path)
}

/// Reads and validates a `.visor` file, streamed: the arrays are filled as the file is read,
/// so loading never holds the file's bytes beside the dataset.
pub fn load(path: &Path) -> Result<Dataset> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    parse(
        &mut std::io::BufReader::with_capacity(1 << 20, f),
        len,
        path,
    )
}

/// The one reader behind [`from_bytes`] and [`load`]: `r` holds `total` bytes. Every length is
/// checked against `total` before anything of that length is allocated.
fn parse(r: &mut impl Read, total: u64, path: &Path) -> Result<Dataset> {
    let bad = |r: String| Error::bad_file(path, r);
    let io = |e: std::io::Error| Error::io(path, e);
    if total < 20 {
        return Err(bad(format!(
            "truncated: {total} bytes is shorter than any visor dataset"
        )));
    }
    let mut crc = crc32fast::Hasher::new();
    let mut read = |buf: &mut [u8]| -> Result<()> {
        r.read_exact(buf).map_err(io)?;
        crc.update(buf);
        Ok(())
    };
    let mut pre = [0u8; 16];
    read(&mut pre)?;
    if &pre[..8] != MAGIC {
        return Err(bad("not a visor dataset (bad magic bytes)".into()));
    }
    let version = u32::from_le_bytes(pre[8..12].try_into().expect("4 bytes"));
    if version != VERSION {
        return Err(bad(format!(
            "unsupported dataset format version {version} (this build reads {VERSION})"
        )));
    }
    let hlen = u32::from_le_bytes(pre[12..16].try_into().expect("4 bytes")) as u64;
    if 16 + hlen + 4 > total {
        return Err(bad(format!(
            "truncated: header of {hlen} bytes does not fit in {total} bytes"
        )));
    }
    let mut json = vec![0u8; hlen as usize];
    read(&mut json)?;
    let header: Header =
        serde_json::from_slice(&json).map_err(|e| bad(format!("corrupt header: {e}")))?;
    let m = &header.meta;
    let n = m.count;
    let expected = expected_fields(n, m.state_dim, m.action_dim);
    if header.fields != expected {
        return Err(bad(
            "field list does not match the format (names, dtypes or shapes)".into(),
        ));
    }
    let payload = expected
        .iter()
        .try_fold(0u64, |acc, f| acc.checked_add(f.bytes()?));
    let have = total - (16 + hlen) - 4;
    if payload != Some(have) {
        return Err(bad(format!(
            "truncated or padded: payload is {have} bytes, the header says {}",
            payload.map_or("more than 2^64".into(), |p| p.to_string())
        )));
    }
    let (s, a) = (m.state_dim, m.action_dim);
    // `len` values of `n_bytes` bytes each, decoded block by block.
    let mut values = |len: usize, n_bytes: usize, put: &mut dyn FnMut(&[u8])| -> Result<()> {
        read_blocks(len * n_bytes, n_bytes, &mut read, put)
    };
    let mut f32s = |len: usize| -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(len);
        values(len, 4, &mut |b| out.extend(le_f32s(b)))?;
        Ok(out)
    };
    let observations = f32s(n * s)?;
    let actions = f32s(n * a)?;
    let rewards = f32s(n)?;
    let next_observations = f32s(n * s)?;
    let mut terminals = Vec::with_capacity(n);
    values(n, 1, &mut |b| terminals.extend_from_slice(b))?;
    let mut offsets = Vec::with_capacity(n);
    values(n, 2, &mut |b| offsets.extend(le_u16s(b)))?;
    let computed = crc.finalize();
    let mut stored = [0u8; 4];
    r.read_exact(&mut stored).map_err(io)?;
    let stored = u32::from_le_bytes(stored);
    if computed != stored {
        return Err(bad(format!(
            "checksum mismatch (stored {stored:08x}, computed {computed:08x}): the file is corrupt"
        )));
    }
    let transitions = Transitions {
        state_dim: s,
        action_dim: a,
        observations,
        actions,
        rewards,
        next_observations,
        terminals,
        offsets,
    };
    let ds = Dataset {
        meta: header.meta,
        transitions,
    };
    ds.validate().map_err(|e| bad(e.to_string()))?;
    Ok(ds)
}
