//! The compact binary form of a job's result (`GET /v1/jobs/{id}/result?format=bin`), what the
//! web viewer loads: both cleaned meshes and every map as little-endian typed arrays, the rest
//! of the result as JSON.
//!
//! Layout (all integers little-endian):
//! ```text
//! bytes 0..4    magic "FMRB"
//! bytes 4..8    u32 format version (1)
//! bytes 8..12   u32 H, the header length in bytes (a multiple of 4)
//! bytes 12..12+H  the header: UTF-8 JSON padded with spaces
//! then          the arrays, back to back; each is a multiple of 4 bytes long
//! ```
//! The header is `{"version": 1, "arrays": {NAME: {"dtype": "f32"|"u32", "shape": [..],
//! "offset": BYTES}}, "result": {...}}`: `offset` counts from the end of the header, `result` is
//! the result JSON without the arrays listed here (`map`, `initial_map`, `flow_map`,
//! `baseline`, `metrics.per_point_error`), so it keeps the metrics' curves, the objective, the
//! timings and the warnings. Arrays (n = source vertices, f = faces, P = evaluated pairs):
//! `source_vertices` f32 [n_N, 3], `source_faces` u32 [f_N, 3], `target_vertices` f32
//! [n_M, 3], `target_faces` u32 [f_M, 3]; for each map `final` (the result's `map`), `flow`,
//! `initial`: `{map}_face` u32 [n_N] and `{map}_bary` f32 [n_N, 3]; `nn_vertex` u32 [n_N]; with
//! a ground truth, `error_source` u32 [P] and `error_{final,flow,initial,nn}` f32 [P] (the
//! normalised geodesic error of each map at the pair whose source vertex is `error_source[j]`).

use crate::mesh::Mesh;
use serde_json::{Map, Value, json};

/// Version written in bytes 4..8.
pub const VERSION: u32 = 1;

/// Why a stored result cannot be encoded (a result of another version, or meshes that do not
/// match it). Each names the field.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("result field {field}: {reason}")]
    Field { field: String, reason: String },
}

fn field_err(field: &str, reason: impl Into<String>) -> EncodeError {
    EncodeError::Field {
        field: field.to_string(),
        reason: reason.into(),
    }
}

/// One typed array of the body.
enum Array {
    F32(Vec<f32>),
    U32(Vec<u32>),
}

struct Writer {
    arrays: Map<String, Value>,
    body: Vec<u8>,
}

impl Writer {
    fn push(&mut self, name: &str, shape: &[usize], a: Array) {
        let (dtype, bytes): (&str, Vec<u8>) = match a {
            Array::F32(v) => ("f32", v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            Array::U32(v) => ("u32", v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        };
        self.arrays.insert(
            name.to_string(),
            json!({"dtype": dtype, "shape": shape, "offset": self.body.len()}),
        );
        self.body.extend_from_slice(&bytes);
    }
}

fn u32s(v: &Value, field: &str, len: usize, bound: usize) -> Result<Vec<u32>, EncodeError> {
    let a = v
        .as_array()
        .ok_or_else(|| field_err(field, "not an array"))?;
    if a.len() != len {
        return Err(field_err(
            field,
            format!("{} entries, expected {len}", a.len()),
        ));
    }
    a.iter()
        .enumerate()
        .map(|(i, x)| match x.as_u64() {
            Some(u) if (u as usize) < bound => Ok(u as u32),
            _ => Err(field_err(
                field,
                format!("entry {i} = {x} is not an index below {bound}"),
            )),
        })
        .collect()
}

fn f32s(v: &Value, field: &str, len: usize, width: usize) -> Result<Vec<f32>, EncodeError> {
    let a = v
        .as_array()
        .ok_or_else(|| field_err(field, "not an array"))?;
    if a.len() != len {
        return Err(field_err(
            field,
            format!("{} entries, expected {len}", a.len()),
        ));
    }
    let mut out = Vec::with_capacity(len * width);
    for (i, x) in a.iter().enumerate() {
        let row: Vec<&Value> = if width == 1 {
            vec![x]
        } else {
            match x.as_array() {
                Some(r) if r.len() == width => r.iter().collect(),
                _ => {
                    return Err(field_err(
                        field,
                        format!("entry {i} is not {width} numbers"),
                    ));
                }
            }
        };
        for y in row {
            let y = y
                .as_f64()
                .ok_or_else(|| field_err(field, format!("entry {i} is not a number")))?;
            out.push(y as f32);
        }
    }
    Ok(out)
}

fn mesh_arrays(w: &mut Writer, name: &str, m: &Mesh) {
    let v: Vec<f32> = m.vertices.iter().flatten().map(|&x| x as f32).collect();
    let f: Vec<u32> = m.faces.iter().flatten().copied().collect();
    w.push(
        &format!("{name}_vertices"),
        &[m.n_vertices(), 3],
        Array::F32(v),
    );
    w.push(&format!("{name}_faces"), &[m.n_faces(), 3], Array::U32(f));
}

/// Encode the stored result JSON `result` of a job with its cleaned meshes (the layout above).
pub fn encode(result: &Value, source: &Mesh, target: &Mesh) -> Result<Vec<u8>, EncodeError> {
    let (n, fm, nm) = (source.n_vertices(), target.n_faces(), target.n_vertices());
    let mut w = Writer {
        arrays: Map::new(),
        body: Vec::new(),
    };
    mesh_arrays(&mut w, "source", source);
    mesh_arrays(&mut w, "target", target);
    for (name, key) in [
        ("final", "map"),
        ("flow", "flow_map"),
        ("initial", "initial_map"),
    ] {
        let face = u32s(&result[key]["face"], &format!("{key}.face"), n, fm)?;
        let bary = f32s(&result[key]["bary"], &format!("{key}.bary"), n, 3)?;
        w.push(&format!("{name}_face"), &[n], Array::U32(face));
        w.push(&format!("{name}_bary"), &[n, 3], Array::F32(bary));
    }
    let nn = u32s(
        &result["baseline"]["nn"]["vertex"],
        "baseline.nn.vertex",
        n,
        nm,
    )?;
    w.push("nn_vertex", &[n], Array::U32(nn));
    let per_point = &result["metrics"]["per_point_error"];
    if per_point.is_object() {
        let f = "metrics.per_point_error";
        let len = per_point["source"].as_array().map_or(0, |a| a.len());
        let src = u32s(&per_point["source"], &format!("{f}.source"), len, n)?;
        w.push("error_source", &[len], Array::U32(src));
        // The final map is the refined one when the refinement ran, else the flowed one.
        let final_key = if per_point["refine"].is_array() {
            "refine"
        } else {
            "flow"
        };
        for (name, key) in [
            ("final", final_key),
            ("flow", "flow"),
            ("initial", "initial"),
            ("nn", "nn"),
        ] {
            let e = f32s(&per_point[key], &format!("{f}.{key}"), len, 1)?;
            w.push(&format!("error_{name}"), &[len], Array::F32(e));
        }
    }
    let mut rest = result.clone();
    if let Some(o) = rest.as_object_mut() {
        for k in ["map", "initial_map", "flow_map", "baseline"] {
            o.remove(k);
        }
    }
    if let Some(m) = rest.get_mut("metrics").and_then(|m| m.as_object_mut()) {
        m.remove("per_point_error");
    }
    let header = json!({"version": VERSION, "arrays": w.arrays, "result": rest});
    let mut h = serde_json::to_vec(&header).map_err(|e| field_err("header", e.to_string()))?;
    while h.len() % 4 != 0 {
        h.push(b' ');
    }
    let mut out = Vec::with_capacity(12 + h.len() + w.body.len());
    out.extend_from_slice(b"FMRB");
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&(h.len() as u32).to_le_bytes());
    out.extend_from_slice(&h);
    out.extend_from_slice(&w.body);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::generate::icosphere;

    /// A decoder written from the layout above, independent of [`encode`]'s writer.
    fn decode(b: &[u8]) -> (Value, Vec<u8>) {
        assert_eq!(&b[0..4], b"FMRB");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 1);
        let h = u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize;
        assert_eq!(h % 4, 0);
        let header: Value = serde_json::from_slice(&b[12..12 + h]).unwrap();
        (header, b[12 + h..].to_vec())
    }

    /// Array `name` of the body as little-endian 4-byte values of `dtype`.
    fn array<T>(
        header: &Value,
        body: &[u8],
        name: &str,
        dtype: &str,
        le: fn([u8; 4]) -> T,
    ) -> Vec<T> {
        let a = &header["arrays"][name];
        assert_eq!(a["dtype"], dtype);
        let len: usize = a["shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as usize)
            .product();
        let o = a["offset"].as_u64().unwrap() as usize;
        body[o..o + 4 * len]
            .chunks(4)
            .map(|c| le(c.try_into().unwrap()))
            .collect()
    }

    fn array_f32(header: &Value, body: &[u8], name: &str) -> Vec<f32> {
        array(header, body, name, "f32", f32::from_le_bytes)
    }

    fn array_u32(header: &Value, body: &[u8], name: &str) -> Vec<u32> {
        array(header, body, name, "u32", u32::from_le_bytes)
    }

    fn result_of(m: &Mesh, with_errors: bool) -> Value {
        let n = m.n_vertices();
        let face: Vec<u32> = (0..n as u32).map(|i| i % m.n_faces() as u32).collect();
        let bary = vec![[0.5, 0.25, 0.25]; n];
        let mut r = json!({
            "source": {"vertices": n}, "options": {"k": 10},
            "map": {"face": face, "bary": bary, "vertex": (0..n).collect::<Vec<_>>()},
            "initial_map": {"face": face, "bary": bary},
            "flow_map": {"face": face, "bary": bary},
            "baseline": {"nn": {"vertex": (0..n).rev().collect::<Vec<_>>()}},
            "metrics": {"flow": {"distortion": {"t": [0.0, 1.0], "r": [0.0, 1.5]}}},
            "warnings": ["w"],
        });
        if with_errors {
            r["metrics"]["per_point_error"] = json!({
                "source": [0, 3, 7], "flow": [0.1, 0.2, 0.3], "initial": [1.0, 2.0, 3.0],
                "nn": [0.0, 0.5, 0.25], "refine": [0.01, 0.02, 0.03]});
        }
        r
    }

    #[test]
    fn arrays_round_trip_and_the_rest_is_the_header() {
        let m = icosphere(1);
        let r = result_of(&m, true);
        let b = encode(&r, &m, &m).unwrap();
        let (h, body) = decode(&b);
        let v = array_f32(&h, &body, "source_vertices");
        assert_eq!(v.len(), 3 * m.n_vertices());
        for (i, p) in m.vertices.iter().enumerate() {
            for c in 0..3 {
                assert_eq!(v[3 * i + c], p[c] as f32);
            }
        }
        let f = array_u32(&h, &body, "target_faces");
        assert_eq!(f, m.faces.iter().flatten().copied().collect::<Vec<_>>());
        let face = array_u32(&h, &body, "flow_face");
        assert_eq!(face[5], 5 % m.n_faces() as u32);
        assert_eq!(
            &array_f32(&h, &body, "initial_bary")[0..3],
            &[0.5, 0.25, 0.25]
        );
        let nn = array_u32(&h, &body, "nn_vertex");
        assert_eq!(nn[0] as usize, m.n_vertices() - 1);
        assert_eq!(array_u32(&h, &body, "error_source"), vec![0, 3, 7]);
        // The final map is the refined one.
        assert_eq!(array_f32(&h, &body, "error_final"), vec![0.01, 0.02, 0.03]);
        assert_eq!(array_f32(&h, &body, "error_initial"), vec![1.0, 2.0, 3.0]);
        // The header keeps the small parts and drops the arrays.
        assert_eq!(h["result"]["warnings"][0], "w");
        assert_eq!(h["result"]["metrics"]["flow"]["distortion"]["r"][1], 1.5);
        assert!(h["result"].get("map").is_none());
        assert!(h["result"]["metrics"].get("per_point_error").is_none());
        // The arrays tile the body.
        let total: u64 = h["arrays"]
            .as_object()
            .unwrap()
            .values()
            .map(|a| {
                4 * a["shape"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_u64().unwrap())
                    .product::<u64>()
            })
            .sum();
        assert_eq!(total as usize, body.len());
    }

    #[test]
    fn without_ground_truth_no_error_arrays() {
        let m = icosphere(1);
        let (h, _) = decode(&encode(&result_of(&m, false), &m, &m).unwrap());
        assert!(h["arrays"].get("error_source").is_none());
        assert!(h["arrays"].get("final_face").is_some());
    }

    #[test]
    fn a_result_that_does_not_fit_the_meshes_is_refused_by_field() {
        let m = icosphere(1);
        let small = icosphere(0);
        let e = encode(&result_of(&m, false), &small, &small).unwrap_err();
        assert!(e.to_string().contains("map.face"), "{e}");
        let mut r = result_of(&m, false);
        r["flow_map"]["face"][3] = json!(100000);
        let e = encode(&r, &m, &m).unwrap_err().to_string();
        assert!(e.contains("flow_map.face") && e.contains("entry 3"), "{e}");
    }
}
