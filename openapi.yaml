openapi: 3.1.0
info:
  title: flowmatch
  version: 0.1.0
  summary: Continuous dense correspondences between non-rigid 3D shapes by vector field flow.
  description: |
    Upload two meshes, post a matching job, poll it, fetch the correspondence and its metrics.
    Jobs follow the task model `enqueued | processing | succeeded | failed | canceled`.
    Every error is RFC 9457 `application/problem+json` with a stable `code`.
    Vertex and face indices are 0-based and refer to the cleaned meshes (the counts reported by
    `GET /v1/meshes/{id}`). Maps go from the source to the target.
  license:
    name: MIT OR Apache-2.0
    identifier: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
security:
  - {}
  - apiKey: []
paths:
  /:
    get:
      operationId: viewerHome
      summary: The web viewer (a single-page app embedded in the binary; run page and job list).
      description: >-
        Plain ES modules and WebGL, no build step, no network access beyond this API. The same
        page is served at /viewer; `?job=ID` opens a job's result, `?page=jobs` the job list.
      responses:
        "200":
          description: The page.
          content:
            text/html:
              schema: {type: string}
  /viewer:
    get:
      operationId: viewer
      summary: The web viewer page (`/viewer?job=ID` opens a finished job).
      parameters:
        - name: job
          in: query
          required: false
          description: id of a job whose result the page opens (read by the page, not the server)
          schema: {type: string}
      responses:
        "200":
          description: The page.
          content:
            text/html:
              schema: {type: string}
  /viewer/{asset}:
    parameters:
      - name: asset
        in: path
        required: true
        schema: {type: string}
    get:
      operationId: viewerAsset
      summary: A module or style sheet of the web viewer (app.js, api.js, gl.js, math.js, ...).
      responses:
        "200":
          description: The asset.
          content:
            text/javascript:
              schema: {type: string}
            text/css:
              schema: {type: string}
        "404": {$ref: "#/components/responses/Problem"}
  /healthz:
    get:
      operationId: healthz
      summary: Liveness.
      responses:
        "200":
          description: The process is alive.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Status"}
  /readyz:
    get:
      operationId: readyz
      summary: Readiness (database reachable, data directory and blob store writable, not shutting down).
      responses:
        "200":
          description: Ready.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Status"}
        "503": {$ref: "#/components/responses/Problem"}
  /metrics:
    get:
      operationId: metrics
      summary: Prometheus metrics (text format 0.0.4), names prefixed `flowmatch_`.
      description: >-
        Queue depth, jobs by status and flowmatch_queue_oldest_enqueued_seconds (the age of the
        oldest enqueued job, 0 when none waits) come from the store. Histograms:
        flowmatch_http_request_duration_seconds{method,route} (route: the pattern, e.g.
        /v1/jobs/{id}, or unmatched) and flowmatch_job_duration_seconds{kind,status} (jobs run
        by this process). Disk: flowmatch_data_dir_free_bytes, flowmatch_blob_bytes{kind} (as
        of the last orphan sweep), flowmatch_orphans_removed_total. On PostgreSQL also, over
        all processes: flowmatch_worker_jobs_running{worker} (jobs under each worker's lease)
        and flowmatch_lease_expiries_total.
      responses:
        "200":
          description: Metrics.
          content:
            text/plain:
              schema: {type: string}
  /openapi.yaml:
    get:
      operationId: openapi
      summary: This document.
      responses:
        "200":
          description: The OpenAPI document (YAML text; parsed, an object).
          content:
            application/yaml:
              schema: {type: object, required: [openapi, info, paths]}
  /v1/meshes:
    post:
      operationId: uploadMesh
      summary: Upload a mesh file (OBJ, OFF or PLY), streamed to disk and validated.
      description: |
        The format comes from the `format` query parameter, else from `Content-Type`
        (`model/obj`, `model/x-off`, `model/x-ply`), else it is sniffed from the bytes
        (`application/octet-stream`, `text/plain` or no Content-Type). The reader stops at the
        first vertex or face over `--max-vertices` / `--max-faces` (OFF and PLY at a header
        announcing more): 422 `mesh_too_large` naming the count, the limit and its flag. At most
        `--max-concurrent-parses` uploads are parsed at once; others wait for a slot.
      parameters:
        - name: format
          in: query
          required: false
          schema: {type: string, enum: [obj, off, ply]}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
            example: "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n"
          model/obj:
            schema: {type: string, format: binary}
          model/x-off:
            schema: {type: string, format: binary}
          model/x-ply:
            schema: {type: string, format: binary}
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "201":
          description: The mesh was stored.
          headers:
            Location:
              schema: {type: string}
              description: URL of the new mesh.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Mesh"}
        "400": {$ref: "#/components/responses/Problem"}
        "408": {$ref: "#/components/responses/Problem"}
        "413": {$ref: "#/components/responses/Problem"}
        "415": {$ref: "#/components/responses/Problem"}
        "422": {$ref: "#/components/responses/Problem"}
        "507":
          description: >-
            Over the owner's --quota-bytes (quota_bytes_exceeded) or --quota-meshes
            (quota_meshes_exceeded), or less than --min-free-bytes would stay free on the data
            directory (insufficient_storage).
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
    get:
      operationId: listMeshes
      summary: List meshes, oldest first.
      parameters:
        - $ref: "#/components/parameters/Limit"
        - $ref: "#/components/parameters/Offset"
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: A page of meshes.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/MeshList"}
        "400": {$ref: "#/components/responses/Problem"}
  /v1/meshes/{id}:
    parameters:
      - $ref: "#/components/parameters/Id"
    get:
      operationId: getMesh
      summary: A mesh's validation report.
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: The mesh.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Mesh"}
        "404": {$ref: "#/components/responses/Problem"}
    delete:
      operationId: deleteMesh
      summary: Delete a mesh (refused while an enqueued or processing job uses it).
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "204":
          description: Deleted.
        "404": {$ref: "#/components/responses/Problem"}
        "409": {$ref: "#/components/responses/Problem"}
  /v1/meshes/{id}/file:
    parameters:
      - $ref: "#/components/parameters/Id"
    get:
      operationId: getMeshFile
      summary: The uploaded file, byte for byte.
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: The file.
          headers:
            ETag:
              schema: {type: string}
          content:
            model/obj:
              schema: {type: string, format: binary}
            model/x-off:
              schema: {type: string, format: binary}
            model/x-ply:
              schema: {type: string, format: binary}
        "404": {$ref: "#/components/responses/Problem"}
  /v1/jobs:
    post:
      operationId: createJob
      summary: Enqueue a matching job.
      parameters:
        - name: Idempotency-Key
          in: header
          required: false
          description: Same key and same body return the same job; same key and another body get 422.
          schema: {type: string, minLength: 1, maxLength: 255, pattern: "^[!-~]+$"}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/JobRequest"}
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "202":
          description: Enqueued (or replayed for a known Idempotency-Key).
          headers:
            Location:
              schema: {type: string}
            Retry-After:
              schema: {type: string}
              description: Suggested polling interval in seconds.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/JobSummary"}
        "400": {$ref: "#/components/responses/Problem"}
        "413": {$ref: "#/components/responses/Problem"}
        "415": {$ref: "#/components/responses/Problem"}
        "422": {$ref: "#/components/responses/Problem"}
        "503":
          description: The queue is full.
          headers:
            Retry-After:
              schema: {type: string}
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
        "429":
          description: The owner has --quota-jobs jobs enqueued or processing (quota_jobs_exceeded).
          headers:
            Retry-After:
              schema: {type: string}
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
        "507":
          description: Less than --min-free-bytes would stay free on the data directory (insufficient_storage).
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
    get:
      operationId: listJobs
      summary: List jobs in queue order.
      parameters:
        - name: status
          in: query
          required: false
          schema: {$ref: "#/components/schemas/JobStatus"}
        - $ref: "#/components/parameters/Limit"
        - $ref: "#/components/parameters/Offset"
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: A page of jobs.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/JobList"}
        "400": {$ref: "#/components/responses/Problem"}
  /v1/jobs/{id}:
    parameters:
      - $ref: "#/components/parameters/Id"
    get:
      operationId: getJob
      summary: A job's status, progress, timestamps and error.
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: The job.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "404": {$ref: "#/components/responses/Problem"}
  /v1/jobs/{id}/cancel:
    parameters:
      - $ref: "#/components/parameters/Id"
    post:
      operationId: cancelJob
      summary: Cancel an enqueued job at once, or ask a processing job to stop.
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "202":
          description: Canceled, or cancellation requested (poll the job).
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "404": {$ref: "#/components/responses/Problem"}
        "409": {$ref: "#/components/responses/Problem"}
  /v1/jobs/{id}/result:
    parameters:
      - $ref: "#/components/parameters/Id"
    get:
      operationId: getJobResult
      summary: The result of a succeeded job (immutable; strong ETag; gzip on Accept-Encoding).
      description: |
        `format=json` (default): the result JSON. `format=bin`: the compact binary form the
        web viewer loads, with both cleaned meshes (all integers little-endian):

        | bytes | content |
        |---|---|
        | 0..4 | magic `FMRB` |
        | 4..8 | u32 format version (1) |
        | 8..12 | u32 H, header length (a multiple of 4) |
        | 12..12+H | header, UTF-8 JSON padded with spaces |
        | 12+H.. | the arrays, back to back, each a multiple of 4 bytes |

        The header is `{"version": 1, "arrays": {NAME: {"dtype": "f32" or "u32", "shape": [...],
        "offset": bytes from the end of the header}}, "result": {...}}`, `result` being the
        result JSON without `map`, `initial_map`, `flow_map`, `baseline` and
        `metrics.per_point_error` (they are arrays here). Arrays (n_N source vertices, f faces):
        `source_vertices` f32 [n_N, 3], `source_faces` u32 [f_N, 3], `target_vertices` f32
        [n_M, 3], `target_faces` u32 [f_M, 3]; for each map `final` (the result's `map`), `flow`
        and `initial`: `{map}_face` u32 [n_N], `{map}_bary` f32 [n_N, 3]; `nn_vertex` u32 [n_N];
        with a ground truth, `error_source` u32 [P] and `error_final`, `error_flow`,
        `error_initial`, `error_nn` f32 [P] (normalised geodesic errors at the evaluated
        pairs). 409 `result_unavailable` when a mesh of the job was deleted or the stored result
        predates the binary form.
      parameters:
        - name: format
          in: query
          required: false
          schema: {type: string, enum: [json, bin], default: json}
        - name: If-None-Match
          in: header
          required: false
          schema: {type: string}
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: The result JSON (the same as `flowmatch match`).
          headers:
            ETag:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: "#/components/schemas/MatchResult"}
            application/octet-stream:
              schema: {type: string, format: binary}
        "304":
          description: Not modified.
        "400": {$ref: "#/components/responses/Problem"}
        "404": {$ref: "#/components/responses/Problem"}
        "409": {$ref: "#/components/responses/Problem"}
  /v1/models:
    post:
      operationId: uploadModel
      summary: Upload a learned model file (the bytes `flowmatch learn --out` writes).
      description: |
        The file is checked before it is stored: its header line
        (`flowmatch-model <version> blake3=<hex>`), version, checksum and content (weights D
        finite and >= 0, one per descriptor column; Y_p of k x p finite entries). A corrupted or
        foreign file is refused with 422 `invalid_model`, whose detail says what is wrong.
        With `application/json`, the body is a training job instead: a model is learned from
        uploaded meshes with known maps (every ordered pair), on the job queue like a matching
        job (poll `/v1/jobs/{id}`: kind `learn`, stages `basis` — the shapes' bases and
        descriptors —, `functional_map` — C* of the pairs —, `optimisation` — D — and
        `metrics` — Y_p and the errors). Once it has succeeded the model is
        `/v1/models/{job id}` (the job's `model` and `result`).
      parameters:
        - name: Idempotency-Key
          in: header
          required: false
          description: For a training job, as on POST /v1/jobs.
          schema: {type: string, minLength: 1, maxLength: 255, pattern: "^[!-~]+$"}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          application/json:
            schema: {$ref: "#/components/schemas/TrainRequest"}
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "202":
          description: A training job was enqueued (or replayed for a known Idempotency-Key).
          headers:
            Location:
              schema: {type: string}
            Retry-After:
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: "#/components/schemas/JobSummary"}
        "503":
          description: The queue is full.
          headers:
            Retry-After:
              schema: {type: string}
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
        "429":
          description: The owner has --quota-jobs jobs (a training job) enqueued or processing (quota_jobs_exceeded).
          headers:
            Retry-After:
              schema: {type: string}
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
        "201":
          description: The model was stored.
          headers:
            Location:
              schema: {type: string}
              description: URL of the new model.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Model"}
        "400": {$ref: "#/components/responses/Problem"}
        "413": {$ref: "#/components/responses/Problem"}
        "415": {$ref: "#/components/responses/Problem"}
        "422": {$ref: "#/components/responses/Problem"}
        "507":
          description: >-
            Over the owner's --quota-bytes (quota_bytes_exceeded), or less than --min-free-bytes would stay free on the data
            directory (insufficient_storage).
          content:
            application/problem+json:
              schema: {$ref: "#/components/schemas/Problem"}
    get:
      operationId: listModels
      summary: List models, oldest first.
      parameters:
        - $ref: "#/components/parameters/Limit"
        - $ref: "#/components/parameters/Offset"
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: A page of models.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/ModelList"}
        "400": {$ref: "#/components/responses/Problem"}
  /v1/models/{id}:
    parameters:
      - $ref: "#/components/parameters/Id"
    get:
      operationId: getModel
      summary: A model's description (descriptor options, k, p, D, training shapes and errors).
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "200":
          description: The model.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Model"}
        "404": {$ref: "#/components/responses/Problem"}
    delete:
      operationId: deleteModel
      summary: Delete a model (refused with 409 model_in_use while an enqueued or processing job names it).
      responses:
        "401": {$ref: "#/components/responses/Unauthorized"}
        "204":
          description: Deleted.
        "404": {$ref: "#/components/responses/Problem"}
        "409": {$ref: "#/components/responses/Problem"}
components:
  parameters:
    Id:
      name: id
      in: path
      required: true
      schema: {type: string}
    Limit:
      name: limit
      in: query
      required: false
      schema: {type: integer, minimum: 1, maximum: 1000, default: 20}
    Offset:
      name: offset
      in: query
      required: false
      schema: {type: integer, minimum: 0, maximum: 9223372036854775807, default: 0}
  responses:
    Problem:
      description: An error (RFC 9457).
      content:
        application/problem+json:
          schema: {$ref: "#/components/schemas/Problem"}
    Unauthorized:
      description: >-
        With `--auth required`: no `Authorization: Bearer KEY` header, or an unknown or revoked
        key (code unauthorized).
      headers:
        WWW-Authenticate:
          schema: {type: string}
      content:
        application/problem+json:
          schema: {$ref: "#/components/schemas/Problem"}
  securitySchemes:
    apiKey:
      type: http
      scheme: bearer
      description: >-
        An API key from `flowmatch keys create` (`fmk_` and 64 hex digits). Needed on every
        `/v1/` route when the service runs with `--auth required` (its default on a
        non-loopback address); every mesh, job and model belongs to the key that made it, and
        another key's ids answer 404 (an admin key sees all). With `--auth off` (the default on
        loopback) no key is needed.
  schemas:
    Status:
      type: object
      required: [status]
      properties:
        status: {type: string}
    Problem:
      type: object
      required: [type, title, status, detail, code, request_id]
      properties:
        type: {type: string}
        title: {type: string}
        status: {type: integer}
        detail: {type: string}
        code:
          type: string
          enum: [malformed_json, invalid_request, unknown_field, invalid_query,
                 invalid_idempotency_key, unsupported_media_type, payload_too_large,
                 request_timeout, route_not_found, method_not_allowed, mesh_not_found,
                 job_not_found, unknown_mesh, mesh_parse_error, invalid_mesh, mesh_too_large,
                 invalid_initial_map, invalid_functional_map, invalid_ground_truth, invalid_y_basis,
                 invalid_options, job_too_large, idempotency_key_reused, mesh_in_use, result_not_ready,
                 result_unavailable,
                 job_finished, queue_full, not_ready, internal, model_not_found, unknown_model,
                 invalid_model, model_mismatch, model_in_use, unauthorized,
                 quota_bytes_exceeded, quota_meshes_exceeded, quota_jobs_exceeded,
                 insufficient_storage]
        request_id: {type: string}
    Mesh:
      type: object
      required: [id, created_at, format, file_size, file_hash, content_hash, vertices, faces,
                 edges, input_vertices, input_faces, removed_unreferenced_vertices,
                 removed_duplicate_faces, components, boundary_loops, euler_characteristic,
                 genus, area, bounding_box, warnings, links]
      properties:
        id: {type: string}
        created_at: {type: string}
        format: {type: string, enum: [obj, off, ply]}
        file_size: {type: integer, minimum: 0}
        file_hash: {type: string, description: blake3 of the uploaded bytes}
        content_hash: {type: string, description: blake3 of the cleaned mesh (eigenbasis cache key)}
        vertices: {type: integer, minimum: 0}
        faces: {type: integer, minimum: 0}
        edges: {type: integer, minimum: 0}
        input_vertices: {type: integer, minimum: 0}
        input_faces: {type: integer, minimum: 0}
        removed_unreferenced_vertices: {type: integer, minimum: 0}
        removed_duplicate_faces: {type: integer, minimum: 0}
        components: {type: integer, minimum: 0}
        boundary_loops: {type: integer, minimum: 0}
        euler_characteristic: {type: integer}
        genus: {type: integer}
        area: {type: number}
        bounding_box:
          type: array
          minItems: 2
          maxItems: 2
          items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
        warnings: {type: array, items: {type: string}}
        links:
          type: object
          required: [self, file]
          properties:
            self: {type: string}
            file: {type: string}
    MeshList:
      type: object
      required: [items, total, limit, offset]
      properties:
        items: {type: array, items: {$ref: "#/components/schemas/Mesh"}}
        total: {type: integer, minimum: 0}
        limit: {type: integer}
        offset: {type: integer}
    VertexMap:
      type: object
      additionalProperties: false
      required: [vertex]
      properties:
        vertex: {type: array, items: {type: integer, minimum: 0, maximum: 4294967295}}
    PointsMap:
      type: object
      additionalProperties: false
      required: [face, bary]
      properties:
        face: {type: array, items: {type: integer, minimum: 0, maximum: 4294967295}}
        bary:
          type: array
          items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
    Pairs:
      type: object
      additionalProperties: false
      required: [source, target]
      properties:
        source: {type: array, items: {type: integer, minimum: 0, maximum: 4294967295}}
        target: {type: array, items: {type: integer, minimum: 0, maximum: 4294967295}}
        target_sym: {type: array, items: {type: integer, minimum: 0, maximum: 4294967295}}
    PipelineOptions:
      type: object
      additionalProperties: false
      properties:
        k:
          type: integer
          minimum: 2
          description: size of the Laplace-Beltrami basis (default 150; at most the smaller vertex count)
        fields: {type: integer, minimum: 1, description: number of vector fields (default 50)}
        eps: {type: number, exclusiveMinimum: 0, description: nuclear-norm regularisation (default 1e-3)}
        max_iters: {type: integer, minimum: 0}
        field_basis: {type: string, enum: [hodge, laplace_beltrami]}
        zoomout:
          type: boolean
          description: >-
            default true: the flow's C is chosen among the oriented descriptor fits (all
            descriptor families at orientation weight 0.1; HKS and WKS alone at weight 1) refined
            by ZoomOut and ZoomOut of T0's functional map, by the
            smallest ZoomOut energy (see the result's functional_map); false: the plain k x k
            descriptor fit. A given functional_map is used as it is.
        choose_by:
          type: string
          enum: [t0_agreement, energy]
          description: >-
            how candidate maps are chosen (default t0_agreement): every descriptor candidate
            guides BIM, and the flow's C is the least-energy candidate among those whose point
            map agrees with T0 (only those start the refinement); energy: the least ZoomOut
            energy alone
        metrics: {type: boolean}
        refine:
          type: object
          additionalProperties: false
          description: >-
            Refinement of the flowed map (after the flow): each point moves locally on the
            target to its spectral projection onto target faces, with ZoomOut re-estimation of C
            from the map (or the job's C held fixed), a Dirichlet-smoothed coordinate channel and
            untangling rounds for flipped faces. The result's `map` is the refined map; its
            metrics are `metrics.refine` (`metrics.flow` is the flowed map), its time
            `timings_s.refine`, its per-pass energies `objective.refine`.
          properties:
            enabled: {type: boolean, description: run the refinement (default true)}
            min_k: {type: integer, minimum: 0, description: skip the refinement when k is below this (default 100)}
            fixed_c: {type: boolean, description: use the job's C as given instead of ZoomOut re-estimation (default false)}
            k0: {type: integer, minimum: 1, description: first ZoomOut size (default 20)}
            step: {type: integer, minimum: 1, description: ZoomOut growth per pass (default 5)}
            k_final: {type: [integer, "null"], minimum: 1, description: final size (default null = k)}
            final_iterations: {type: integer, minimum: 0, description: passes at the final size (default 2)}
            rings: {type: integer, minimum: 0, description: search radius in target vertex rings (default 2)}
            dirichlet: {type: number, minimum: 0, description: weight mu of the smoothed-coordinate (Dirichlet) channel; 0 = plain spectral projection (default 0)}
            smoothing: {type: number, minimum: 0, description: smoothing time in squared mean edge lengths (default 1)}
            corner_weight:
              type: number
              minimum: 0
              exclusiveMaximum: 1
              description: >-
                beta of the point step's objective (1 - beta) |q - E(x)|^2 + beta sum_i b_i |q - E_i|^2
                over the corners of x's face; 0 = closest point on the embedded triangle (default 0),
                towards 1 = the nearest vertex
            untangle: {type: integer, minimum: 0, description: maximum passes of the barrier untangler after the refinement (default 10; 0 = none)}
            start:
              type: string
              enum: [flow, nn, best]
              description: >-
                the map the refinement starts from: the flowed map, the point map of the chosen
                C, or (default best) the flowed map and the point map of every functional-map
                candidate, keeping the result of least spectral energy under the chosen C
                (objective.refine.candidates)
            point_map_k0:
              type: [integer, "null"]
              minimum: 1
              description: first ZoomOut size of a run that starts from a point map (default null = the final size)
            polish:
              type: integer
              minimum: 0
              description: >-
                barrier-constrained passes after the untangling (default 0 = none): every point's
                best target point under C at the final size is taken only where it flips no more
                faces of its source one-ring, so flipped faces never increase; stops early when no
                point moves. Fewer flipped faces, more stretched edges on some pairs
                (docs/results/polish/faust5.md)
        multiresolution:
          type: object
          additionalProperties: false
          description: >-
            Coarse-to-fine matching of large meshes: a mesh with more than `above` vertices is
            simplified (quadric edge collapse; its vertices a subset of the input's) to about
            `vertices`, every stage runs on the coarse pair, and every map of the result is lifted
            back to every input vertex (closest point on the coarse source, interpolation of the
            coarse images, closest point on the input target). Metrics are those of the input
            meshes; the result's `multiresolution` gives the coarse vertex counts. Skipped (full
            resolution, with a warning) when the job gives functional_map, y_basis or a model,
            or when simplifying would change a mesh's topology.
          properties:
            enabled: {type: boolean, description: use the coarse-to-fine path (default true)}
            above: {type: integer, minimum: 0, description: simplify a mesh with more vertices than this (default 20000)}
            vertices: {type: integer, minimum: 1000, description: vertex count of a simplified mesh (default 12500; at least 1000 and 4 k, at most above)}
    JobRequest:
      type: object
      additionalProperties: false
      required: [source, target]
      properties:
        source: {type: string, description: id of the source mesh}
        target: {type: string, description: id of the target mesh}
        initial_map:
          description: T0, one image per source vertex (computed when absent by Blended Intrinsic Maps guided by the nearest-neighbour conversion of the functional map against symmetric swaps; genus-0 meshes, holes are capped on copies with a warning in the result, genus > 0 fails with initial_map_required). An object with `face` and `bary` is read as surface points even when it also has `vertex` (the form `flowmatch bim` writes).
          anyOf:
            - {$ref: "#/components/schemas/VertexMap"}
            - {$ref: "#/components/schemas/PointsMap"}
        functional_map:
          description: C (k x k, list of rows); estimated from descriptors when absent.
          type: array
          items: {type: array, items: {type: number}}
        y_basis:
          description: |
            Y of Eq. (8) (k x p, list of k rows of p numbers; `flowmatch match --y-basis`): the
            objective is || (C_T0 exp(sum a_i D_i) - C) Y ||, the mismatch measured on the span of
            Y's columns. Absent: Y = identity.
          type: array
          minItems: 2
          items: {type: array, minItems: 1, items: {type: number}}
        ground_truth:
          anyOf:
            - {type: string, enum: [identity]}
            - {$ref: "#/components/schemas/VertexMap"}
            - {$ref: "#/components/schemas/Pairs"}
        model:
          type: string
          description: |
            Id of an uploaded model (`/v1/models`), as `flowmatch match --model`: C is the fit of
            Eq. (2) with the model's descriptor options and learned weights D (unless
            `functional_map` is given), and the flow's objective is measured on the model's Y_p
            (unless `y_basis` is given); the result's `functional_map.chosen` is `supervised`.
            `options.k` must be the model's k: otherwise 422 `model_mismatch` naming both (an
            unknown id is 422 `unknown_model`), answered before anything is queued.
        options: {$ref: "#/components/schemas/PipelineOptions"}
    JobKind:
      type: string
      enum: [match, learn]
      description: "match: POST /v1/jobs; learn: a training job (POST /v1/models with JSON)"
    TrainRequest:
      type: object
      additionalProperties: false
      required: [meshes, ground_truth]
      properties:
        meshes:
          type: array
          minItems: 2
          maxItems: 16
          items: {type: string}
          description: ids of the training meshes; every ordered pair of them is a training pair
        ground_truth:
          description: >-
            "identity" (the meshes share their vertices), or `template`: one list per mesh, all
            of one length, entry l of each being that mesh's vertex at the same template point
            (the .vts files of TOSCA and FAUST, 0-based); points are extended to every vertex by
            the nearest covered vertex
          anyOf:
            - {type: string, enum: [identity]}
            - type: object
              additionalProperties: false
              required: [template]
              properties:
                template:
                  type: array
                  items: {type: array, items: {type: integer, minimum: 0, maximum: 4294967295}}
        k: {type: integer, minimum: 3, description: basis size (default 150; at most the fewest vertices)}
        p: {type: integer, minimum: 1, description: dimension of Y_p (default 70; at most k)}
        per_family: {type: boolean, description: one weight per descriptor family (default false)}
        learn:
          type: object
          additionalProperties: false
          description: the learning's options (defaults as flowmatch learn)
          properties:
            alpha: {type: number, minimum: 0}
            regularisation: {type: number, minimum: 0}
            max_iters: {type: integer, minimum: 0}
            gtol: {type: number, minimum: 0}
            groups: {type: "null", description: set by per_family}
    JobStatus:
      type: string
      enum: [enqueued, processing, succeeded, failed, canceled]
    JobSummary:
      type: object
      required: [id, kind, status, source, target, model, enqueued_at, queue_position]
      properties:
        id: {type: string}
        kind: {$ref: "#/components/schemas/JobKind"}
        status: {$ref: "#/components/schemas/JobStatus"}
        source: {type: string}
        target: {type: string}
        model:
          type: [string, "null"]
          description: >-
            the model a matching job uses (null for none); for a training job, the model it
            made (its own id) once it has succeeded
        enqueued_at: {type: string}
        queue_position:
          type: [integer, "null"]
          description: enqueued jobs ahead of this one (null unless enqueued)
    Job:
      type: object
      required: [id, kind, status, source, target, model, enqueued_at, queue_position, started_at,
                 finished_at, duration_s, attempts, stage, progress, error, canceled_by,
                 options, result]
      properties:
        id: {type: string}
        kind: {$ref: "#/components/schemas/JobKind"}
        status: {$ref: "#/components/schemas/JobStatus"}
        source: {type: string}
        target: {type: string}
        model:
          type: [string, "null"]
          description: >-
            the model a matching job uses (null for none); for a training job, the model it
            made (its own id) once it has succeeded
        enqueued_at: {type: string}
        queue_position: {type: [integer, "null"]}
        started_at: {type: [string, "null"]}
        finished_at: {type: [string, "null"]}
        duration_s: {type: [number, "null"]}
        attempts:
          type: integer
          minimum: 0
          description: >-
            Times the job was started. More than 1 after a restart or, with worker processes on
            PostgreSQL, after a worker stopped holding it (its lease expired); a job whose lease
            expired after its --max-attempts-th start fails with code too_many_attempts.
        stage:
          type: [string, "null"]
          description: >-
            Current stage of a processing job. With worker processes it is read from the store,
            where the worker's heartbeat writes it every second.
          enum: [basis, descriptors, functional_map, initial_map, vector_field_basis,
                 optimisation, flow, refine, metrics, null]
        progress: {type: [number, "null"], minimum: 0, maximum: 1}
        error:
          oneOf:
            - type: "null"
            - type: object
              required: [code, message]
              properties:
                code:
                  type: string
                  enum: [invalid_input, initial_map_required, numerical_failure, canceled,
                         mesh_unavailable, too_many_attempts, model_unavailable, timeout,
                         internal]
                message: {type: string}
        canceled_by: {type: [string, "null"], enum: [api, shutdown, null]}
        options:
          oneOf:
            - type: "null"
            - {$ref: "#/components/schemas/PipelineOptions"}
        result:
          type: [string, "null"]
          description: >-
            URL of the result once succeeded: /v1/jobs/{id}/result of a matching job, the model
            /v1/models/{id} of a training job (whose result route answers 409 result_unavailable)
    JobList:
      type: object
      required: [items, total, limit, offset]
      properties:
        items: {type: array, items: {$ref: "#/components/schemas/Job"}}
        total: {type: integer, minimum: 0}
        limit: {type: integer}
        offset: {type: integer}
    Model:
      type: object
      required: [id, created_at, file_size, file_hash, descriptors, k, alpha, weights_per,
                 weights, p, y_eigenvalues, training, validation, errors, iterations, stop,
                 links]
      properties:
        id: {type: string}
        created_at: {type: string}
        file_size: {type: integer, minimum: 0}
        file_hash: {type: string, description: blake3 of the model file}
        descriptors:
          type: object
          description: the descriptor options the weights belong to (a job computes these)
        k: {type: integer, minimum: 1, description: basis size the model was learned at (a job's options.k must equal it)}
        alpha: {type: number, minimum: 0, description: commutativity weight of Eq. (1)}
        weights_per: {type: string, enum: [column, family]}
        weights:
          type: array
          items: {type: number, minimum: 0}
          description: diag(D), one weight per descriptor column (mean 1)
        p: {type: integer, minimum: 1, description: dimension of Y_p (the file holds Y_p, k x p)}
        y_eigenvalues: {type: array, items: {type: number}}
        training: {type: array, items: {type: string}, description: names of the training shapes}
        validation: {type: array, items: {type: string}}
        errors:
          type: object
          description: mean ||C - C*||_F over the training and validation pairs, at uniform and learned weights
        iterations: {type: integer, minimum: 0}
        stop: {type: string}
        links:
          type: object
          required: [self]
          properties:
            self: {type: string}
    ModelList:
      type: object
      required: [items, total, limit, offset]
      properties:
        items: {type: array, items: {$ref: "#/components/schemas/Model"}}
        total: {type: integer, minimum: 0}
        limit: {type: integer}
        offset: {type: integer}
    MeshSummary:
      type: object
      required: [vertices, faces, area]
      properties:
        vertices: {type: integer, minimum: 0}
        faces: {type: integer, minimum: 0}
        area: {type: number}
    MatchResult:
      type: object
      required: [source, target, options, map, baseline, vector_field, objective, metrics,
                 timings_s, warnings]
      properties:
        source: {$ref: "#/components/schemas/MeshSummary"}
        target: {$ref: "#/components/schemas/MeshSummary"}
        options: {$ref: "#/components/schemas/PipelineOptions"}
        map:
          type: object
          required: [face, bary, vertex]
          description: T_C, one target surface point per source vertex, and its nearest vertex.
          properties:
            face: {type: array, items: {type: integer, minimum: 0}}
            bary:
              type: array
              items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
            vertex: {type: array, items: {type: integer, minimum: 0}}
        initial_map:
          type: object
          required: [face, bary]
          description: T0, the map the flow starts from (one target surface point per source vertex).
          properties:
            face: {type: array, items: {type: integer, minimum: 0}}
            bary:
              type: array
              items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
        flow_map:
          type: object
          required: [face, bary]
          description: the flowed and untangled map before the refinement (equal to map when the refinement did not run).
          properties:
            face: {type: array, items: {type: integer, minimum: 0}}
            bary:
              type: array
              items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
        functional_map:
          type: object
          required: [chosen]
          description: which functional map C the flow followed, and the candidates compared
          properties:
            chosen:
              type: string
              enum: [given, descriptor_fit, oriented_zoomout, zoomout_of_initial_map, supervised]
            bim_guided_by:
              type: integer
              minimum: 0
              description: >-
                index into candidates of the descriptor candidate whose guided selection BIM
                used for T0; absent when T0 is plain BIM's or was given
            initial_map_choice:
              type: object
              required: [kept, candidates]
              description: >-
                when BIM's selections gave more than one map (choose_by t0_agreement): every T0
                candidate, and which became T0 (the least descriptor_discrepancy)
              properties:
                kept: {type: integer, minimum: 0, description: index into candidates of T0}
                candidates:
                  type: array
                  description: BIM's result first, then its other selections' maps
                  items:
                    type: object
                    required: [selection, zoomout_energy, descriptor_discrepancy]
                    properties:
                      selection:
                        type: object
                        required: [kind]
                        description: >-
                          the BIM selection the map is the top group of: plain (over every
                          candidate), guided (index = the guiding descriptor candidate, into
                          functional_map.candidates), plain_group (index = group of plain
                          BIM's selection, eigenvector order) or reverse (plain BIM from the
                          target to the source, inverted)
                        properties:
                          kind: {type: string, enum: [plain, guided, plain_group, reverse]}
                          index: {type: integer, minimum: 0}
                      zoomout_energy: {type: number}
                      descriptor_discrepancy:
                        type: number
                        minimum: 0
                        description: >-
                          area-weighted mean over source vertices of the squared distance between
                          the normalised descriptors of a vertex and of its image under the
                          ZoomOut point map; T0 is the candidate of least value
                      gt_chord_error:
                        type: number
                        minimum: 0
                        description: >-
                          with a ground truth: mean 3-D distance of the candidate's images to the
                          true ones / sqrt(target area) (a diagnostic, not used by the choice)
            candidates:
              type: array
              items:
                type: object
                required: [origin, zoomout_energy]
                properties:
                  origin:
                    type: string
                    enum: [given, descriptor_fit, oriented_zoomout, zoomout_of_initial_map, supervised]
                  orient_weight: {type: number, description: orientation weight of an oriented descriptor fit}
                  family_weights:
                    type: array
                    minItems: 5
                    maxItems: 5
                    items: {type: number}
                    description: per-family descriptor weights of the fit (hks, wks, curvature, log_curvature, saliency), when not all 1
                  zoomout_energy: {type: number}
                  t0_agreement:
                    type: number
                    minimum: 0
                    maximum: 1
                    description: area fraction of source vertices whose image is within 0.1 sqrt(area) of T0's (choose_by t0_agreement)
                  bim_guide_agreement:
                    type: number
                    minimum: 0
                    maximum: 1
                    description: for a descriptor candidate that guided BIM, the fraction of BIM's samples at which its guided selection follows it
                  gt_chord_error:
                    type: number
                    minimum: 0
                    description: with a ground truth, mean 3-D distance of its point map's images to the true ones / sqrt(target area) (a diagnostic)
        baseline:
          type: object
          required: [nn]
          description: the point-wise (NN) conversion of the chosen C
          properties:
            nn:
              type: object
              required: [vertex]
              properties:
                vertex: {type: array, items: {type: integer, minimum: 0}}
        vector_field:
          type: object
          required: [basis, coefficients, eigenvalues]
          properties:
            basis: {type: string, enum: [hodge, laplace_beltrami]}
            coefficients: {type: array, items: {type: number}}
            eigenvalues: {type: array, items: {type: number}}
        objective:
          type: object
          required: [initial, final, iterations, evaluations, stop, trace, refine]
          properties:
            initial: {type: number}
            final: {type: number}
            iterations: {type: integer, minimum: 0}
            evaluations: {type: integer, minimum: 0}
            stop:
              type: string
              enum: [gradient_tolerance, function_tolerance, max_iterations, line_search_failed,
                     canceled]
            trace: {type: array, items: {type: number}}
            refine:
              type: object
              description: >-
                the refinement's runs (candidates: start flow or nn, fmap_candidate = index into
                functional_map.candidates, energy under the chosen C, energy_self under the run's
                own last C, flipped faces; the run of least energy is the map), the kept run's
                passes (and with refine.polish its polish passes: k, energy, points moved,
                flipped faces), or why it was skipped
        metrics:
          type: object
          description: >-
            per map (flow, initial, nn, refine), geodesic error (with a ground truth), distortion,
            area ratios and edge stretch; empty when options.metrics is false. With a ground
            truth also per_point_error: {source: the source vertex of each evaluated pair,
            flow, initial, nn, refine: each map's normalised geodesic error at those pairs}
        multiresolution:
          type: object
          required: [source_vertices, target_vertices, source_simplified, target_simplified]
          description: >-
            present when the job ran coarse-to-fine (options.multiresolution): the vertex counts
            of the meshes the stages ran on. functional_map, vector_field and objective then
            describe that coarse pair; the maps and metrics are on the input meshes.
          properties:
            source_vertices: {type: integer, minimum: 0}
            target_vertices: {type: integer, minimum: 0}
            source_simplified: {type: boolean}
            target_simplified: {type: boolean}
        timings_s:
          type: object
          properties:
            basis_cache_hits: {type: integer, minimum: 0}
            basis_cache_misses: {type: integer, minimum: 0}
            field_cache_hits:
              type: integer
              minimum: 0
              description: >-
                1 when the target's vector-field basis and its operators came from an earlier
                job on the same target (same eigenbasis, field_basis and fields), else 0
            field_cache_misses: {type: integer, minimum: 0}
        warnings: {type: array, items: {type: string}}
