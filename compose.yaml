# flowmatch scaled out: PostgreSQL as the queue, one API process, three worker processes, one
# shared data volume (meshes, results, eigenbases). `docker compose up --build`, then the API is
# on http://localhost:8080 (docs/service-scaleout.md). More workers:
# `docker compose up --scale worker=6`.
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

  # Fixes the ownership of the shared volume for the image's non-root user (uid 10001).
  data-init:
    image: debian:bookworm-slim
    command: ["chown", "10001", "/data"]
    volumes:
      - data:/data

  api:
    build: .
    command: ["serve", "--compute", "off"]
    environment:
      FLOWMATCH_DATABASE_URL: postgres://flowmatch:flowmatch@postgres:5432/flowmatch
      FLOWMATCH_DATA_DIR: /data
      FLOWMATCH_ADDR: 0.0.0.0:8080
    ports:
      - "8080:8080"
    volumes:
      - data:/data
    depends_on:
      postgres: {condition: service_healthy}
      data-init: {condition: service_completed_successfully}

  worker:
    build: .
    command: ["worker"]
    environment:
      FLOWMATCH_DATABASE_URL: postgres://flowmatch:flowmatch@postgres:5432/flowmatch
      FLOWMATCH_DATA_DIR: /data
    volumes:
      - data:/data
    deploy:
      replicas: 3
    # SIGTERM: finish or hand back the running job within the grace period, then exit.
    stop_grace_period: 20s
    # No HTTP port: the image's health check (curl /healthz) does not apply to workers.
    healthcheck:
      disable: true
    depends_on:
      postgres: {condition: service_healthy}
      data-init: {condition: service_completed_successfully}

volumes:
  pgdata:
  data:
