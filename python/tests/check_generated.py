"""Regenerates the committed iamri.v1 Python modules from proto/ with python3-grpc-tools into a
temporary folder and fails on any difference (ctest python_generated_code)."""
import filecmp
import os
import subprocess
import sys
import tempfile

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
PROTOS = ["iamri/v1/frame.proto", "iamri/v1/template_service.proto",
          "iamri/v1/identification_service.proto"]

with tempfile.TemporaryDirectory() as out:
    subprocess.run([sys.executable, "-m", "grpc_tools.protoc", "-I", os.path.join(ROOT, "proto"),
                    "--python_out=" + out, "--grpc_python_out=" + out] + PROTOS, check=True)
    committed = os.path.join(ROOT, "python", "iamri", "v1")
    generated = os.path.join(out, "iamri", "v1")
    names = sorted(n for n in os.listdir(generated) if n.endswith(".py"))
    _, mismatch, errors = filecmp.cmpfiles(committed, generated, names, shallow=False)
    if mismatch or errors:
        print("python/iamri/v1 differs from proto/ in", mismatch + errors,
              "- regenerate: python3 -m grpc_tools.protoc -I proto --python_out=python "
              "--grpc_python_out=python " + " ".join(PROTOS))
        sys.exit(1)
    print("python/iamri/v1 matches proto/:", ", ".join(names))
