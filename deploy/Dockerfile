# iamri-server and the iamri command line in a small image.
#   docker build -f deploy/Dockerfile -t iamri:0.1.0 .       (from the repository's root)
# Build stage: Debian 12 with the project's build dependencies (scripts/install-deps.sh).
FROM debian:12 AS build
WORKDIR /src
COPY . .
RUN bash scripts/install-deps.sh \
 && cmake -S . -B build/image -DCMAKE_BUILD_TYPE=Release -DIAMRI_BUILD_TESTS=OFF \
 && cmake --build build/image -j "$(nproc)" --target iamri-server iamri \
 && install -D -m 0755 build/image/server/iamri-server /out/usr/local/bin/iamri-server \
 && install -D -m 0755 build/image/client/iamri /out/usr/local/bin/iamri

# Run stage: Debian 12 slim with only the shared libraries the two binaries load.
FROM debian:12-slim
# The Debian packages that hold the libraries iamri-server and iamri link (their own
# dependencies come with them). tests/deploy/check_runtime_packages.py compares this list with
# ldd of the built binaries mapped to packages by dpkg -S, so it cannot rot silently.
ARG RUNTIME_PACKAGES="\
 libabsl20220623 libc6 libcivetweb1 libgcc-s1 libgrpc29 libgrpc++1.51 libopencv-calib3d406 \
 libopencv-core406 libopencv-features2d406 libopencv-imgcodecs406 libopencv-imgproc406 \
 libopencv-video406 libopencv-videoio406 libpqxx-6.4 libprotobuf32 libsqlite3-0 libstdc++6 \
 zlib1g"
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends $RUNTIME_PACKAGES \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/iamri --shell /usr/sbin/nologin iamri \
 && install -d -o iamri -g iamri -m 0750 /var/lib/iamri
COPY --from=build /out/ /
USER 10001:10001
# The SQLite store when no --store is given; replicas share a PostgreSQL database instead.
VOLUME /var/lib/iamri
# gRPC, Prometheus /metrics.
EXPOSE 50051 9464
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
  CMD ["iamri", "health", "--server", "127.0.0.1:50051", "--deadline", "2"]
ENTRYPOINT ["iamri-server", "--listen=0.0.0.0", "--port=50051", "--metrics-port=9464", \
            "--data-dir=/var/lib/iamri"]
