#!/usr/bin/env python3
"""iamri-health, the image's HEALTHCHECK, loads no shared library that iamri-server does not.

deploy/Dockerfile copies into the image the libraries both binaries load (deploy/runtime-libs.sh);
iamri-health is `iamri health` linked --as-needed so that it adds none of its own (no video
input of the command line, with FFmpeg and GStreamer behind it). deploy/test-image.sh checks the
built image itself; this needs no image.

Usage: check_health_libraries.py IAMRI_SERVER IAMRI_HEALTH
"""
import re
import subprocess
import sys


def loaded(binary):
    out = subprocess.run(["ldd", binary], check=True, capture_output=True, text=True).stdout
    return {m.group(1) for m in re.finditer(r"^\s*(\S+) => ", out, re.MULTILINE)}


def main():
    server, health = loaded(sys.argv[1]), loaded(sys.argv[2])
    extra = sorted(health - server)
    for library in extra:
        print(f"FAILED: iamri-health loads {library}, which iamri-server does not")
    print(f"iamri-health loads {len(health)} libraries, iamri-server {len(server)}")
    print(f"{len(health) - len(extra)} passed, {len(extra)} failed")
    return 1 if extra else 0


if __name__ == "__main__":
    sys.exit(main())
