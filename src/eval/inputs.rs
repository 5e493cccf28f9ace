//! Inputs of a job given as files (`flowmatch match --init`, `flowmatch bim --init`): an initial
//! map parsed from text or JSON, and ids of the files as read translated to the cleaned meshes.

use crate::correspondence::InitialMap;

/// Parse an initial-map file (text or JSON), see the module doc.
pub fn parse_initial_map(text: &str, name: &str) -> Result<InitialMap, String> {
    let t = text.trim_start();
    if t.starts_with('{') {
        return serde_json::from_str::<InitialMap>(t).map_err(|e| {
            format!(
                "{name}: not a JSON initial map ({{\"vertex\": [...]}} or {{\"face\": [...], \"bary\": [...]}}): {e}"
            )
        });
    }
    let mut vertex = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let s = line.trim();
        if s.is_empty() || s.starts_with('#') {
            continue;
        }
        let v: u32 = s.parse().map_err(|_| {
            format!(
                "{name}:{}: expected a 0-based vertex id, found {s:?}",
                ln + 1
            )
        })?;
        vertex.push(v);
    }
    if vertex.is_empty() {
        return Err(format!("{name}: the initial map is empty"));
    }
    Ok(InitialMap::Vertex { vertex })
}

/// `init` (in the ids of the files as read) in the ids of the cleaned meshes: source entries of
/// removed vertices are dropped, target vertices renumbered (`old_to_new` of [`crate::mesh::validate::CleanMesh`]).
pub fn remap_initial_map(
    init: InitialMap,
    src_old_to_new: &[Option<u32>],
    tgt_old_to_new: &[Option<u32>],
    target_faces_changed: bool,
) -> Result<InitialMap, String> {
    let keep = |i: usize| src_old_to_new.get(i).copied().flatten().is_some();
    if src_old_to_new.is_empty() {
        return Ok(init);
    }
    match init {
        InitialMap::Vertex { vertex } => {
            if vertex.len() != src_old_to_new.len() {
                return Err(format!(
                    "initial map has {} entries but the source file has {} vertices",
                    vertex.len(),
                    src_old_to_new.len()
                ));
            }
            let mut out = Vec::with_capacity(vertex.len());
            for (i, v) in vertex.into_iter().enumerate() {
                if !keep(i) {
                    continue;
                }
                let nv = tgt_old_to_new
                    .get(v as usize)
                    .copied()
                    .ok_or(format!(
                        "initial map entry {i}: target vertex {v} out of range ({} vertices)",
                        tgt_old_to_new.len()
                    ))?
                    .ok_or(format!(
                        "initial map entry {i}: target vertex {v} was removed by validation"
                    ))?;
                out.push(nv);
            }
            Ok(InitialMap::Vertex { vertex: out })
        }
        InitialMap::Points { face, bary } => {
            if target_faces_changed {
                return Err(
                    "a face-based initial map cannot be used: validation removed faces of the target"
                        .into(),
                );
            }
            if face.len() != src_old_to_new.len() || bary.len() != face.len() {
                return Err(format!(
                    "initial map has {} faces / {} barycentric triples but the source file has {} vertices",
                    face.len(),
                    bary.len(),
                    src_old_to_new.len()
                ));
            }
            let (mut f2, mut b2) = (Vec::new(), Vec::new());
            for (i, (f, b)) in face.into_iter().zip(bary).enumerate() {
                if keep(i) {
                    f2.push(f);
                    b2.push(b);
                }
            }
            Ok(InitialMap::Points { face: f2, bary: b2 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_map_formats_and_names_errors() {
        assert_eq!(
            parse_initial_map("3\n1\n\n2\n", "m").unwrap(),
            InitialMap::Vertex {
                vertex: vec![3, 1, 2]
            }
        );
        assert_eq!(
            parse_initial_map("{\"vertex\": [0, 2]}", "m").unwrap(),
            InitialMap::Vertex { vertex: vec![0, 2] }
        );
        assert_eq!(
            parse_initial_map("{\"face\": [4], \"bary\": [[0.2, 0.3, 0.5]]}", "m").unwrap(),
            InitialMap::Points {
                face: vec![4],
                bary: vec![[0.2, 0.3, 0.5]]
            }
        );
        // the form `flowmatch bim` writes carries both: the surface points win
        assert_eq!(
            parse_initial_map(
                "{\"face\": [4], \"bary\": [[0.2, 0.3, 0.5]], \"vertex\": [9]}",
                "m"
            )
            .unwrap(),
            InitialMap::Points {
                face: vec![4],
                bary: vec![[0.2, 0.3, 0.5]]
            }
        );
        let e = parse_initial_map("1\nx7\n", "m.txt").unwrap_err();
        assert!(e.contains("m.txt:2"), "{e}");
        assert!(parse_initial_map("{\"vertex\": [-1]}", "m").is_err());
    }

    #[test]
    fn remaps_vertex_ids_through_cleaning() {
        let m = InitialMap::Vertex {
            vertex: vec![2, 0, 1],
        };
        let src = [Some(0), None, Some(1)];
        let tgt = [Some(0), None, Some(1)];
        assert_eq!(
            remap_initial_map(m.clone(), &src, &tgt, false).unwrap_err(),
            "initial map entry 2: target vertex 1 was removed by validation"
        );
        let m = InitialMap::Vertex {
            vertex: vec![2, 1, 0],
        };
        assert_eq!(
            remap_initial_map(m, &src, &tgt, false).unwrap(),
            InitialMap::Vertex { vertex: vec![1, 0] }
        );
    }
}
