//! `.npz` export and import with D4RL field names, so numpy and Python offline-RL libraries read
//! visor datasets directly (`np.load(f)["observations"]`).
//!
//! Besides the D4RL arrays (`observations`, `actions`, `rewards`, `next_observations`,
//! `terminals`) the archive holds `offsets` (uint16, the target offset k) and `visor_meta`, the
//! JSON metadata as a uint8 array (`json.loads(bytes(z["visor_meta"]))`).

use std::io::{Cursor, Read, Seek, Write};
use std::path::Path;

use super::format::{le_f32s, le_f64s, le_u16s, read_blocks, write_le};
use super::recombine::Transitions;
use super::{Dataset, DatasetMeta};
use crate::error::{Error, Result};
use crate::fsutil::atomic_write_with;

/// The header of one `.npy` (format 1.0) array; the raw data follows it.
fn npy_header(dtype: &str, shape: &[usize]) -> Vec<u8> {
    let shape_str = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut dict =
        format!("{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape_str}, }}");
    // Magic (6) + version (2) + length (2) + dict + '\n' must be a multiple of 64.
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// One array's data, as stored.
enum Data<'a> {
    F32(&'a [f32]),
    U16(&'a [u16]),
    Bytes(&'a [u8]),
}

impl Data<'_> {
    fn bytes(&self) -> usize {
        match self {
            Data::F32(v) => 4 * v.len(),
            Data::U16(v) => 2 * v.len(),
            Data::Bytes(v) => v.len(),
        }
    }

    /// Writes the little-endian data in blocks, so that no copy of a whole array is made.
    fn write(&self, w: &mut impl Write) -> std::io::Result<()> {
        let mut put = |b: &[u8]| w.write_all(b);
        match self {
            Data::F32(v) => write_le(v, f32::to_le_bytes, &mut put),
            Data::U16(v) => write_le(v, u16::to_le_bytes, &mut put),
            Data::Bytes(v) => put(v),
        }
    }
}

/// Writes a dataset as an uncompressed `.npz` archive through `w`, array by array.
fn write_npz<W: Write + Seek>(ds: &Dataset, meta: &[u8], w: W) -> zip::result::ZipResult<W> {
    let t = &ds.transitions;
    let (n, s, a) = (t.len(), t.state_dim, t.action_dim);
    let arrays = [
        (
            "observations",
            "<f4",
            vec![n, s],
            Data::F32(&t.observations),
        ),
        ("actions", "<f4", vec![n, a], Data::F32(&t.actions)),
        ("rewards", "<f4", vec![n], Data::F32(&t.rewards)),
        (
            "next_observations",
            "<f4",
            vec![n, s],
            Data::F32(&t.next_observations),
        ),
        ("terminals", "|b1", vec![n], Data::Bytes(&t.terminals)),
        ("offsets", "<u2", vec![n], Data::U16(&t.offsets)),
        ("visor_meta", "|u1", vec![meta.len()], Data::Bytes(meta)),
    ];
    let mut zip = zip::ZipWriter::new(w);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .large_file(arrays.iter().map(|x| x.3.bytes()).sum::<usize>() > (1 << 31));
    for (name, dtype, shape, data) in &arrays {
        zip.start_file(format!("{name}.npy"), opts)?;
        zip.write_all(&npy_header(dtype, shape))?;
        data.write(&mut zip)?;
    }
    zip.finish()
}

/// The dataset's metadata as JSON bytes, after checking its shapes.
fn checked_meta(ds: &Dataset) -> Result<Vec<u8>> {
    ds.transitions.check_shapes()?;
    serde_json::to_vec(&ds.meta).map_err(|e| Error::config("dataset metadata", e.to_string()))
}

/// Serialises a dataset as an uncompressed `.npz` archive.
pub fn to_npz_bytes(ds: &Dataset) -> Result<Vec<u8>> {
    let meta = checked_meta(ds)?;
    let out = write_npz(ds, &meta, Cursor::new(Vec::new()))
        .map_err(|e| Error::config("npz", e.to_string()))?;
    Ok(out.into_inner())
}

/// Writes an `.npz` file atomically, streamed to disk.
pub fn save_npz(ds: &Dataset, path: &Path) -> Result<()> {
    let meta = checked_meta(ds)?;
    atomic_write_with(path, |f| {
        let w = std::io::BufWriter::with_capacity(1 << 20, f);
        let mut w = write_npz(ds, &meta, w).map_err(std::io::Error::other)?;
        w.flush()
    })
}

/// The header of a `.npy` array: dtype and shape; the data follow it.
struct NpyHeader {
    dtype: String,
    shape: Vec<usize>,
}

impl NpyHeader {
    /// The values the shape holds (`None` past `usize`).
    fn count(&self) -> Option<usize> {
        self.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d))
    }
}

/// Reads the magic, version and header dict of an array of `size` bytes from `r`; returns the
/// header and the bytes of data that follow it.
fn read_npy_header(r: &mut impl Read, size: u64) -> std::result::Result<(NpyHeader, u64), String> {
    let mut pre = [0u8; 10];
    if size < 10 || r.read_exact(&mut pre).is_err() || &pre[..6] != b"\x93NUMPY" {
        return Err("not a .npy array".into());
    }
    let (hlen, start) = match pre[6] {
        1 => (u16::from_le_bytes([pre[8], pre[9]]) as u64, 10),
        2 | 3 => {
            let mut hi = [0u8; 2];
            r.read_exact(&mut hi).map_err(|_| "truncated .npy header")?;
            let len = u32::from_le_bytes([pre[8], pre[9], hi[0], hi[1]]) as u64;
            (len, 12)
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    if start + hlen > size {
        return Err("truncated .npy header".into());
    }
    let mut dict = vec![0u8; hlen as usize];
    r.read_exact(&mut dict)
        .map_err(|_| "truncated .npy header")?;
    let dict = std::str::from_utf8(&dict).map_err(|_| "non-UTF-8 .npy header")?;
    let field = |key: &str| -> std::result::Result<&str, String> {
        let i = dict
            .find(&format!("'{key}':"))
            .ok_or(format!("header lacks '{key}'"))?;
        Ok(dict[i + key.len() + 3..].trim_start())
    };
    let descr = field("descr")?;
    let dtype = descr
        .trim_start_matches('\'')
        .split('\'')
        .next()
        .unwrap_or_default()
        .to_string();
    if field("fortran_order")?.starts_with("True") {
        return Err("Fortran-ordered arrays are not supported".into());
    }
    let shape_str = field("shape")?;
    let inner = shape_str
        .trim_start_matches('(')
        .split(')')
        .next()
        .unwrap_or_default();
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape entry `{s}`"))
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    Ok((NpyHeader { dtype, shape }, size - start - hlen))
}

/// An array's data as it is read: its header, the reader positioned at the data, and how many
/// bytes of data there are. The decoders below read it in blocks, so an array's bytes are never
/// held beside the values decoded from them.
struct NpyData<'a> {
    header: NpyHeader,
    r: &'a mut dyn Read,
    bytes: u64,
}

impl NpyData<'_> {
    /// Checks that the data are exactly the shape's values of `item` bytes each; returns the
    /// value count.
    fn check_len(&self, item: usize) -> std::result::Result<usize, String> {
        let need = self.header.count().and_then(|c| c.checked_mul(item));
        if need.map(|n| n as u64) != Some(self.bytes) {
            return Err(format!(
                "data is {} bytes, shape {:?} needs {}",
                self.bytes,
                self.header.shape,
                need.map_or("more than 2^64".into(), |n| n.to_string())
            ));
        }
        Ok(self.bytes as usize / item)
    }

    /// The shape's values of `item` bytes each, decoded block by block by `decode` into a
    /// vector sized once, then the end of the entry read (the archive checks its CRC there).
    fn values<T>(
        &mut self,
        item: usize,
        decode: impl Fn(&[u8], &mut Vec<T>),
    ) -> std::result::Result<Vec<T>, String> {
        let mut out = Vec::with_capacity(self.check_len(item)?);
        self.blocks(item, &mut |b| decode(b, &mut out))?;
        Ok(out)
    }

    /// The data in blocks of whole `item`-byte values, whatever the shape says, then the end.
    fn blocks(
        &mut self,
        item: usize,
        put: &mut dyn FnMut(&[u8]),
    ) -> std::result::Result<(), String> {
        let r = &mut *self.r;
        read_blocks(
            self.bytes as usize,
            item,
            &mut |b| r.read_exact(b).map_err(entry_error),
            put,
        )?;
        let mut end = [0u8; 1];
        match r.read(&mut end) {
            Ok(0) => Ok(()),
            Ok(_) => Err("more data than the header says".into()),
            Err(e) => Err(entry_error(e)),
        }
    }

    /// float32 or float64 data as `T`, converted block by block (no copy of the array in the
    /// other width).
    fn floats<T>(
        mut self,
        from32: fn(f32) -> T,
        from64: fn(f64) -> T,
    ) -> std::result::Result<Vec<T>, String> {
        match self.header.dtype.as_str() {
            "<f4" => self.values(4, |b, out| out.extend(le_f32s(b).map(from32))),
            "<f8" => self.values(8, |b, out| out.extend(le_f64s(b).map(from64))),
            d => Err(format!("dtype {d} where float32 or float64 was expected")),
        }
    }

    /// As f64 (recorded joint angles keep their precision), from float64 or float32.
    fn f64s(self) -> std::result::Result<Vec<f64>, String> {
        self.floats(f64::from, |x| x)
    }

    /// As f32, converting from f64 where a Python user saved doubles.
    fn f32s(self) -> std::result::Result<Vec<f32>, String> {
        self.floats(|x| x, |x| x as f32)
    }

    /// The raw bytes of a one-byte dtype among `dtypes`.
    fn bytes(mut self, dtypes: &[&str]) -> std::result::Result<Vec<u8>, String> {
        if !dtypes.contains(&self.header.dtype.as_str()) {
            return Err(format!(
                "dtype {} where {} was expected",
                self.header.dtype,
                dtypes.join(" or ")
            ));
        }
        self.values(1, |b, out| out.extend_from_slice(b))
    }

    /// The data's bytes as they are, whatever the dtype and shape (the JSON metadata).
    fn raw(mut self) -> std::result::Result<Vec<u8>, String> {
        let mut out = Vec::with_capacity(self.bytes as usize);
        self.blocks(1, &mut |b| out.extend_from_slice(b))?;
        Ok(out)
    }

    fn u16s(mut self) -> std::result::Result<Vec<u16>, String> {
        if self.header.dtype != "<u2" {
            return Err(format!(
                "dtype {} where uint16 was expected",
                self.header.dtype
            ));
        }
        self.values(2, |b, out| out.extend(le_u16s(b)))
    }
}

/// A read error of an archive entry, worded for the user: the zip reader reports a CRC
/// mismatch as "Invalid checksum".
fn entry_error(e: std::io::Error) -> String {
    if e.kind() == std::io::ErrorKind::InvalidData && e.to_string().contains("checksum") {
        "checksum mismatch (the entry's CRC-32): the file is corrupt".into()
    } else {
        e.to_string()
    }
}

/// An archive read from its file as arrays are asked for, not loaded whole first, with the
/// file's length, which bounds what any entry can hold.
struct Archive {
    zip: zip::ZipArchive<std::io::BufReader<std::fs::File>>,
    len: u64,
}

fn open_archive(path: &Path) -> Result<Archive> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let zip = zip::ZipArchive::new(std::io::BufReader::with_capacity(1 << 16, f))
        .map_err(|e| Error::bad_file(path, format!("not a readable .npz archive: {e}")))?;
    Ok(Archive { zip, len })
}

impl Archive {
    /// Whether the archive holds the array `name`.
    fn has(&self, name: &str) -> bool {
        self.zip.index_for_name(&format!("{name}.npy")).is_some()
    }

    /// Decodes the array `name` with `decode` as its entry is read; errors name the file and
    /// the array.
    fn array<T>(
        &mut self,
        name: &str,
        path: &Path,
        decode: impl FnOnce(NpyData) -> std::result::Result<T, String>,
    ) -> Result<T> {
        let bad = |r: String| Error::bad_file(path, format!("`{name}`: {r}"));
        let file = format!("{name}.npy");
        if self.zip.index_for_name(&file).is_none() {
            return Err(Error::bad_file(
                path,
                format!("archive has no `{name}` array"),
            ));
        }
        // Stored (np.savez) or deflated (np.savez_compressed). What an entry declares is
        // bounded by the file before anything is sized by it: a stored entry holds at most the
        // file, a deflated one at most deflate's largest ratio (1032:1) of its compressed bytes.
        let mut entry = self.zip.by_name(&file).map_err(|e| bad(e.to_string()))?;
        let size = entry.size();
        let packed = entry.compressed_size();
        let most = match entry.compression() {
            zip::CompressionMethod::Stored => self.len,
            _ => packed
                .min(self.len)
                .saturating_mul(1032)
                .saturating_add(1024),
        };
        if size > most {
            return Err(bad(format!(
                "declares {size} bytes, more than its {packed} bytes in a file of {} can hold",
                self.len
            )));
        }
        let (header, bytes) = read_npy_header(&mut entry, size).map_err(bad)?;
        decode(NpyData {
            header,
            r: &mut entry,
            bytes,
        })
        .map_err(bad)
    }
}

/// Reads a visor `.npz` (one written by [`save_npz`], or built in Python with the same arrays).
pub fn load_npz(path: &Path) -> Result<Dataset> {
    let bad = |r: String| Error::bad_file(path, r);
    let mut zip = open_archive(path)?;
    let meta_bytes = zip.array("visor_meta", path, |a| a.raw())?;
    let meta: DatasetMeta =
        serde_json::from_slice(&meta_bytes).map_err(|e| bad(format!("`visor_meta`: {e}")))?;
    let observations = zip.array("observations", path, |a| a.f32s())?;
    let actions = zip.array("actions", path, |a| a.f32s())?;
    let rewards = zip.array("rewards", path, |a| a.f32s())?;
    let next_observations = zip.array("next_observations", path, |a| a.f32s())?;
    let terminals = zip.array("terminals", path, |a| {
        a.bytes(&["|b1", "|u1"])
            .map_err(|_| "expected bool or uint8".to_string())
    })?;
    let offsets = if zip.has("offsets") {
        zip.array("offsets", path, |a| {
            a.u16s().map_err(|_| "expected uint16".to_string())
        })?
    } else {
        vec![1; rewards.len()]
    };
    let transitions = Transitions {
        state_dim: meta.state_dim,
        action_dim: meta.action_dim,
        observations,
        actions,
        rewards,
        next_observations,
        terminals,
        offsets,
    };
    let ds = Dataset { meta, transitions };
    ds.validate().map_err(|e| bad(e.to_string()))?;
    Ok(ds)
}

/// The 2-D float array `name` of an `.npz` archive, row-major, with its column count: how
/// recorded robot data arrive from Python (`np.savez(path, rows=table)`).
pub fn load_npz_table(path: &Path, name: &str) -> Result<(Vec<f64>, usize)> {
    let mut zip = open_archive(path)?;
    zip.array(name, path, |a| {
        let [_, cols] = a.header.shape[..] else {
            return Err(format!(
                "must be 2-D (rows x columns), its shape is {:?}",
                a.header.shape
            ));
        };
        Ok((a.f64s()?, cols))
    })
}
