//! Training jobs (`kind = learn`) of the [`Executor`]: the model learned from uploaded meshes.

use super::*;

impl Executor {
    /// A training job (`kind = learn`): read its meshes, learn the model on a slot's pool
    /// (`learn::train`; progress under the stages `basis` — bases and descriptors of the shapes
    /// —, `functional_map` — C* of the pairs —, `optimisation` — D — and `metrics` — Y_p and
    /// the errors), write the model file to the blob store and its row (id = the job's id,
    /// owner = the job's). Returns the model file's hash and size, recorded as the job's result.
    pub(super) async fn learn(
        self: &Arc<Self>,
        job: &JobRow,
        running: Arc<Running>,
    ) -> Result<(String, usize), Failure> {
        let req: TrainRequest = serde_json::from_str(&job.request)
            .map_err(|e| Failure::internal(format!("stored request is unreadable: {e}")))?;
        let mut rows = Vec::with_capacity(req.meshes.len());
        let mut files = Vec::with_capacity(req.meshes.len());
        for id in &req.meshes {
            let row = match self.store.get_mesh(id).await {
                Ok(Some(m)) => m,
                Ok(None) => {
                    return Err(Failure {
                        code: Code::MeshUnavailable,
                        message: format!("mesh {id} no longer exists"),
                    });
                }
                Err(e) => return Err(Failure::internal(format!("database: {e}"))),
            };
            files.push(self.mesh_bytes(&row).await?);
            rows.push(row);
        }
        let pool = self.pools.lock().ok().and_then(|mut p| p.pop());
        let Some(pool) = pool else {
            return Err(Failure::internal("no free worker pool"));
        };
        let (tx, rx) = tokio::sync::oneshot::channel();
        let me = self.clone();
        let run = running.clone();
        pool.spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(
                || -> Result<Model, Failure> {
                    let meshes = rows
                        .iter()
                        .zip(&files)
                        .map(|(r, b)| me.parse_mesh(r, b))
                        .collect::<Result<Vec<Mesh>, Failure>>()?;
                    let refs: Vec<&Mesh> = meshes.iter().collect();
                    let known = req.known_maps(&refs).map_err(|m| Failure {
                        code: Code::InvalidInput,
                        message: m,
                    })?;
                    let shapes: Vec<(String, &Mesh)> =
                        rows.iter().map(|r| r.id.clone()).zip(refs).collect();
                    let opts = TrainOptions {
                        k: req.k,
                        p: req.p,
                        per_family: req.per_family,
                        learn: req.learn_options(),
                        descriptors: Default::default(),
                    };
                    let progress = |step: TrainStep, f: f64| {
                        let stage = match step {
                            TrainStep::Shapes => Stage::Basis,
                            TrainStep::GroundTruth => Stage::FunctionalMap,
                            TrainStep::Weights => Stage::Optimisation,
                            TrainStep::Subspace => Stage::Metrics,
                        };
                        if let Ok(mut p) = run.progress.lock() {
                            *p = Some((stage, f.clamp(0.0, 1.0)));
                        }
                    };
                    train(&shapes, &known, &opts, &progress, &run.cancel).map_err(|e| {
                        let code = match &e {
                            LearnError::Canceled(_) => Code::Canceled,
                            LearnError::Fmap { .. } | LearnError::Eigen(_) => {
                                Code::NumericalFailure
                            }
                            _ => Code::InvalidInput,
                        };
                        Failure {
                            code,
                            message: e.to_string(),
                        }
                    })
                },
            ));
            let _ = tx.send(r);
        });
        let r = rx.await;
        if let Ok(mut p) = self.pools.lock() {
            p.push(pool);
        }
        let model = match r {
            Ok(Ok(m)) => m?,
            Ok(Err(_)) => {
                self.telemetry.jobs_panicked.fetch_add(1, Ordering::Relaxed);
                tracing::error!("training job panicked");
                return Err(Failure::internal(
                    "the job failed with an internal error (a panic); see the server log",
                ));
            }
            Err(_) => return Err(Failure::internal("the worker disappeared")),
        };
        let bytes = model.to_bytes();
        let (hash, size) = (hash_bytes(&bytes), bytes.len());
        self.blobs
            .put(&model_key(&hash), bytes.into())
            .await
            .map_err(|e| Failure::internal(format!("cannot write the model: {e}")))?;
        let row = ModelRow {
            id: job.id.clone(),
            created_at: String::new(),
            file_hash: hash.clone(),
            file_size: size as i64,
            k: model.k as i64,
            p: model.p as i64,
            summary: model_summary(&model).to_string(),
            owner: job.owner.clone(),
        };
        // A re-run of a job whose earlier attempt wrote the row finds it.
        let exists = self
            .store
            .get_model(&job.id)
            .await
            .map_err(|e| Failure::internal(format!("database: {e}")))?
            .is_some();
        if !exists {
            self.store
                .insert_model(&row)
                .await
                .map_err(|e| Failure::internal(format!("cannot record the model: {e}")))?;
        }
        Ok((hash, size))
    }
}
