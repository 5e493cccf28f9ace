//! The one checksummed eigenbasis codec: the bytes of `crate::spectral::Eigenbasis::to_bytes`
//! (format below, [`encode`]), read back by [`decode`] with every corruption an error.

use faer::{Mat, MatRef};

/// Magic bytes of a serialised eigenbasis.
pub const BASIS_MAGIC: &[u8; 8] = b"FMEIGBAS";
/// Current version of the serialised format.
pub const BASIS_FORMAT_VERSION: u32 = 1;

/// Why bytes could not be decoded as an eigenbasis.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum BasisDecodeError {
    #[error("not a flowmatch eigenbasis (bad magic bytes)")]
    BadMagic,
    #[error(
        "unsupported eigenbasis format version {found} (this build reads {BASIS_FORMAT_VERSION})"
    )]
    UnsupportedVersion { found: u32 },
    #[error("eigenbasis data truncated: {what} needs {needed} bytes, {available} left")]
    Truncated {
        what: &'static str,
        needed: usize,
        available: usize,
    },
    #[error("eigenbasis checksum mismatch (data corrupted)")]
    ChecksumMismatch,
    #[error("invalid eigenbasis data: {0}")]
    Invalid(String),
}

struct Reader<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, len: usize, what: &'static str) -> Result<&'a [u8], BasisDecodeError> {
        let available = self.b.len() - self.pos;
        if len > available {
            return Err(BasisDecodeError::Truncated {
                what,
                needed: len,
                available,
            });
        }
        let s = &self.b[self.pos..self.pos + len];
        self.pos += len;
        Ok(s)
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, BasisDecodeError> {
        let s = self.take(4, what)?;
        Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u64(&mut self, what: &'static str) -> Result<u64, BasisDecodeError> {
        let s = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Ok(u64::from_le_bytes(a))
    }
    fn f64s(&mut self, count: usize, what: &'static str) -> Result<Vec<f64>, BasisDecodeError> {
        let len = count
            .checked_mul(8)
            .ok_or_else(|| BasisDecodeError::Invalid(format!("{what}: size overflows")))?;
        let s = self.take(len, what)?;
        Ok(s.chunks_exact(8)
            .map(|c| {
                let mut a = [0u8; 8];
                a.copy_from_slice(c);
                f64::from_le_bytes(a)
            })
            .collect())
    }
    fn string(&mut self, what: &'static str) -> Result<String, BasisDecodeError> {
        let len = self.u32(what)? as usize;
        let s = self.take(len, what)?;
        String::from_utf8(s.to_vec())
            .map_err(|_| BasisDecodeError::Invalid(format!("{what} is not UTF-8")))
    }
}

/// The fields of an eigenbasis to encode (`crate::spectral::Eigenbasis` without its type, so
/// that this layer does not import the spectral one).
pub struct BasisParts<'a> {
    /// Eigenvalues (length k).
    pub evals: &'a [f64],
    /// Eigenvectors (n x k).
    pub evecs: MatRef<'a, f64>,
    /// Lumped mass diagonal (length n).
    pub mass: &'a [f64],
    pub max_residual: f64,
    pub mesh_hash: &'a str,
    pub operator: &'a str,
}

/// A decoded eigenbasis: the owned [`BasisParts`].
pub struct DecodedBasis {
    pub evals: Vec<f64>,
    pub evecs: Mat<f64>,
    pub mass: Vec<f64>,
    pub max_residual: f64,
    pub mesh_hash: String,
    pub operator: String,
}

/// Versioned binary serialisation (little endian):
/// `magic "FMEIGBAS" | version u32 | n u64 | k u64 | max_residual f64 | mesh_hash (u32 len +
/// UTF-8) | operator (u32 len + UTF-8) | evals (k f64) | mass (n f64) | evecs (n*k f64,
/// column-major) | BLAKE3 of all preceding bytes (32 bytes)`.
pub fn encode(b: &BasisParts<'_>) -> Vec<u8> {
    let (n, k) = (b.mass.len(), b.evals.len());
    let hash = b.mesh_hash.as_bytes();
    let op = b.operator.as_bytes();
    let mut out = Vec::with_capacity(80 + hash.len() + op.len() + 8 * (k + n + n * k));
    out.extend_from_slice(BASIS_MAGIC);
    out.extend_from_slice(&BASIS_FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(n as u64).to_le_bytes());
    out.extend_from_slice(&(k as u64).to_le_bytes());
    out.extend_from_slice(&b.max_residual.to_le_bytes());
    out.extend_from_slice(&(hash.len() as u32).to_le_bytes());
    out.extend_from_slice(hash);
    out.extend_from_slice(&(op.len() as u32).to_le_bytes());
    out.extend_from_slice(op);
    for x in b.evals {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for x in b.mass {
        out.extend_from_slice(&x.to_le_bytes());
    }
    for j in 0..k {
        for i in 0..n {
            out.extend_from_slice(&b.evecs[(i, j)].to_le_bytes());
        }
    }
    let sum = blake3::hash(&out);
    out.extend_from_slice(sum.as_bytes());
    out
}

/// Inverse of [`encode`]. Corrupted, truncated or foreign input is an error (never a panic);
/// sizes are checked against the input length before any allocation.
pub fn decode(bytes: &[u8]) -> Result<DecodedBasis, BasisDecodeError> {
    if bytes.len() < 8 || &bytes[..8] != BASIS_MAGIC {
        return Err(BasisDecodeError::BadMagic);
    }
    if bytes.len() < 12 + 32 {
        return Err(BasisDecodeError::Truncated {
            what: "header",
            needed: 12 + 32,
            available: bytes.len(),
        });
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != BASIS_FORMAT_VERSION {
        return Err(BasisDecodeError::UnsupportedVersion { found: version });
    }
    let (body, sum) = bytes.split_at(bytes.len() - 32);
    if blake3::hash(body).as_bytes() != sum {
        return Err(BasisDecodeError::ChecksumMismatch);
    }
    let mut r = Reader { b: body, pos: 12 };
    let n = usize::try_from(r.u64("n")?)
        .map_err(|_| BasisDecodeError::Invalid("n too large".into()))?;
    let k = usize::try_from(r.u64("k")?)
        .map_err(|_| BasisDecodeError::Invalid("k too large".into()))?;
    if k > n {
        return Err(BasisDecodeError::Invalid(format!("k = {k} > n = {n}")));
    }
    let max_residual = f64::from_bits(r.u64("max_residual")?);
    let mesh_hash = r.string("mesh_hash")?;
    let operator = r.string("operator")?;
    let evals = r.f64s(k, "evals")?;
    let mass = r.f64s(n, "mass")?;
    let nk = n
        .checked_mul(k)
        .ok_or_else(|| BasisDecodeError::Invalid("n * k overflows".into()))?;
    let flat = r.f64s(nk, "evecs")?;
    if r.pos != body.len() {
        return Err(BasisDecodeError::Invalid(format!(
            "{} trailing bytes",
            body.len() - r.pos
        )));
    }
    let evecs = Mat::from_fn(n, k, |i, j| flat[j * n + i]);
    Ok(DecodedBasis {
        evals,
        evecs,
        mass,
        max_residual,
        mesh_hash,
        operator,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        let (n, k) = (7, 3);
        let evecs = Mat::from_fn(n, k, |i, j| (i as f64 + 1.0) * 0.1 - j as f64);
        let mass: Vec<f64> = (0..n).map(|i| 0.5 + i as f64).collect();
        encode(&BasisParts {
            evals: &[0.0, 1.5, 2.25],
            evecs: evecs.as_ref(),
            mass: &mass,
            max_residual: 3.5e-12,
            mesh_hash: "ab12",
            operator: "cotan-lumped-v1",
        })
    }

    #[test]
    fn round_trip_is_exact() {
        let d = decode(&sample()).unwrap();
        assert_eq!(d.evals, [0.0, 1.5, 2.25]);
        assert_eq!(
            d.evecs,
            Mat::from_fn(7, 3, |i, j| (i as f64 + 1.0) * 0.1 - j as f64)
        );
        assert_eq!(d.mass, (0..7).map(|i| 0.5 + i as f64).collect::<Vec<_>>());
        assert_eq!(d.max_residual, 3.5e-12);
        assert_eq!(
            (d.mesh_hash.as_str(), d.operator.as_str()),
            ("ab12", "cotan-lumped-v1")
        );
    }

    #[test]
    fn corrupted_or_truncated_input_is_an_error() {
        let bytes = sample();
        // every truncation
        for len in 0..bytes.len() {
            assert!(decode(&bytes[..len]).is_err(), "len {len}");
        }
        // every single-bit flip
        for p in 0..bytes.len() {
            let mut c = bytes.clone();
            c[p] ^= 0x10;
            assert!(decode(&c).is_err(), "flip at {p}");
        }
        assert_eq!(
            decode(b"garbage!garbage!garbage!garbage!garbage!garbage!").err(),
            Some(BasisDecodeError::BadMagic)
        );
        let mut v2 = bytes.clone();
        v2[8] = 2;
        assert_eq!(
            decode(&v2).err(),
            Some(BasisDecodeError::UnsupportedVersion { found: 2 })
        );
        // a header that claims a huge size (with a valid checksum) does not allocate
        let mut huge = bytes[..bytes.len() - 32].to_vec();
        huge[12..20].copy_from_slice(&(u64::MAX / 4).to_le_bytes());
        huge[20..28].copy_from_slice(&(1u64 << 40).to_le_bytes());
        let sum = blake3::hash(&huge);
        huge.extend_from_slice(sum.as_bytes());
        assert!(matches!(
            decode(&huge),
            Err(BasisDecodeError::Truncated { .. } | BasisDecodeError::Invalid(_))
        ));
    }
}
