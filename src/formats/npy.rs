//! Minimal NumPy `.npy` (format 1.0/2.0) reader and writer for f64 arrays.
//!
//! Written arrays are little-endian `<f8`, C order. The reader accepts `<f8`, `>f8`, `<f4`,
//! `<i8`, `<i4` in C or Fortran order and returns C-order f64 data.

use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum NpyError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a valid .npy file: {message}")]
    Format { path: PathBuf, message: String },
}

/// Write `data` (C order) with `shape` as a `<f8` `.npy` file.
pub fn write_npy(path: &Path, shape: &[usize], data: &[f64]) -> Result<(), NpyError> {
    let io = |source| NpyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let shape_str = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_str}, }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut buf = Vec::with_capacity(10 + header.len() + 8 * data.len());
    buf.extend_from_slice(b"\x93NUMPY\x01\x00");
    buf.extend_from_slice(&(header.len() as u16).to_le_bytes());
    buf.extend_from_slice(header.as_bytes());
    for x in data {
        buf.extend_from_slice(&x.to_le_bytes());
    }
    let tmp = path.with_extension("npy.tmp");
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(&buf).map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)
}

/// Write a faer matrix as a 2-D C-order `.npy`.
pub fn write_npy_mat(path: &Path, m: faer::MatRef<'_, f64>) -> Result<(), NpyError> {
    let mut data = Vec::with_capacity(m.nrows() * m.ncols());
    for i in 0..m.nrows() {
        for j in 0..m.ncols() {
            data.push(m[(i, j)]);
        }
    }
    write_npy(path, &[m.nrows(), m.ncols()], &data)
}

/// Read an `.npy` file: `(shape, data in C order)`.
pub fn read_npy(path: &Path) -> Result<(Vec<usize>, Vec<f64>), NpyError> {
    let bytes = std::fs::read(path).map_err(|source| NpyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_npy(&bytes).map_err(|message| NpyError::Format {
        path: path.to_path_buf(),
        message,
    })
}

/// Read a 2-D `.npy` file as a faer matrix.
pub fn read_npy_mat(path: &Path) -> Result<faer::Mat<f64>, NpyError> {
    let (shape, data) = read_npy(path)?;
    if shape.len() != 2 {
        return Err(NpyError::Format {
            path: path.to_path_buf(),
            message: format!("expected a 2-D array, found shape {shape:?}"),
        });
    }
    let (r, c) = (shape[0], shape[1]);
    Ok(faer::Mat::from_fn(r, c, |i, j| data[i * c + j]))
}

/// Parse `.npy` bytes.
pub fn parse_npy(bytes: &[u8]) -> Result<(Vec<usize>, Vec<f64>), String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("missing \\x93NUMPY magic".into());
    }
    let major = bytes[6];
    let (hlen, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header".into());
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(format!("unsupported format version {v}")),
    };
    let header = bytes.get(start..start + hlen).ok_or("truncated header")?;
    let header = std::str::from_utf8(header).map_err(|_| "header is not text")?;
    let field = |key: &str| -> Result<&str, String> {
        let k = header
            .find(&format!("'{key}'"))
            .ok_or(format!("header lacks '{key}'"))?;
        let rest = &header[k + key.len() + 2..];
        let colon = rest.find(':').ok_or("malformed header")?;
        Ok(rest[colon + 1..].trim_start())
    };
    let descr_s = field("descr")?;
    let descr = descr_s
        .trim_start_matches('\'')
        .split('\'')
        .next()
        .unwrap_or("");
    let fortran = field("fortran_order")?.starts_with("True");
    // `(d0, d1, ...)`; sliced by `strip_prefix` / `split_once`, never by a byte index (a
    // header with `'shape': )` or a multibyte character used to panic here).
    let inner = field("shape")?
        .strip_prefix('(')
        .and_then(|r| r.split_once(')'))
        .map(|(inner, _)| inner)
        .ok_or("malformed shape: expected (d0, d1, ...)")?;
    let shape: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape entry {s:?}"))
        })
        .collect::<Result<_, _>>()?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &b| a.checked_mul(b))
        .ok_or("shape overflows")?;
    let body = &bytes[start + hlen..];
    let width = match descr {
        "<f8" | ">f8" | "<i8" => 8,
        "<f4" | "<i4" => 4,
        d => return Err(format!("unsupported dtype {d:?} (use float64)")),
    };
    if body.len() < count.saturating_mul(width) {
        return Err(format!(
            "data truncated: shape {shape:?} needs {} bytes, file has {}",
            count.saturating_mul(width),
            body.len()
        ));
    }
    let mut data: Vec<f64> = (0..count)
        .map(|i| {
            let b = &body[i * width..(i + 1) * width];
            match descr {
                "<f8" => f64::from_le_bytes(b.try_into().unwrap_or([0; 8])),
                ">f8" => f64::from_be_bytes(b.try_into().unwrap_or([0; 8])),
                "<i8" => i64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as f64,
                "<f4" => f32::from_le_bytes(b.try_into().unwrap_or([0; 4])) as f64,
                _ => i32::from_le_bytes(b.try_into().unwrap_or([0; 4])) as f64,
            }
        })
        .collect();
    if fortran && shape.len() == 2 {
        let (r, c) = (shape[0], shape[1]);
        let mut cd = vec![0.0; count];
        for i in 0..r {
            for j in 0..c {
                cd[i * c + j] = data[j * r + i];
            }
        }
        data = cd;
    }
    Ok((shape, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A v1 `.npy` file with header dictionary `dict` and body `body`.
    fn npy(dict: &str, body: &[u8]) -> Vec<u8> {
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        b.extend_from_slice(dict.as_bytes());
        b.extend_from_slice(body);
        b
    }

    /// Malformed shapes and sizes are errors, never panics (found by `fuzz/` target `npy`,
    /// kept in tests/fuzz_regressions/npy/).
    #[test]
    fn malformed_shapes_and_huge_sizes_are_errors() {
        let d =
            |shape: &str| format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
        for shape in [")2,)", "é)", "(2,", "2"] {
            let e = parse_npy(&npy(&d(shape), &[0; 16])).unwrap_err();
            assert!(e.starts_with("malformed shape"), "{shape}: {e}");
        }
        let e = parse_npy(&npy(&d("(4611686018427387904,)"), &[0; 16])).unwrap_err();
        assert!(e.starts_with("data truncated"), "{e}");
        let (shape, data) = parse_npy(&npy(&d("(2,)"), &[0; 16])).unwrap();
        assert_eq!((shape, data), (vec![2], vec![0.0, 0.0]));
    }

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let m = faer::Mat::from_fn(3, 4, |i, j| (i * 10 + j) as f64 + 0.5);
        write_npy_mat(&p, m.as_ref()).unwrap();
        let r = read_npy_mat(&p).unwrap();
        assert_eq!(r, m);
        let (s, d) = read_npy(&p).unwrap();
        assert_eq!(s, vec![3, 4]);
        assert_eq!(d[5], 11.5);
    }

    #[test]
    fn rejects_garbage() {
        assert!(parse_npy(b"hello world, not numpy").is_err());
    }
}
