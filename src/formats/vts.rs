//! Vertex-index lists: `.vts` correspondence files and vertex-map files, and the
//! `--ground-truth` argument of `match` / `eval`.
//!
//! Index bases: `.vts` and `.map` files are **1-based** (one index per line, the BCICP / TOSCA /
//! FAUST tradition; the reader subtracts 1); `.json` files (an array of integers) and any other
//! text file (one index per line) are **0-based**. In memory everything is 0-based.

use crate::correspondence::GroundTruth;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum VtsError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {reason}")]
    Parse {
        path: String,
        line: usize,
        reason: String,
    },
    #[error("bad --ground-truth '{0}': expected identity, FILE or SRC.vts:TGT.vts[:TGT.sym.vts]")]
    Spec(String),
}

/// Parse a list of vertex indices (one per line; blank lines and `#` comments skipped; only the
/// first whitespace-separated field of a line is read). `one_based` subtracts 1 and refuses 0.
pub fn parse_indices(text: &str, one_based: bool, path: &str) -> Result<Vec<u32>, VtsError> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let Some(tok) = line.split_whitespace().next() else {
            continue;
        };
        if tok.starts_with('#') {
            continue;
        }
        let err = |reason: String| VtsError::Parse {
            path: path.to_string(),
            line: k + 1,
            reason,
        };
        // Accept integral floats ("12.0") written by some tools.
        let v: u64 = match tok.parse::<u64>() {
            Ok(v) => v,
            Err(_) => match tok.parse::<f64>() {
                Ok(f) if f >= 0.0 && f.fract() == 0.0 && f < u32::MAX as f64 => f as u64,
                _ => return Err(err(format!("'{tok}' is not a vertex index"))),
            },
        };
        let v = if one_based {
            v.checked_sub(1)
                .ok_or_else(|| err("index 0 in a 1-based file".into()))?
        } else {
            v
        };
        out.push(u32::try_from(v).map_err(|_| err(format!("index {v} too large")))?);
    }
    Ok(out)
}

/// Read a vertex-index file; the base follows the extension (see the module doc).
pub fn read_indices(path: &Path) -> Result<Vec<u32>, VtsError> {
    let p = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| VtsError::Io {
        path: p.clone(),
        source,
    })?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "vts" | "map" => parse_indices(&text, true, &p),
        "json" => {
            let v: Vec<u64> = serde_json::from_str(&text).map_err(|e| VtsError::Parse {
                path: p.clone(),
                line: e.line(),
                reason: e.to_string(),
            })?;
            v.into_iter()
                .enumerate()
                .map(|(i, x)| {
                    u32::try_from(x).map_err(|_| VtsError::Parse {
                        path: p.clone(),
                        line: 1,
                        reason: format!("entry {i}: index {x} too large"),
                    })
                })
                .collect()
        }
        _ => parse_indices(&text, false, &p),
    }
}

/// Parse `identity`, `FILE` (a vertex map, one target vertex per source vertex) or
/// `SRC.vts:TGT.vts[:TGT.sym.vts]` (1-based pairs) into a [`GroundTruth`].
pub fn read_ground_truth(spec: &str) -> Result<GroundTruth, VtsError> {
    if spec == "identity" {
        return Ok(GroundTruth::Identity);
    }
    let parts: Vec<&str> = spec.split(':').collect();
    match parts.as_slice() {
        [file] if !file.is_empty() => Ok(GroundTruth::VertexMap(read_indices(Path::new(file))?)),
        [s, t] | [s, t, _] => Ok(GroundTruth::Pairs {
            source: read_indices(Path::new(s))?,
            target: read_indices(Path::new(t))?,
            target_sym: match parts.get(2) {
                Some(sym) => Some(read_indices(Path::new(sym))?),
                None => None,
            },
        }),
        _ => Err(VtsError::Spec(spec.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vts_is_one_based_and_errors_name_the_line() {
        assert_eq!(
            parse_indices("1\n5\n\n3 0 0\n", true, "a.vts").unwrap(),
            vec![0, 4, 2]
        );
        assert_eq!(parse_indices("0\n5\n", false, "a.txt").unwrap(), vec![0, 5]);
        match parse_indices("2\n0\n", true, "a.vts") {
            Err(VtsError::Parse { line: 2, .. }) => {}
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            parse_indices("4\nx\n", false, "a"),
            Err(VtsError::Parse { line: 2, .. })
        ));
    }

    #[test]
    fn ground_truth_specs() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.vts");
        let b = dir.path().join("b.vts");
        let m = dir.path().join("m.json");
        std::fs::write(&a, "1\n2\n").unwrap();
        std::fs::write(&b, "3\n1\n").unwrap();
        std::fs::write(&m, "[2, 0, 1]").unwrap();
        assert_eq!(
            read_ground_truth("identity").unwrap(),
            GroundTruth::Identity
        );
        assert_eq!(
            read_ground_truth(m.to_str().unwrap()).unwrap(),
            GroundTruth::VertexMap(vec![2, 0, 1])
        );
        let spec = format!("{}:{}:{}", a.display(), b.display(), a.display());
        assert_eq!(
            read_ground_truth(&spec).unwrap(),
            GroundTruth::Pairs {
                source: vec![0, 1],
                target: vec![2, 0],
                target_sym: Some(vec![0, 1])
            }
        );
        assert!(read_ground_truth("a:b:c:d").is_err());
        assert!(read_ground_truth("/nonexistent/x.vts").is_err());
    }
}
