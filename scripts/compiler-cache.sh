# Sourced by the build scripts: sets `launcher` to the CMake arguments that put ccache in front of
# the compiler when it is installed (empty otherwise). The cache's paths are taken relative to the
# checkout, so a fresh clone elsewhere (CI's) reuses what an earlier build of the same sources
# compiled.
launcher=()
if command -v ccache > /dev/null; then
  launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
  export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$root}"
  export CCACHE_MAXSIZE="${CCACHE_MAXSIZE:-20G}"
fi
