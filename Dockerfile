# flowmatch HTTP service. Multi-stage: build with the Rust toolchain, run on a slim Debian as a
# non-root user with the data directory (SQLite file, meshes, results, eigenbases) as a volume.
# The last stage is the default target; `s3s-fs` is an S3 server stage for compose.yaml.
FROM rust:1-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs ./
COPY src ./src
COPY migrations ./migrations
COPY openapi.yaml ./
RUN cargo build --release --locked --bin flowmatch

# An S3 server for compose.yaml's test deployment (`docker build --target s3s-fs`): s3s-fs from
# crates.io, a bucket per directory of /s3. Not for production data: use S3 or your own server.
FROM rust:1-bookworm AS s3s-fs-build
RUN cargo install s3s-fs@0.14.1 --locked --features binary --root /usr/local
FROM debian:bookworm-slim AS s3s-fs
COPY --from=s3s-fs-build /usr/local/bin/s3s-fs /usr/local/bin/s3s-fs
ENTRYPOINT ["s3s-fs"]

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin flowmatch \
    && mkdir -p /data && chown flowmatch /data
COPY --from=build /src/target/release/flowmatch /usr/local/bin/flowmatch
USER flowmatch
WORKDIR /data
VOLUME ["/data"]
ENV FLOWMATCH_ADDR=0.0.0.0:8080 \
    FLOWMATCH_DATA_DIR=/data
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=3s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
ENTRYPOINT ["flowmatch"]
CMD ["serve"]
