# flowmatch scaled out: PostgreSQL as the queue, an S3 server as the blob store (meshes, results,
# eigenbases), one API process and three worker processes; nothing shared on disk.
# `docker compose up --build`, then the API is on http://localhost:8080
# (docs/service-scaleout.md). More workers: `docker compose up --scale worker=6`.
# The S3 server is s3s-fs (built from crates.io by the Dockerfile's `s3s-fs` stage), for a test
# deployment: for real data point FLOWMATCH_BLOB_STORE and the AWS_* variables at S3 or your own
# S3-compatible server and drop the `s3` service.
x-flowmatch-env: &flowmatch-env
  FLOWMATCH_DATABASE_URL: postgres://flowmatch:flowmatch@postgres:5432/flowmatch
  FLOWMATCH_BLOB_STORE: s3://flowmatch/blobs
  AWS_ACCESS_KEY_ID: flowmatch
  AWS_SECRET_ACCESS_KEY: flowmatch-secret
  AWS_REGION: us-east-1
  AWS_ENDPOINT_URL: http://s3:9000

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: flowmatch
      POSTGRES_PASSWORD: flowmatch
      POSTGRES_DB: flowmatch
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "flowmatch", "-d", "flowmatch"]
      interval: 2s
      timeout: 3s
      retries: 30

  # The bucket `flowmatch` is the directory /s3/flowmatch.
  s3:
    build: {context: ., target: s3s-fs}
    entrypoint: ["sh", "-c", "mkdir -p /s3/flowmatch && exec s3s-fs --host 0.0.0.0 --port 9000 --access-key flowmatch --secret-key flowmatch-secret /s3"]
    volumes:
      - s3data:/s3
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/9000"]
      interval: 2s
      timeout: 3s
      retries: 30

  api:
    build: .
    command: ["serve", "--compute", "off"]
    environment:
      <<: *flowmatch-env
      FLOWMATCH_ADDR: 0.0.0.0:8080
    ports:
      - "8080:8080"
    depends_on:
      postgres: {condition: service_healthy}
      s3: {condition: service_healthy}

  worker:
    build: .
    command: ["worker"]
    environment: *flowmatch-env
    deploy:
      replicas: 3
    # SIGTERM: finish or hand back the running job within the grace period, then exit.
    stop_grace_period: 20s
    # No HTTP port: the image's health check (curl /healthz) does not apply to workers.
    healthcheck:
      disable: true
    depends_on:
      postgres: {condition: service_healthy}
      s3: {condition: service_healthy}

volumes:
  pgdata:
  s3data:
