# iamri-server, and iamri-health for the HEALTHCHECK, in a small image.
#   docker build -f deploy/Dockerfile -t iamri:0.1.0 .       (from the repository's root)
# deploy/test-image.sh builds it with buildah, runs it and checks it from outside.

# Build stage: Debian 12 with what compiling needs (scripts/install-deps.sh --build).
FROM debian:12 AS build
# Parallel compile jobs; 0 means one per core.
ARG BUILD_JOBS=0
WORKDIR /src
# The base's packages, before any install: runtime-libs.sh copies no library the run stage's
# base (the same Debian 12, slimmed) already holds.
RUN dpkg-query -W -f '${Package}\n' > /base-packages.txt
# Its own layer, so that a change of the sources reuses the installed packages.
COPY scripts/install-deps.sh scripts/install-deps.sh
RUN bash scripts/install-deps.sh --build && rm -rf /var/lib/apt/lists/*
COPY . .
RUN j="$BUILD_JOBS"; [ "$j" -gt 0 ] || j="$(nproc)"; \
    cmake -S . -B /tmp/build -DCMAKE_BUILD_TYPE=Release -DIAMRI_BUILD_TESTS=OFF \
 && cmake --build /tmp/build -j "$j" --target iamri-server iamri-health \
 && install -D -s -m 0755 /tmp/build/server/iamri-server /out/usr/local/bin/iamri-server \
 && install -D -s -m 0755 /tmp/build/client/iamri-health /out/usr/local/bin/iamri-health \
 && bash deploy/runtime-libs.sh /base-packages.txt /out /out/usr/local/bin/*

# Run stage: Debian 12 slim, the two binaries and the shared libraries they load.
FROM debian:12-slim
COPY --from=build /out/ /
RUN ldconfig \
 && groupadd --gid 10001 iamri \
 && useradd --uid 10001 --gid 10001 --home-dir /var/lib/iamri --no-create-home \
      --shell /usr/sbin/nologin iamri \
 && install -d -o iamri -g iamri -m 0750 /var/lib/iamri
USER 10001:10001
# The SQLite store when no --store is given; replicas share a PostgreSQL database instead.
VOLUME /var/lib/iamri
# gRPC, Prometheus /metrics.
EXPOSE 50051 9464
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
  CMD ["iamri-health", "--server", "127.0.0.1:50051", "--deadline", "2"]
# Both listen on every interface: a container is reached from outside it.
ENTRYPOINT ["iamri-server", "--listen=0.0.0.0", "--port=50051", "--metrics-listen=0.0.0.0", \
            "--metrics-port=9464", "--data-dir=/var/lib/iamri"]
