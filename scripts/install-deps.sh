#!/usr/bin/env bash
# Installs the Debian 12 packages iamri builds, tests and benchmarks with; packages already
# present are skipped, so a provisioned machine runs no apt-get at all.
#   --build  only what compiling iamri-server and the iamri command line needs (the image's
#            build stage, deploy/Dockerfile): no database server, test, benchmark, sanitizer or
#            image tools.
set -euo pipefail

build_packages=(
  build-essential cmake pkg-config ca-certificates
  libopencv-dev libabsl-dev libeigen3-dev
  libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc
  libsqlite3-dev zlib1g-dev libpqxx-dev libcivetweb-dev nlohmann-json3-dev libyaml-cpp-dev
  libpng-dev libjpeg-dev libtiff-dev libwebp-dev libssl-dev
)
# Tests, benchmarks, sanitizers, fuzzing, and deploy/test-image.sh (buildah, mmdebstrap).
more_packages=(
  git postgresql-15 python3-grpcio python3-protobuf python3-yaml python3-grpc-tools
  libgtest-dev libgmock-dev libbenchmark-dev
  python3 python3-matplotlib python3-numpy valgrind
  openssl clang-14 libclang-rt-14-dev
  ninja-build buildah mmdebstrap clang-format-14
)

case "${1:-}" in
  --build) packages=("${build_packages[@]}") ;;
  "") packages=("${build_packages[@]}" "${more_packages[@]}") ;;
  *) echo "usage: install-deps.sh [--build]" >&2; exit 2 ;;
esac

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#packages[@]} packages present"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then
  sudo_cmd=(sudo)
fi
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
