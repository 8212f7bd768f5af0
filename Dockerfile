# intersection-manager roadside daemon (`rsu serve`) as a container image.
#
# NOT BUILT HERE: the project machines have no Docker engine, so this file has been written and
# checked by reading only (multi-stage, non-root, HEALTHCHECK through the binary itself). Build
# it where Docker runs:
#   docker build -t intersection-manager .
#   docker run -p 8080:8080 -v /etc/rsu:/etc/rsu:ro \
#     -e RSU_SERVER_VEHICLE_JWT_PUBLIC_KEY_FILE=/etc/rsu/fleet.pub.pem \
#     -e RSU_SERVER_ADMIN_TOKEN=<16+ chars> \
#     -e RSU_SERVER_TLS_CERT_FILE=/etc/rsu/cert.pem -e RSU_SERVER_TLS_KEY_FILE=/etc/rsu/key.pem \
#     intersection-manager
# The image listens on 0.0.0.0:8080, which the daemon refuses without TLS, vehicle
# authentication (a JWT key or server.vehicle_tokens) and an admin token (or `--insecure`):
# set them with the RSU_SERVER_* variables above or a mounted --config file. The HEALTHCHECK
# reads the same variables, so it speaks TLS to the daemon and trusts its certificate.

# --- build stage -------------------------------------------------------------------------
FROM rust:1.95-bookworm AS build
WORKDIR /src
# Dependencies first, so they are cached while only the sources change.
COPY Cargo.toml Cargo.lock ./
COPY crates/intersection-core/Cargo.toml ./crates/intersection-core/
COPY benches ./benches
RUN mkdir -p src crates/intersection-core/src && echo 'fn main() {}' > src/main.rs \
    && echo '' > src/lib.rs && echo '' > crates/intersection-core/src/lib.rs \
    && cargo build --release --locked --bin rsu || true
COPY config ./config
COPY crates ./crates
COPY src ./src
RUN touch src/main.rs src/lib.rs crates/intersection-core/src/lib.rs \
    && cargo build --release --locked --bin rsu \
    && strip target/release/rsu

# --- runtime stage -----------------------------------------------------------------------
FROM debian:bookworm-slim
RUN groupadd --system rsu && useradd --system --gid rsu --home-dir /nonexistent \
        --shell /usr/sbin/nologin rsu
COPY --from=build /src/target/release/rsu /usr/local/bin/rsu
# The flight recorder writes under the working directory (recorder.dir is relative to it).
RUN mkdir -p /var/lib/rsu && chown rsu:rsu /var/lib/rsu
WORKDIR /var/lib/rsu
VOLUME /var/lib/rsu
USER rsu:rsu
ENV RSU_SERVER_LISTEN=0.0.0.0:8080 \
    RSU_LOG=info
EXPOSE 8080
# Liveness through the binary itself (no curl in the image); it probes 127.0.0.1 when the
# listen address is 0.0.0.0.
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 \
    CMD ["/usr/local/bin/rsu", "healthcheck"]
# SIGTERM (docker stop) shuts down gracefully: sockets closed with 1001, the tick in progress
# finished.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/rsu"]
CMD ["serve"]
