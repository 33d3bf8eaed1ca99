#!/usr/bin/env bash
# Installs the Debian 12 packages iamri builds, tests and benchmarks with; packages already
# present are skipped, so a provisioned machine runs no apt-get at all.
set -euo pipefail

packages=(
  build-essential cmake pkg-config git ca-certificates
  libopencv-dev libabsl-dev libeigen3-dev
  libgrpc++-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc
  libsqlite3-dev zlib1g-dev libpqxx-dev postgresql-15 python3-grpcio python3-protobuf python3-yaml
  libcivetweb-dev python3-grpc-tools libyaml-cpp-dev
  libgtest-dev libgmock-dev libbenchmark-dev nlohmann-json3-dev
  python3 python3-matplotlib python3-numpy valgrind
  libpng-dev libjpeg-dev libtiff-dev libwebp-dev openssl libssl-dev clang-14 libclang-rt-14-dev
  ninja-build
)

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
