# holeplan service image.
#
# Users with registry access build everything here:
#   docker build -f deploy/Dockerfile -t holeplan .
# Where no registry is reachable, build the binary on the host and use a locally imported base:
#   cargo build --release
#   podman build -f deploy/Dockerfile --target prebuilt --build-arg BASE=localhost/holeplan-base .
ARG BASE=debian:bookworm-slim
ARG RUST_IMAGE=rust:1.95-slim-bookworm

FROM ${RUST_IMAGE} AS builder
WORKDIR /src
COPY . .
RUN cargo build --release --locked && cp target/release/holeplan /holeplan

# What both runtime images share: an unprivileged user, the ports, the health check.
FROM ${BASE} AS runtime-base
USER 10001:10001
ENV HOLEPLAN_GRPC_ADDR=0.0.0.0:50051 HOLEPLAN_HTTP_ADDR=0.0.0.0:8080 HOLEPLAN_LOG_FORMAT=json
EXPOSE 50051 8080
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s CMD ["/usr/local/bin/holeplan", "probe", "--url", "http://127.0.0.1:8080/healthz"]
ENTRYPOINT ["/usr/local/bin/holeplan"]
CMD ["serve"]

# Runtime from a binary built on the host (target/release/holeplan in the build context).
FROM runtime-base AS prebuilt
COPY target/release/holeplan /usr/local/bin/holeplan

# Runtime from the builder stage (the last stage: what a plain `docker build` makes).
FROM runtime-base AS runtime
COPY --from=builder /holeplan /usr/local/bin/holeplan
