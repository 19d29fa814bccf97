# syntax=docker/dockerfile:1
# Build: docker build -t ivnn .
# Run:   docker run -p 8080:8080 -v ivnn-data:/data -e IVNN_API_TOKEN=change-me ivnn
# (a non-loopback bind without a token is refused; IVNN_INSECURE_NO_AUTH=true opts out)

FROM rust:1.95-bookworm AS build
WORKDIR /src
# Dependencies first, so source edits do not rebuild them.
COPY Cargo.toml Cargo.lock ./
RUN mkdir -p src benches openapi \
 && echo 'fn main() {}' > src/main.rs && touch src/lib.rs benches/lm.rs openapi/openapi.yaml \
 && cargo build --release --locked --bin ivnn || true
COPY . .
RUN touch src/main.rs src/lib.rs && cargo build --release --locked --bin ivnn \
 && strip target/release/ivnn

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin ivnn \
 && mkdir -p /data && chown ivnn /data
COPY --from=build /src/target/release/ivnn /usr/local/bin/ivnn
USER ivnn
# `docker stop` sends SIGTERM and kills after 10 s: the grace period ends before that, so
# running jobs are handed back to the queue, not cut off (raise both together).
ENV IVNN_BIND=0.0.0.0:8080 \
    IVNN_DATA_DIR=/data \
    IVNN_SHUTDOWN_GRACE=8 \
    RUST_LOG=info
STOPSIGNAL SIGTERM
VOLUME /data
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
  CMD ["/usr/local/bin/ivnn", "healthcheck"]
ENTRYPOINT ["/usr/local/bin/ivnn"]
CMD ["serve"]
