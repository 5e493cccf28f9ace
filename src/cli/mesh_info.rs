//! `flowmatch mesh-info MESH [--format F]`: read, validate and clean a mesh, print the
//! validation report as JSON (stdout). Bad input: one-line message on stderr, exit status 2.

use super::CliResult;
use crate::mesh::io::{MeshFormat, load_mesh_with};
use crate::mesh::validate::{ComponentPolicy, DegeneratePolicy, ValidationOptions, VertexPolicy};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Mesh file (.obj, .off, .ply; other names are recognised by their content).
    pub mesh: PathBuf,
    /// Format, overriding the file extension (obj, off, ply).
    #[arg(long)]
    pub format: Option<String>,
    /// Several connected components: keep the largest (by area), keep all, or refuse.
    #[arg(long, value_enum, default_value_t = Components::Largest)]
    pub components: Components,
    /// Refuse degenerate faces and non-manifold ("bow-tie") vertices instead of removing /
    /// keeping them with a warning.
    #[arg(long)]
    pub strict: bool,
    /// Print the JSON on one line.
    #[arg(long)]
    pub compact: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Components {
    Largest,
    All,
    Refuse,
}

impl Args {
    /// The validation options these flags select.
    pub fn options(&self) -> ValidationOptions {
        ValidationOptions {
            components: match self.components {
                Components::Largest => ComponentPolicy::KeepLargest,
                Components::All => ComponentPolicy::KeepAll,
                Components::Refuse => ComponentPolicy::Refuse,
            },
            degenerate: if self.strict {
                DegeneratePolicy::Refuse
            } else {
                DegeneratePolicy::Remove
            },
            nonmanifold_vertices: if self.strict {
                VertexPolicy::Refuse
            } else {
                VertexPolicy::Keep
            },
            ..ValidationOptions::default()
        }
    }
}

pub fn run(args: Args) -> CliResult {
    let format = match &args.format {
        Some(f) => Some(
            MeshFormat::from_name(f)
                .ok_or_else(|| format!("unknown format {f:?} (expected obj, off or ply)"))?,
        ),
        None => None,
    };
    // The error's Display already carries its whole chain: flatten it to one line.
    let clean = load_mesh_with(&args.mesh, format, &args.options()).map_err(|e| e.to_string())?;
    let json = if args.compact {
        serde_json::to_string(&clean.report)?
    } else {
        serde_json::to_string_pretty(&clean.report)?
    };
    println!("{json}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{Cli, Command};
    use clap::Parser;

    fn args(v: &[&str]) -> Args {
        let mut all = vec!["flowmatch", "mesh-info"];
        all.extend_from_slice(v);
        match Cli::try_parse_from(all).unwrap().command {
            Command::MeshInfo(a) => a,
            _ => unreachable!(),
        }
    }

    #[test]
    fn errors_are_one_line_naming_file_and_element() {
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.off");
        std::fs::write(&bad, "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n").unwrap();
        let p = bad.to_str().unwrap();
        let e = run(args(&[p])).unwrap_err();
        let msg = e.to_string();
        assert!(e.source().is_none(), "the chain is flattened");
        assert!(!msg.contains('\n'), "{msg}");
        assert!(msg.contains("bad.off") && msg.contains("line 6") && msg.contains("face 0"));
        // Validation errors too, and --strict changes the policy.
        let bow = dir.path().join("bow.obj");
        std::fs::write(
            &bow,
            "v 0 0 0\nv 1 0 0\nv 0 1 0\nv -1 0 0\nv 0 -1 0\nf 1 2 3\nf 1 4 5\n",
        )
        .unwrap();
        let b = bow.to_str().unwrap();
        assert!(run(args(&[b])).is_ok());
        let e = run(args(&[b, "--components", "refuse"])).unwrap_err();
        assert!(e.to_string().contains("2 connected components"), "{e}");
        let e = run(args(&[b, "--components", "all", "--strict"])).unwrap_err();
        assert!(e.to_string().contains("vertex 0 is non-manifold"), "{e}");
        let e = run(args(&[b, "--format", "stl"])).unwrap_err();
        assert!(e.to_string().contains("unknown format"), "{e}");
        assert_eq!(
            args(&[b, "--strict"]).options().degenerate,
            DegeneratePolicy::Refuse
        );
    }
}
