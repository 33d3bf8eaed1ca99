"""iamri_client against a real iamri-server process (ctest python_client).

usage: test_iamri_client.py --server IAMRI_SERVER --data OPENCV_DOC_DATA_DIR
"""
import argparse
import hashlib
import os
import re
import subprocess
import sys
import tempfile
import threading
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import grpc  # noqa: E402
import numpy  # noqa: E402

from iamri_client import Client, IamriError  # noqa: E402

ARGS = None


def start_server(folder, flags=()):
    """An iamri-server on a free port with its data in `folder`; returns (process, port)."""
    server = subprocess.Popen(
        [ARGS.server, "--port=0", "--metrics-port=-1", "--workers=2",
         "--data-dir=" + os.path.join(folder, "data"), *flags],
        stderr=subprocess.PIPE, text=True)
    port = None
    for line in server.stderr:
        match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
        if match:
            port = match.group(1)
            break
    if port is None:
        raise RuntimeError("iamri-server did not start")
    # Keep reading its log so that it never blocks on a full pipe.
    threading.Thread(target=lambda: [None for _ in server.stderr], daemon=True).start()
    return server, port


class ClientAgainstServer(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.tmp = tempfile.TemporaryDirectory()
        cls.server, port = start_server(cls.tmp.name)
        cls.client = Client("127.0.0.1:" + port)
        cls.box = os.path.join(ARGS.data, "box.png")

    @classmethod
    def tearDownClass(cls):
        cls.client.close()
        cls.server.terminate()
        cls.server.wait(timeout=60)
        cls.tmp.cleanup()

    def test_templates_identify_stream_batch(self):
        info = self.client.register_template("box", self.box, display_name="Box",
                                             physical_size_mm=(120.0, 80.0))
        self.assertEqual((info.id, info.version, info.width, info.height), ("box", 1, 324, 223))
        self.assertEqual(info.physical_size_mm, (120.0, 80.0))
        self.assertEqual([t.id for t in self.client.list_templates()], ["box"])
        self.assertEqual(self.client.get_template("box").display_name, "Box")

        scene = os.path.join(ARGS.data, "box_in_scene.png")
        for frame in (scene, open(scene, "rb").read()):
            result = self.client.identify(frame, template_ids=["box"])
            self.assertEqual(len(result.detections), 1)
            d = result.detections[0]
            self.assertEqual(d.template_id, "box")
            self.assertEqual(len(d.homography), 3)
            self.assertEqual(len(d.outline), 4)
            self.assertGreater(d.inliers, 10)
            self.assertGreater(result.frame_features, 0)
            self.assertIn("total", result.timings_ms)
        # numpy arrays go as raw GRAY8 / BGR8 pixels: a flat frame holds no module.
        for pixels in (numpy.full((240, 320), 128, numpy.uint8),
                       numpy.full((240, 320, 3), 128, numpy.uint8)):
            self.assertEqual(self.client.identify(pixels).detections, [])

        frames = [scene, self.box, b"not an image"]
        streamed = list(self.client.identify_stream(frames))
        self.assertEqual([r.frame_id for r in streamed], [0, 1, 2])
        self.assertEqual(streamed[0].code, grpc.StatusCode.OK)
        self.assertEqual(len(streamed[0].result.detections), 1)
        self.assertEqual(streamed[2].code, grpc.StatusCode.INVALID_ARGUMENT)
        batched = sorted(self.client.batch(frames), key=lambda r: r.frame_id)
        self.assertEqual([r.code for r in batched], [r.code for r in streamed])

        self.client.delete_template("box")
        with self.assertRaises(IamriError) as error:
            self.client.get_template("box")
        self.assertEqual(error.exception.code, grpc.StatusCode.NOT_FOUND)

    def test_errors_carry_the_status_code(self):
        with self.assertRaises(IamriError) as error:
            self.client.register_template("bad id!", self.box)
        self.assertEqual(error.exception.code, grpc.StatusCode.INVALID_ARGUMENT)
        with self.assertRaises(ValueError):
            self.client.identify(numpy.zeros((4, 4), dtype=numpy.float32))


class ClientWithTlsAndToken(unittest.TestCase):
    """Mutual TLS with certificates made by openssl here, and a reader's token."""

    TOKEN = "python-reader-token-5d2e"

    def test_mutual_tls_and_reader_token(self):
        with tempfile.TemporaryDirectory() as tmp:
            def path(name):
                return os.path.join(tmp, name)

            def run(*argv):
                subprocess.run(argv, check=True, cwd=tmp, capture_output=True)

            for name in ("ca", "server", "client"):
                run("openssl", "genpkey", "-algorithm", "EC", "-pkeyopt",
                    "ec_paramgen_curve:P-256", "-out", name + ".key")
            run("openssl", "req", "-x509", "-new", "-key", "ca.key", "-out", "ca.pem", "-days",
                "2", "-subj", "/CN=python-test-ca")
            for name, extension in (("server", "subjectAltName=IP:127.0.0.1"),
                                    ("client", "extendedKeyUsage=clientAuth")):
                run("openssl", "req", "-new", "-key", name + ".key", "-out", name + ".csr",
                    "-subj", "/CN=" + name)
                with open(path(name + ".ext"), "w") as f:
                    f.write(extension + "\n")
                run("openssl", "x509", "-req", "-in", name + ".csr", "-CA", "ca.pem", "-CAkey",
                    "ca.key", "-CAcreateserial", "-days", "2", "-extfile", name + ".ext",
                    "-out", name + ".pem")
            with open(path("tokens"), "w") as f:
                f.write("reader %s python\n" % hashlib.sha256(self.TOKEN.encode()).hexdigest())
            server, port = start_server(tmp, [
                "--tls-cert=" + path("server.pem"), "--tls-key=" + path("server.key"),
                "--tls-client-ca=" + path("ca.pem"), "--auth-tokens=" + path("tokens")])
            try:
                target = "127.0.0.1:" + port
                tls = dict(tls_ca=path("ca.pem"), tls_cert=path("client.pem"),
                           tls_key=path("client.key"))
                with Client(target, token=self.TOKEN, **tls) as reader:
                    self.assertEqual(reader.list_templates(), [])
                    with self.assertRaises(IamriError) as error:
                        reader.register_template("box", os.path.join(ARGS.data, "box.png"))
                    self.assertEqual(error.exception.code, grpc.StatusCode.PERMISSION_DENIED)
                with Client(target, **tls) as anonymous:
                    with self.assertRaises(IamriError) as error:
                        anonymous.list_templates()
                    self.assertEqual(error.exception.code, grpc.StatusCode.UNAUTHENTICATED)
                with Client(target, token=self.TOKEN, tls_ca=path("ca.pem"),
                            timeout=5.0) as no_certificate:
                    with self.assertRaises(IamriError) as error:
                        no_certificate.list_templates()
                    self.assertEqual(error.exception.code, grpc.StatusCode.UNAVAILABLE)
            finally:
                server.terminate()
                server.wait(timeout=60)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True)
    parser.add_argument("--data", required=True)
    ARGS, rest = parser.parse_known_args()
    unittest.main(argv=[sys.argv[0]] + rest)
