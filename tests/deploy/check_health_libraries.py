#!/usr/bin/env python3
"""iamri-health, the image's HEALTHCHECK, adds next to nothing to the image: of the shared
libraries it loads, those iamri-server does not load weigh at most 4 MB, and none is the command
line's video input (OpenCV's videoio, with FFmpeg and GStreamer behind it).

deploy/Dockerfile copies into the image the libraries both binaries load (deploy/runtime-libs.sh);
iamri-health is `iamri health` linked --as-needed for this. deploy/test-image.sh checks the built
image itself (its size among them); this needs no image.

Usage: check_health_libraries.py IAMRI_SERVER IAMRI_HEALTH
"""
import os
import re
import subprocess
import sys

MAX_EXTRA_BYTES = 4 << 20
VIDEO_INPUT = ("libopencv_videoio", "libavcodec", "libavformat", "libgstreamer")


def loaded(binary):
    """soname -> path of every shared library `binary` loads."""
    out = subprocess.run(["ldd", binary], check=True, capture_output=True, text=True).stdout
    return {m.group(1): m.group(2) for m in re.finditer(r"^\s*(\S+) => (/\S+)", out, re.MULTILINE)}


def main():
    server, health = loaded(sys.argv[1]), loaded(sys.argv[2])
    extra = {name: path for name, path in health.items() if name not in server}
    extra_bytes = sum(os.path.getsize(os.path.realpath(p)) for p in extra.values())
    for name in sorted(extra):
        print(f"iamri-health also loads {name}")
    failures = []
    video = sorted(name for name in extra if name.startswith(VIDEO_INPUT))
    if video:
        failures.append(f"iamri-health loads the command line's video input: {' '.join(video)}")
    if extra_bytes > MAX_EXTRA_BYTES:
        failures.append(f"iamri-health's own libraries weigh {extra_bytes} bytes, more than "
                        f"{MAX_EXTRA_BYTES}")
    print(f"iamri-health loads {len(health)} libraries, iamri-server {len(server)}; "
          f"{len(extra)} of its own, {extra_bytes} bytes")
    for failure in failures:
        print("FAILED:", failure)
    print(f"{2 - len(failures)} passed, {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
