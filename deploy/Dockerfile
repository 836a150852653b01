# The rackfocus image: one binary, `rackfocus`, as the entry point of every service
# (coordinator, worker, submit, status, health).
#
#   docker build -f deploy/Dockerfile -t rackfocus .      (from the repository's root)
#
# Build stage: a release build of the command line only, with the lock file as committed.
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin rackfocus \
    && install -m 0755 target/release/rackfocus /usr/local/bin/rackfocus

# Runtime stage: the binary, the system's CA roots (for https:// coordinators whose
# certificate a public CA signed) and a user that owns nothing but its data folder.
FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && groupadd --system --gid 10001 rackfocus \
    && useradd --system --uid 10001 --gid rackfocus --home-dir /data --shell /usr/sbin/nologin rackfocus \
    && install -d -o rackfocus -g rackfocus /data
COPY --from=build /usr/local/bin/rackfocus /usr/local/bin/rackfocus
USER 10001:10001
WORKDIR /data
VOLUME ["/data"]
EXPOSE 7878 9100
# Healthy when the coordinator at RACKFOCUS_COORDINATOR (default http://127.0.0.1:7878)
# answers gRPC health with SERVING; TLS and tokens come from the same flags and
# environment as the other commands (RACKFOCUS_TLS_CA, RACKFOCUS_TOKEN).
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 \
    CMD ["rackfocus", "health"]
ENTRYPOINT ["rackfocus"]
CMD ["--help"]
