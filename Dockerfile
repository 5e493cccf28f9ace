# flowmatch HTTP service. Multi-stage: build with the Rust toolchain, run on a slim Debian as a
# non-root user with the data directory (SQLite file, meshes, results, eigenbases) as a volume.
FROM rust:1-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs ./
COPY src ./src
COPY migrations ./migrations
COPY openapi.yaml ./
RUN cargo build --release --locked --bin flowmatch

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
