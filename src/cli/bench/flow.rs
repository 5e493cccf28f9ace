//! `flowmatch bench flow [--mesh M] [--k 150] [--fields 50] [--points 12500]`: time the optimisation
//! of Eq. (8) (adjoint gradient: one Fréchet derivative per gradient) against the paper's per-field
//! gradient (n block exponentials of size 2k per gradient) in the same run, and the flow tracer
//! (parallel vs one thread).
//!
//! Problem: source = target = M, ground truth = identity, C = I, and T0 = the flow of a smooth
//! non-isometric field from the identity (so the optimum undoes a known distortion). Without
//! `--mesh` M is a generated ellipsoid (icosphere level 4, 2562 vertices; the dense reference
//! eigensolver handles it). The reference's whole optimisation is projected from its mean time per
//! evaluation times our evaluation count unless `--full-reference` is given.

use crate::cancel::CancelToken;
use crate::cli::CliResult;
use crate::flow::lbfgs::{LbfgsOptions, minimize};
use crate::flow::objective::Objective;
use crate::flow::tracer::{TraceOptions, Tracer};
use crate::mesh::{Mesh, SurfacePoint, cross, dot, generate, norm, scale, sub};
use crate::pipeline::{BasisProvider, DirectBasis};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Target mesh (also the source); a generated ellipsoid when absent.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    #[arg(long, default_value_t = 150)]
    pub k: usize,
    #[arg(long, default_value_t = 50)]
    pub fields: usize,
    /// Number of flow lines to trace.
    #[arg(long, default_value_t = 12500)]
    pub points: usize,
    /// Vector-field basis: hodge or laplace-beltrami.
    #[arg(long, default_value = "hodge")]
    pub field_basis: String,
    #[arg(long, default_value_t = 200)]
    pub max_iters: usize,
    /// Reference evaluations timed (per-field block exponentials).
    #[arg(long, default_value_t = 3)]
    pub reference_evals: usize,
    /// Run the reference's whole optimisation instead of projecting it.
    #[arg(long)]
    pub full_reference: bool,
    /// Amplitude of the distortion that T0 applies.
    #[arg(long, default_value_t = 1.0)]
    pub amplitude: f64,
}

/// Smooth non-isometric tangent field: rotation about a tilted axis through the bounding-box
/// centre plus a push along y, scaled to the mesh size, projected on each face.
pub fn distortion_field(m: &Mesh, amp: f64) -> Vec<[f64; 3]> {
    let (lo, hi) = m.bounding_box().unwrap_or(([0.0; 3], [1.0; 3]));
    let ctr = scale([lo[0] + hi[0], lo[1] + hi[1], lo[2] + hi[2]], 0.5);
    let size = norm(sub(hi, lo)).max(1e-300);
    let axis = [0.2, 0.5, 1.0];
    let axis = scale(axis, 1.0 / norm(axis));
    (0..m.n_faces())
        .map(|f| {
            let c = m.face_centroid(f);
            let r = sub(c, ctr);
            let mut v = scale(cross(axis, r), 0.2 * amp);
            let y = 2.0 * r[1] / size;
            v[1] += 0.08 * amp * size * (1.0 - y * y);
            let n = m.face_normal_scaled(f);
            let l = norm(n);
            if l == 0.0 {
                return [0.0; 3];
            }
            let n = scale(n, 1.0 / l);
            sub(v, scale(n, dot(v, n)))
        })
        .collect()
}

pub fn run(args: Args) -> CliResult {
    let mesh = match &args.mesh {
        Some(p) => crate::mesh::io::load_mesh(p, None)?.mesh,
        None => generate::ellipsoid(4, [1.2, 0.8, 0.6]),
    };
    let kind = match args.field_basis.as_str() {
        "hodge" => crate::pipeline::FieldBasisKind::Hodge,
        "laplace-beltrami" | "lb" => crate::pipeline::FieldBasisKind::LaplaceBeltrami,
        o => return Err(format!("--field-basis: unknown basis {o:?}").into()),
    };
    let never = CancelToken::never();
    println!(
        "mesh: {} vertices, {} faces; k = {}, fields = {}, basis {:?}",
        mesh.n_vertices(),
        mesh.n_faces(),
        args.k,
        args.fields,
        kind
    );
    let t = Instant::now();
    let (basis, _) = DirectBasis.basis(&mesh, args.k)?;
    println!("eigenbasis: {:.3} s", t.elapsed().as_secs_f64());
    let geometry = crate::mesh::MeshGeometry::new(&mesh);
    let t = Instant::now();
    let fields = match kind {
        crate::pipeline::FieldBasisKind::Hodge => crate::vectorfield::hodge::hodge_field_basis(
            &geometry,
            &basis,
            args.fields,
            &CancelToken::never(),
        )?,
        crate::pipeline::FieldBasisKind::LaplaceBeltrami => {
            crate::vectorfield::lb_field_basis(&geometry, &basis, args.fields)
        }
    };
    let t_fields = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let ops = crate::vectorfield::operators(&geometry, &basis, &fields, &never)?;
    println!(
        "field basis: {:.3} s, operators D_i: {:.3} s",
        t_fields,
        t.elapsed().as_secs_f64()
    );

    // T0 = flow of a known distortion from the identity
    let tracer = Tracer::new(&geometry);
    let vstarts: Vec<SurfacePoint> = (0..mesh.n_vertices() as u32)
        .filter_map(|v| SurfacePoint::at_vertex(&mesh, &tracer.topology().vertex_faces, v))
        .collect();
    let dist = distortion_field(&mesh, args.amplitude);
    let (t0, _) = tracer.trace(&dist, &vstarts, &TraceOptions::default(), &never)?;
    let k = args.k;
    let c_t0 = crate::fmap::surface_map_to_fmap(&t0, &mesh, &basis, &basis, k, k)?;
    let c = faer::Mat::<f64>::identity(k, k);
    let obj = Objective::new(c_t0, &c, None, ops, 1e-3);
    let lopts = LbfgsOptions {
        max_iters: args.max_iters,
        ..Default::default()
    };
    let a0 = vec![0.0; obj.n_fields()];
    let t = Instant::now();
    let res = minimize(|a| obj.value_grad(a), &a0, &lopts, &|| false)?;
    let t_opt = t.elapsed().as_secs_f64();
    let per_eval = t_opt / res.evaluations as f64;
    println!(
        "optimisation (adjoint gradient): {:.3} s, {} iterations, {} evaluations ({:.2} ms each), objective {:.4} -> {:.4}, stop {:?}",
        t_opt,
        res.iterations,
        res.evaluations,
        1e3 * per_eval,
        res.initial_f,
        res.f,
        res.stop
    );
    let (t_ref, ref_label) = if args.full_reference {
        let t = Instant::now();
        let r = minimize(|a| obj.value_grad_per_field(a), &a0, &lopts, &|| false)?;
        let tt = t.elapsed().as_secs_f64();
        println!(
            "reference optimisation (per-field gradient): {:.3} s, {} iterations, {} evaluations, objective -> {:.4}",
            tt, r.iterations, r.evaluations, r.f
        );
        (tt, "measured")
    } else {
        let n = args.reference_evals.max(1);
        let t = Instant::now();
        for i in 0..n {
            let x: Vec<f64> = res
                .x
                .iter()
                .map(|v| v * (i as f64 + 1.0) / n as f64)
                .collect();
            std::hint::black_box(obj.value_grad_per_field(&x)?);
        }
        let per = t.elapsed().as_secs_f64() / n as f64;
        println!(
            "reference evaluation (per-field gradient, {} block exponentials of size {}): {:.2} ms each",
            obj.n_fields(),
            2 * k,
            1e3 * per
        );
        (per * res.evaluations as f64, "projected")
    };
    println!(
        "optimisation ratio: reference {:.3} s ({}) / ours {:.3} s = {:.1}x",
        t_ref,
        ref_label,
        t_opt,
        t_ref / t_opt
    );

    // flow of the optimal field from T0 (plus random surface points up to --points)
    let field = fields.combine(&res.x);
    let mut starts = t0.clone();
    let mut s = 0x2545F4914F6CDD1Du64;
    let mut rnd = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    while starts.len() < args.points {
        let f = ((rnd() * mesh.n_faces() as f64) as usize).min(mesh.n_faces() - 1);
        let (a, b) = (rnd(), rnd());
        let (a, b) = if a + b > 1.0 {
            (1.0 - a, 1.0 - b)
        } else {
            (a, b)
        };
        starts.push(SurfacePoint {
            face: f as u32,
            bary: [1.0 - a - b, a, b],
        });
    }
    starts.truncate(args.points);
    let opts = TraceOptions::default();
    let t = Instant::now();
    let (_, st) = tracer.trace(&field, &starts, &opts, &never)?;
    let t_flow = t.elapsed().as_secs_f64();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let t = Instant::now();
    pool.install(|| tracer.trace(&field, &starts, &opts, &never))?;
    let t_flow1 = t.elapsed().as_secs_f64();
    println!(
        "flow of {} points: {:.4} s ({} threads), {:.4} s (1 thread), ratio {:.2}x; {} segments, {} step-capped, {} at boundary",
        starts.len(),
        t_flow,
        rayon::current_num_threads(),
        t_flow1,
        t_flow1 / t_flow,
        st.segments,
        st.step_capped,
        st.stopped_at_boundary
    );
    Ok(())
}
