# motion-design: the HTTP service in a small image.
# Build: docker build -t motion-design .   Run: docker run -p 8080:8080 motion-design

# Pinned toolchain, with cargo-chef so that dependencies build in their own cached layer.
FROM rust:1.95.0-slim-bookworm AS chef
RUN cargo install cargo-chef --locked --version 0.1.78
WORKDIR /app

FROM chef AS planner
COPY . .
RUN cargo chef prepare --recipe-path recipe.json

FROM chef AS builder
COPY --from=planner /app/recipe.json recipe.json
RUN cargo chef cook --release --locked --recipe-path recipe.json
COPY . .
RUN cargo build --release --locked --bin motion-design

# Runtime: glibc and libgcc only, no shell, a non-root user.
FROM gcr.io/distroless/cc-debian12:nonroot
COPY --from=builder /app/target/release/motion-design /usr/local/bin/motion-design
# The same configuration path as everywhere else: the environment variable.
ENV MOTION_DESIGN_LISTEN=0.0.0.0:8080
EXPOSE 8080
# Numeric, so that Kubernetes can verify runAsNonRoot (65532 is distroless's nonroot).
USER 65532:65532
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 \
    CMD ["/usr/local/bin/motion-design", "healthcheck", "--url", "http://127.0.0.1:8080/healthz"]
# Exec form: SIGTERM reaches the server itself, which drains and exits 0.
ENTRYPOINT ["/usr/local/bin/motion-design"]
CMD ["serve"]
