//! NumPy `.npy` arrays and `.npz` archives, the format of D4RL-style offline-RL datasets
//! (`np.savez` / `np.savez_compressed`): reading an array whole or row by row (a dataset's
//! frames need not fit in memory), and writing an archive whose untouched arrays are copied
//! through as they are stored, without decoding them.
//!
//! Supported element types: `bool`, signed and unsigned integers of 1–8 bytes, `float32`,
//! `float64` and fixed-width Unicode strings (`<U…`), little-endian, C order — what NumPy
//! writes on every common machine. Anything else is refused with the array's name.
//!
//! ```
//! use vita_store::npz::{Npy, NpzReader, NpzWriter};
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("data.npz");
//! let mut w = NpzWriter::new();
//! w.add("rewards", Npy::from_f32(vec![3], &[0.0, 0.5, 1.0]));
//! w.add("task", Npy::text("open the drawer"));
//! w.write(&path, None).unwrap();
//! let mut npz = NpzReader::open(&path).unwrap();
//! assert_eq!(npz.read("rewards").unwrap().to_f64().unwrap(), vec![0.0, 0.5, 1.0]);
//! assert_eq!(npz.read("task").unwrap().to_strings().unwrap(), vec!["open the drawer"]);
//! ```

use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// An array's element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// `bool` (`|b1`).
    Bool,
    /// An unsigned integer of this many bytes (`u1`–`u8`).
    Uint(usize),
    /// A signed integer of this many bytes (`i1`–`i8`).
    Int(usize),
    /// `float32` (`<f4`).
    F32,
    /// `float64` (`<f8`).
    F64,
    /// A Unicode string of at most this many characters (`<U…`, UTF-32).
    Str(usize),
}

impl Dtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::Bool => 1,
            Dtype::Uint(n) | Dtype::Int(n) => n,
            Dtype::F32 => 4,
            Dtype::F64 => 8,
            Dtype::Str(n) => 4 * n,
        }
    }

    /// NumPy's `descr` for it.
    pub fn descr(self) -> String {
        match self {
            Dtype::Bool => "|b1".into(),
            Dtype::Uint(1) => "|u1".into(),
            Dtype::Int(1) => "|i1".into(),
            Dtype::Uint(n) => format!("<u{n}"),
            Dtype::Int(n) => format!("<i{n}"),
            Dtype::F32 => "<f4".into(),
            Dtype::F64 => "<f8".into(),
            Dtype::Str(n) => format!("<U{n}"),
        }
    }

    fn parse(descr: &str) -> std::result::Result<Dtype, String> {
        // Split after the first character, whatever its width (a damaged header may hold any).
        let first = |s: &str| s.chars().next().map_or(0, char::len_utf8);
        let (order, code) = descr.split_at(first(descr));
        if order == ">" {
            return Err(format!(
                "big-endian {descr}: convert it with arr.astype(arr.dtype.newbyteorder('<'))"
            ));
        }
        let code = if matches!(order, "<" | "|" | "=") {
            code
        } else {
            descr
        };
        let (kind, width) = code.split_at(first(code));
        if kind == "O" {
            return Err(format!(
                "element type {descr} (Python objects, pickled) is not supported: NumPy stores \
                 a list of str of varying length that way; convert it with \
                 np.array(values, dtype=str) (fixed-width strings) before np.savez"
            ));
        }
        let width: usize = width.parse().map_err(|_| {
            format!("element type {descr} is not supported (bool, integers, float32, float64 or fixed-width strings are)")
        })?;
        match (kind, width) {
            ("b", 1) => Ok(Dtype::Bool),
            ("u", 1 | 2 | 4 | 8) => Ok(Dtype::Uint(width)),
            ("i", 1 | 2 | 4 | 8) => Ok(Dtype::Int(width)),
            ("f", 4) => Ok(Dtype::F32),
            ("f", 8) => Ok(Dtype::F64),
            ("U", n) if n > 0 => Ok(Dtype::Str(n)),
            _ => Err(format!("element type {descr} is not supported (bool, integers, float32, float64 or fixed-width strings are)")),
        }
    }
}

/// One array: its element type, shape and little-endian C-order bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Npy {
    /// The element type.
    pub dtype: Dtype,
    /// The shape (empty for a 0-d array).
    pub shape: Vec<usize>,
    /// `shape.iter().product() * dtype.size()` bytes.
    pub data: Vec<u8>,
}

impl Npy {
    /// A `float32` array.
    ///
    /// # Panics
    /// If `values` does not have `shape`'s number of elements.
    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> Npy {
        assert_eq!(shape.iter().product::<usize>(), values.len(), "shape");
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Npy {
            dtype: Dtype::F32,
            shape,
            data,
        }
    }

    /// A 0-d string array (`np.load(f)[name].item()` gives the text back).
    pub fn text(text: &str) -> Npy {
        let mut array = Npy::strings(&[text]);
        array.shape.clear();
        array
    }

    /// A 1-d array of strings (`<U…` as wide as the longest).
    pub fn strings<S: AsRef<str>>(values: &[S]) -> Npy {
        let chars: Vec<Vec<char>> = values
            .iter()
            .map(|v| v.as_ref().chars().collect())
            .collect();
        let width = chars.iter().map(Vec::len).max().unwrap_or(0).max(1);
        Npy {
            dtype: Dtype::Str(width),
            shape: vec![values.len()],
            data: chars.iter().flat_map(|c| encode_utf32(c, width)).collect(),
        }
    }

    /// A 1-d `bool` array.
    pub fn bools(values: &[bool]) -> Npy {
        Npy {
            dtype: Dtype::Bool,
            shape: vec![values.len()],
            data: values.iter().map(|&b| u8::from(b)).collect(),
        }
    }

    /// Number of elements.
    pub fn elements(&self) -> usize {
        self.shape.iter().product()
    }

    /// Length of the first axis (1 for a 0-d array).
    pub fn rows(&self) -> usize {
        self.shape.first().copied().unwrap_or(1)
    }

    /// The elements as `f64` (numbers and booleans; `Err` names the type for strings).
    pub fn to_f64(&self) -> std::result::Result<Vec<f64>, String> {
        let n = self.dtype.size();
        let chunks = self.data.chunks_exact(n);
        let le = |c: &[u8]| {
            let mut b = [0u8; 8];
            b[..n].copy_from_slice(c);
            b
        };
        Ok(match self.dtype {
            Dtype::Bool => chunks.map(|c| f64::from(c[0] != 0)).collect(),
            Dtype::Uint(_) => chunks.map(|c| u64::from_le_bytes(le(c)) as f64).collect(),
            Dtype::Int(_) => chunks
                .map(|c| {
                    // Sign-extend from n bytes.
                    let shift = 64 - 8 * n as u32;
                    ((i64::from_le_bytes(le(c)) << shift) >> shift) as f64
                })
                .collect(),
            Dtype::F32 => chunks
                .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
                .collect(),
            Dtype::F64 => chunks
                .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect(),
            Dtype::Str(_) => return Err("holds strings, not numbers".into()),
        })
    }

    /// The elements as text (strings only; NumPy pads each with NULs, which are dropped).
    pub fn to_strings(&self) -> std::result::Result<Vec<String>, String> {
        let Dtype::Str(width) = self.dtype else {
            return Err(format!("holds {}, not strings", self.dtype.descr()));
        };
        self.data
            .chunks_exact(4 * width)
            .map(|c| {
                c.chunks_exact(4)
                    .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
                    .take_while(|&u| u != 0)
                    .map(|u| {
                        char::from_u32(u)
                            .ok_or_else(|| format!("holds an invalid character U+{u:X}"))
                    })
                    .collect()
            })
            .collect()
    }

    /// The `.npy` file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = header_bytes(self.dtype, &self.shape);
        out.extend_from_slice(&self.data);
        out
    }
}

fn encode_utf32(chars: &[char], width: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 * width);
    for c in chars {
        out.extend_from_slice(&(*c as u32).to_le_bytes());
    }
    out.resize(4 * width, 0);
    out
}

/// A `.npy` header (format 1.0, padded to 64 bytes as NumPy does).
fn header_bytes(dtype: Dtype, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut dict = format!(
        "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
        dtype.descr()
    );
    let total = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - total % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Parses the header dictionary of a `.npy` entry.
fn parse_header(dict: &str) -> std::result::Result<(Dtype, Vec<usize>), String> {
    let value = |key: &str| -> std::result::Result<&str, String> {
        let at = dict
            .find(&format!("'{key}'"))
            .ok_or_else(|| format!("header has no '{key}'"))?;
        let rest = dict[at + key.len() + 2..].trim_start();
        Ok(rest.strip_prefix(':').unwrap_or(rest).trim_start())
    };
    let descr = value("descr")?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|d| d.split('\'').next())
        .ok_or("a structured element type (a record array) is not supported; save each field as its own array")?;
    let dtype = Dtype::parse(descr)?;
    if value("fortran_order")?.starts_with("True") {
        return Err("Fortran order is not supported; save np.ascontiguousarray(arr)".into());
    }
    let shape = value("shape")?;
    let inside = shape
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or("header's shape is not a tuple")?;
    let shape = inside
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>())
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|_| format!("header's shape ({inside}) is not a tuple of sizes"))?;
    Ok((dtype, shape))
}

/// Reads the `.npy` header from the start of `r`.
fn read_header(r: &mut impl Read) -> std::result::Result<(Dtype, Vec<usize>), String> {
    read_header_len(r).map(|(dtype, shape, _)| (dtype, shape))
}

/// [`read_header`], and how many bytes the header took (magic, version, length and dict).
fn read_header_len(r: &mut impl Read) -> std::result::Result<(Dtype, Vec<usize>, u64), String> {
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic)
        .map_err(|e| format!("not a .npy entry ({e})"))?;
    if &magic[..6] != b"\x93NUMPY" {
        return Err("not a .npy entry (no \\x93NUMPY magic)".into());
    }
    let (len, field) = if magic[6] == 1 {
        let mut b = [0u8; 2];
        r.read_exact(&mut b).map_err(|e| e.to_string())?;
        (u16::from_le_bytes(b) as usize, 2)
    } else {
        let mut b = [0u8; 4];
        r.read_exact(&mut b).map_err(|e| e.to_string())?;
        (u32::from_le_bytes(b) as usize, 4)
    };
    // A header is a short dict; its length field is read from the file, so bound it.
    if len > 1 << 20 {
        return Err(format!(
            "a header of {len} bytes (numpy writes a few hundred): not a .npy entry"
        ));
    }
    let mut dict = vec![0u8; len];
    r.read_exact(&mut dict)
        .map_err(|e| format!("header cut short ({e})"))?;
    let (dtype, shape) = parse_header(&String::from_utf8_lossy(&dict))?;
    Ok((dtype, shape, (8 + field + len) as u64))
}

/// An array's element type and shape, from its header.
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayInfo {
    /// The element type.
    pub dtype: Dtype,
    /// The shape.
    pub shape: Vec<usize>,
}

impl ArrayInfo {
    /// Bytes of the whole array, `None` when the shape's product overflows.
    pub fn data_bytes(&self) -> Option<usize> {
        self.shape
            .iter()
            .try_fold(self.dtype.size(), |n, &d| n.checked_mul(d))
    }

    /// Bytes of one row (everything after the first axis).
    pub fn row_bytes(&self) -> usize {
        self.shape.iter().skip(1).product::<usize>() * self.dtype.size()
    }
}

/// An `.npz` archive open for reading.
pub struct NpzReader {
    path: PathBuf,
    zip: zip::ZipArchive<BufReader<File>>,
    /// The entries' names in the archive's order.
    names: Vec<String>,
}

/// The rows of one array, read in order without loading the rest (see
/// [`NpzReader::rows`]).
pub struct RowReader<'a> {
    path: &'a Path,
    name: String,
    reader: zip::read::ZipFile<'a>,
    info: ArrayInfo,
    left: usize,
}

impl RowReader<'_> {
    /// The array's type and shape.
    pub fn info(&self) -> &ArrayInfo {
        &self.info
    }

    /// The next `n` rows' bytes (an error if fewer are left).
    pub fn next_rows(&mut self, n: usize) -> Result<Vec<u8>> {
        if n > self.left {
            return Err(self.malformed(format!("{n} more rows asked for, {} left", self.left)));
        }
        // Grown as the data arrives (from at most 64 MiB up front), so an archive whose
        // directory claims more than it holds fails at its end, not at the allocation.
        let want = n * self.info.row_bytes();
        let mut buf = Vec::with_capacity(want.min(64 << 20));
        let got = (&mut self.reader)
            .take(want as u64)
            .read_to_end(&mut buf)
            .map_err(|e| self.malformed(format!("data cannot be read ({e})")))?;
        if got < want {
            return Err(self.malformed(format!("data cut short ({got} of {want} bytes)")));
        }
        self.left -= n;
        Ok(buf)
    }

    /// Reads past the next `n` rows without keeping them (an error if fewer are left).
    pub fn skip_rows(&mut self, n: usize) -> Result<()> {
        if n > self.left {
            return Err(self.malformed(format!("{n} more rows asked for, {} left", self.left)));
        }
        let want = (n * self.info.row_bytes()) as u64;
        let got = std::io::copy(&mut (&mut self.reader).take(want), &mut std::io::sink())
            .map_err(|e| self.malformed(format!("data cannot be read ({e})")))?;
        if got < want {
            return Err(self.malformed(format!("data cut short ({got} of {want} bytes)")));
        }
        self.left -= n;
        Ok(())
    }

    fn malformed(&self, reason: String) -> Error {
        malformed(self.path, &self.name, reason)
    }
}

fn malformed(path: &Path, name: &str, reason: impl std::fmt::Display) -> Error {
    Error::Malformed {
        path: path.to_path_buf(),
        line: None,
        reason: format!("array '{name}': {reason}"),
    }
}

impl NpzReader {
    /// Opens `path` (a zip of `.npy` files, as `np.savez` writes).
    pub fn open(path: &Path) -> Result<NpzReader> {
        let file = File::open(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let zip = zip::ZipArchive::new(BufReader::new(file)).map_err(|e| Error::Malformed {
            path: path.to_path_buf(),
            line: None,
            reason: format!(
                "not an .npz archive ({e}); save it with np.savez or np.savez_compressed"
            ),
        })?;
        let mut zip = zip;
        let names = (0..zip.len())
            .map(|i| {
                let name = zip.by_index_raw(i).map(|f| f.name().to_string());
                name.map_err(|e| Error::Malformed {
                    path: path.to_path_buf(),
                    line: None,
                    reason: format!("entry {i} cannot be read ({e})"),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(NpzReader {
            path: path.to_path_buf(),
            zip,
            names,
        })
    }

    /// The archive's file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The arrays' names (without `.npy`), in the archive's order.
    pub fn names(&self) -> Vec<String> {
        self.names
            .iter()
            .map(|n| n.strip_suffix(".npy").unwrap_or(n).to_string())
            .collect()
    }

    /// Whether the archive has an array `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.names.iter().any(|n| *n == format!("{name}.npy"))
    }

    fn entry(&mut self, name: &str) -> Result<zip::read::ZipFile<'_>> {
        let path = self.path.clone();
        self.zip
            .by_name(&format!("{name}.npy"))
            .map_err(|e| malformed(&path, name, format!("cannot be read ({e})")))
    }

    /// An array's type and shape (reads only its header).
    pub fn info(&mut self, name: &str) -> Result<ArrayInfo> {
        let path = self.path.clone();
        let mut entry = self.entry(name)?;
        let (dtype, shape) = read_header(&mut entry).map_err(|e| malformed(&path, name, e))?;
        Ok(ArrayInfo { dtype, shape })
    }

    /// Reads the array `name` whole.
    pub fn read(&mut self, name: &str) -> Result<Npy> {
        let mut rows = self.rows(name)?;
        let n = rows.left;
        let info = rows.info.clone();
        let data = rows.next_rows(n)?;
        Ok(Npy {
            dtype: info.dtype,
            shape: info.shape,
            data,
        })
    }

    /// The rows of the array `name`, to read in order (0-d arrays have one row).
    pub fn rows(&mut self, name: &str) -> Result<RowReader<'_>> {
        let path = self.path.as_path();
        let mut reader = self
            .zip
            .by_name(&format!("{name}.npy"))
            .map_err(|e| malformed(path, name, format!("cannot be read ({e})")))?;
        let (dtype, shape, header) =
            read_header_len(&mut reader).map_err(|e| malformed(path, name, e))?;
        let info = ArrayInfo { dtype, shape };
        // The header's shape against the bytes the entry holds (its size in the archive's
        // directory), before anything of that size is allocated: a header may claim any shape.
        let holds = reader.size().saturating_sub(header);
        match info.data_bytes() {
            Some(n) if n as u64 == holds => {}
            claimed => {
                let claimed = claimed.map_or("more than fit in memory".to_string(), |n| {
                    format!("{n} bytes")
                });
                return Err(malformed(
                    path,
                    name,
                    format!(
                        "its header says shape {:?} of {} ({claimed}) but the entry holds {holds} bytes of data: a damaged or hand-edited file; save it again with np.savez",
                        info.shape, info.dtype.descr()
                    ),
                ));
            }
        }
        let left = info.shape.first().copied().unwrap_or(1);
        Ok(RowReader {
            path,
            name: name.to_string(),
            reader,
            info,
            left,
        })
    }
}

/// An `.npz` archive to write: new arrays, and arrays copied from another archive as they are
/// stored there (compressed or not, without decoding). [`NpzWriter::write`] writes it
/// atomically.
#[derive(Default)]
pub struct NpzWriter {
    entries: Vec<(String, Entry)>,
}

enum Entry {
    New(Npy),
    Copy(String),
}

impl NpzWriter {
    /// An empty archive.
    pub fn new() -> NpzWriter {
        NpzWriter::default()
    }

    /// Adds a new array (replacing an earlier entry of that name).
    pub fn add(&mut self, name: &str, array: Npy) {
        self.put(name, Entry::New(array));
    }

    /// Copies the source archive's array `from` as `name` (see [`NpzWriter::write`]).
    pub fn copy(&mut self, name: &str, from: &str) {
        self.put(name, Entry::Copy(from.to_string()));
    }

    fn put(&mut self, name: &str, entry: Entry) {
        self.entries.retain(|(n, _)| n != name);
        self.entries.push((name.to_string(), entry));
    }

    /// Writes the archive to `path` through a temporary file beside it; the copied arrays
    /// come from `source` (which may be `path` itself: it is read before the rename).
    /// New arrays are stored uncompressed, as `np.savez` does.
    pub fn write(self, path: &Path, mut source: Option<&mut NpzReader>) -> Result<()> {
        vita_artifacts::write_atomic_with(path, |tmp| {
            let mut zip = zip::ZipWriter::new(File::create(tmp)?);
            let stored = |bytes: usize| {
                zip::write::FileOptions::default()
                    .compression_method(zip::CompressionMethod::Stored)
                    .large_file(bytes >= u32::MAX as usize - 1024)
            };
            for (name, entry) in &self.entries {
                let file = format!("{name}.npy");
                match entry {
                    Entry::New(array) => {
                        let bytes = array.to_bytes();
                        zip.start_file(file, stored(bytes.len()))
                            .map_err(std::io::Error::other)?;
                        zip.write_all(&bytes)?;
                    }
                    Entry::Copy(from) => {
                        let src = source.as_deref_mut().ok_or_else(|| {
                            std::io::Error::other(format!(
                                "copy of '{from}' without a source archive"
                            ))
                        })?;
                        let entry = src
                            .zip
                            .by_name(&format!("{from}.npy"))
                            .map_err(std::io::Error::other)?;
                        zip.raw_copy_file_rename(entry, file)
                            .map_err(std::io::Error::other)?;
                    }
                }
            }
            zip.finish().map_err(std::io::Error::other)?;
            Ok(())
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headers_round_trip_and_parse_numpy_spellings() {
        for (dtype, shape) in [
            (Dtype::F32, vec![3, 4]),
            (Dtype::Bool, vec![7]),
            (Dtype::Str(12), vec![]),
            (Dtype::Uint(1), vec![2, 64, 64, 3]),
            (Dtype::Int(8), vec![0]),
        ] {
            let bytes = header_bytes(dtype, &shape);
            assert_eq!(bytes.len() % 64, 0);
            assert_eq!(read_header(&mut bytes.as_slice()).unwrap(), (dtype, shape));
        }
        assert_eq!(
            parse_header("{'descr': '|b1', 'fortran_order': False, 'shape': (5,), }").unwrap(),
            (Dtype::Bool, vec![5])
        );
        assert_eq!(
            parse_header("{'shape': (2L, 3L), 'fortran_order': False, 'descr': '<i4'}").unwrap(),
            (Dtype::Int(4), vec![2, 3])
        );
        let err = parse_header("{'descr': '>f4', 'fortran_order': False, 'shape': (2,), }");
        assert!(err.unwrap_err().contains("big-endian"));
        let err = parse_header("{'descr': '<f4', 'fortran_order': True, 'shape': (2,), }");
        assert!(err.unwrap_err().contains("Fortran"));
        let err =
            parse_header("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (2,), }");
        assert!(err.unwrap_err().contains("structured"));
        assert!(Dtype::parse("<c8").unwrap_err().contains("not supported"));
        // Found by the fuzz test: a multi-byte first character.
        assert!(Dtype::parse("é4").unwrap_err().contains("not supported"));
        assert!(Dtype::parse("<é").unwrap_err().contains("not supported"));
    }

    #[test]
    fn values_decode_by_type() {
        let ints = Npy {
            dtype: Dtype::Int(2),
            shape: vec![3],
            data: [-2i16, 0, 300]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        };
        assert_eq!(ints.to_f64().unwrap(), vec![-2.0, 0.0, 300.0]);
        let bools = Npy::bools(&[false, true, false]);
        assert_eq!(bools.to_f64().unwrap(), vec![0.0, 1.0, 0.0]);
        let text = Npy {
            dtype: Dtype::Str(5),
            shape: vec![2],
            data: [
                encode_utf32(&['o', 'p', 'e', 'n'], 5),
                encode_utf32(&['é'], 5),
            ]
            .concat(),
        };
        assert_eq!(text.to_strings().unwrap(), vec!["open", "é"]);
        assert!(text.to_f64().is_err());
        assert!(bools.to_strings().is_err());
    }

    /// A header may claim any shape: a claim the entry's bytes do not back is refused by
    /// name before anything of its size is allocated (an 8 KB file claiming 420 GB).
    #[test]
    fn a_header_claiming_more_than_the_entry_holds_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bomb.npz");
        let npy = |shape: &[usize], data: &[u8]| {
            let mut bytes = header_bytes(Dtype::Uint(1), shape);
            bytes.extend_from_slice(data);
            bytes
        };
        let write = |entries: &[(&str, Vec<u8>)]| {
            let mut zip = zip::ZipWriter::new(File::create(&path).unwrap());
            for (name, bytes) in entries {
                zip.start_file(format!("{name}.npy"), zip::write::FileOptions::default())
                    .unwrap();
                std::io::Write::write_all(&mut zip, bytes).unwrap();
            }
            zip.finish().unwrap();
        };
        write(&[
            ("frames", npy(&[37, 100_000, 100_000, 3], &[0u8; 8192])),
            ("huge", npy(&[usize::MAX / 2, 4], &[])),
            ("short", npy(&[2, 3], &[1, 2, 3, 4, 5])),
            ("ok", npy(&[2, 3], &[1, 2, 3, 4, 5, 6])),
        ]);
        let mut r = NpzReader::open(&path).unwrap();
        // The header alone reads, as it is.
        assert_eq!(
            r.info("frames").unwrap().shape,
            vec![37, 100_000, 100_000, 3]
        );
        for (name, says) in [
            ("frames", "1110000000000 bytes"),
            ("huge", "more than fit in memory"),
            ("short", "6 bytes"),
        ] {
            let err = r.read(name).unwrap_err().to_string();
            assert!(
                err.contains(&format!("'{name}'"))
                    && err.contains(says)
                    && err.contains("np.savez"),
                "{err}"
            );
        }
        assert_eq!(r.read("ok").unwrap().data, vec![1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn archives_stream_rows_and_copy_entries_through() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.npz");
        let frames: Vec<f32> = (0..24).map(|v| v as f32).collect();
        let mut w = NpzWriter::new();
        w.add("frames", Npy::from_f32(vec![4, 2, 3], &frames));
        w.add("task", Npy::text("stack the red block"));
        w.write(&a, None).unwrap();
        let mut r = NpzReader::open(&a).unwrap();
        assert_eq!(r.names(), vec!["frames", "task"]);
        assert_eq!(r.info("frames").unwrap().row_bytes(), 24);
        let mut rows = r.rows("frames").unwrap();
        let first = rows.next_rows(1).unwrap();
        assert_eq!(first.len(), 24);
        assert_eq!(rows.next_rows(3).unwrap().len(), 72);
        assert!(rows
            .next_rows(1)
            .unwrap_err()
            .to_string()
            .contains("'frames'"));
        drop(rows);
        // Copy one through under a new name, add another, overwrite the archive itself.
        let mut w = NpzWriter::new();
        w.copy("frames_env", "frames");
        w.add("task", Npy::text("x"));
        w.write(&a, Some(&mut r)).unwrap();
        let mut r = NpzReader::open(&a).unwrap();
        assert_eq!(r.names(), vec!["frames_env", "task"]);
        assert_eq!(r.read("frames_env").unwrap().to_f64().unwrap()[23], 23.0);
        assert!(r.read("nope").unwrap_err().to_string().contains("'nope'"));
        std::fs::write(&a, b"not a zip").unwrap();
        let err = NpzReader::open(&a).err().unwrap().to_string();
        assert!(err.contains("not an .npz archive"), "{err}");
    }
}
