#!/usr/bin/env bash
# The image's build stage (deploy/Dockerfile): copies into OUT every shared library that the
# given binaries load (ldd) and that no package of the base image holds, with each owning Debian
# package's copyright file, and lists those packages and their versions in
# OUT/usr/share/iamri/runtime-packages.txt.
#
# Why not apt-get in the run stage: Debian's OpenCV packages depend on far more than the binaries
# load (libopencv-core406 on libglx0, hence Mesa and LLVM; libopencv-imgcodecs406 on GDAL's data
# packages), which took the image to 1.02 GB. These are the same Debian builds, copied as loaded.
#
# Usage: runtime-libs.sh BASE_PACKAGES_FILE OUT BINARY...
#   BASE_PACKAGES_FILE: the base image's packages, one a line (dpkg-query before any install).
set -euo pipefail
base_packages="$1"
out="$2"
shift 2

libdir="$out/usr/lib/$(gcc -print-multiarch)"
mkdir -p "$libdir" "$out/usr/share/iamri"
mapfile -t libraries < <(ldd "$@" | awk '/ => \// {print $3}' | sort -u)
if ldd "$@" | grep "not found" >&2; then exit 1; fi
# dpkg knows a merged-/usr file under the path its package installed it at: ask for every
# spelling at once (one dpkg -S reads the file lists once).
candidates=()
for library in "${libraries[@]}"; do
  for p in "$library" "$(readlink -f "$library")"; do
    candidates+=("$p" "/usr$p" "${p#/usr}")
  done
done
declare -A owner=()
while IFS= read -r line; do
  owner["${line#*: }"]="${line%%[:,]*}"
done < <(dpkg -S "${candidates[@]}" 2>/dev/null || true)

declare -A copied_packages=()
for library in "${libraries[@]}"; do
  real="$(readlink -f "$library")"
  package=""
  for p in "$library" "$real"; do
    for c in "$p" "/usr$p" "${p#/usr}"; do
      if [ -z "$package" ] && [ -n "${owner[$c]:-}" ]; then package="${owner[$c]}"; fi
    done
  done
  if [ -z "$package" ]; then
    echo "runtime-libs: $library belongs to no Debian package" >&2
    exit 1
  fi
  if grep -qx "$package" "$base_packages"; then continue; fi
  # The file under the name the loader looks for (its soname), symbolic links resolved.
  cp "$real" "$libdir/$(basename "$library")"
  copied_packages[$package]=1
done
for package in "${!copied_packages[@]}"; do
  install -D -m 0644 "/usr/share/doc/$package/copyright" "$out/usr/share/doc/$package/copyright"
done
printf '%s\n' "${!copied_packages[@]}" | sort |
  xargs dpkg-query -W -f '${Package} ${Version}\n' > "$out/usr/share/iamri/runtime-packages.txt"
echo "runtime-libs: $(find "$libdir" -type f | wc -l) libraries of" \
     "${#copied_packages[@]} packages, $(du -sh "$libdir" | cut -f1)"
