//! `.npz` export and import with D4RL field names, so numpy and Python offline-RL libraries read
//! visor datasets directly (`np.load(f)["observations"]`).
//!
//! Besides the D4RL arrays (`observations`, `actions`, `rewards`, `next_observations`,
//! `terminals`) the archive holds `offsets` (uint16, the target offset k) and `visor_meta`, the
//! JSON metadata as a uint8 array (`json.loads(bytes(z["visor_meta"]))`).

use std::io::{Cursor, Read, Seek, Write};
use std::path::Path;

use super::format::{le_f32s, le_u16s, write_le};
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

/// A parsed `.npy` array: dtype, shape and raw little-endian data.
struct Npy {
    dtype: String,
    shape: Vec<usize>,
    data: Vec<u8>,
}

/// Takes the entry's bytes and keeps them as the array's data (the header drained off the
/// front), so an array is never held twice.
fn parse_npy(mut bytes: Vec<u8>) -> std::result::Result<Npy, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy array".into());
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes(bytes[8..12].try_into().expect("4")) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let dict = std::str::from_utf8(
        bytes
            .get(start..start + hlen)
            .ok_or("truncated .npy header")?,
    )
    .map_err(|_| "non-UTF-8 .npy header")?;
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
    bytes.drain(..start + hlen);
    Ok(Npy {
        dtype,
        shape,
        data: bytes,
    })
}

impl Npy {
    fn count(&self) -> usize {
        self.shape.iter().product()
    }

    fn check_len(&self, item: usize) -> std::result::Result<(), String> {
        if self.data.len() != self.count() * item {
            return Err(format!(
                "data is {} bytes, shape {:?} needs {}",
                self.data.len(),
                self.shape,
                self.count() * item
            ));
        }
        Ok(())
    }

    /// As f64 (recorded joint angles keep their precision), from float64 or float32.
    fn to_f64(&self) -> std::result::Result<Vec<f64>, String> {
        match self.dtype.as_str() {
            "<f8" => {
                self.check_len(8)?;
                Ok(self
                    .data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().expect("8")))
                    .collect())
            }
            "<f4" => {
                self.check_len(4)?;
                Ok(le_f32s(&self.data).map(f64::from).collect())
            }
            d => Err(format!("dtype {d} where float32 or float64 was expected")),
        }
    }

    /// As f32, converting from f64 where a Python user saved doubles (a float32 array decodes
    /// directly, without an f64 copy).
    fn to_f32(&self) -> std::result::Result<Vec<f32>, String> {
        if self.dtype == "<f4" {
            self.check_len(4)?;
            return Ok(le_f32s(&self.data).collect());
        }
        Ok(self.to_f64()?.into_iter().map(|v| v as f32).collect())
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

/// The array `name` of an archive; errors name the file and the array.
fn read_array(zip: &mut Archive, name: &str, path: &Path) -> Result<Npy> {
    let bad = |r: String| Error::bad_file(path, r);
    let mut entry = zip
        .zip
        .by_name(&format!("{name}.npy"))
        .map_err(|_| bad(format!("archive has no `{name}` array")))?;
    // Stored entries only (no decompression is built in): an entry holds at most the file,
    // whatever size its header declares.
    let mut buf = Vec::with_capacity(entry.size().min(zip.len) as usize);
    entry
        .read_to_end(&mut buf)
        .map_err(|e| bad(format!("`{name}`: {e}")))?;
    parse_npy(buf).map_err(|e| bad(format!("`{name}`: {e}")))
}

/// Reads a visor `.npz` (one written by [`save_npz`], or built in Python with the same arrays).
pub fn load_npz(path: &Path) -> Result<Dataset> {
    let bad = |r: String| Error::bad_file(path, r);
    let mut zip = open_archive(path)?;
    let mut array = |name: &str| read_array(&mut zip, name, path);
    let meta_arr = array("visor_meta")?;
    let meta: DatasetMeta =
        serde_json::from_slice(&meta_arr.data).map_err(|e| bad(format!("`visor_meta`: {e}")))?;
    let floats = |a: Npy, name: &str| a.to_f32().map_err(|e| bad(format!("`{name}`: {e}")));
    let observations = floats(array("observations")?, "observations")?;
    let actions = floats(array("actions")?, "actions")?;
    let rewards = floats(array("rewards")?, "rewards")?;
    let next_observations = floats(array("next_observations")?, "next_observations")?;
    let term = array("terminals")?;
    if !matches!(term.dtype.as_str(), "|b1" | "|u1") || term.data.len() != term.count() {
        return Err(bad("`terminals`: expected bool or uint8".into()));
    }
    let offsets = match array("offsets") {
        Ok(o) if o.dtype == "<u2" && o.data.len() == 2 * o.count() => le_u16s(&o.data).collect(),
        Ok(_) => return Err(bad("`offsets`: expected uint16".into())),
        Err(_) => vec![1; rewards.len()],
    };
    let transitions = Transitions {
        state_dim: meta.state_dim,
        action_dim: meta.action_dim,
        observations,
        actions,
        rewards,
        next_observations,
        terminals: term.data,
        offsets,
    };
    let ds = Dataset { meta, transitions };
    ds.validate().map_err(|e| bad(e.to_string()))?;
    Ok(ds)
}

/// The 2-D float array `name` of an `.npz` archive, row-major, with its column count: how
/// recorded robot data arrive from Python (`np.savez(path, rows=table)`).
pub fn load_npz_table(path: &Path, name: &str) -> Result<(Vec<f64>, usize)> {
    let bad = |r: String| Error::bad_file(path, r);
    let npy = read_array(&mut open_archive(path)?, name, path)?;
    let [_, cols] = npy.shape[..] else {
        return Err(bad(format!(
            "`{name}` must be 2-D (rows x columns), its shape is {:?}",
            npy.shape
        )));
    };
    let data = npy.to_f64().map_err(|e| bad(format!("`{name}`: {e}")))?;
    Ok((data, cols))
}
