"""iamri_client against a real iamri-server process (ctest python_client).

usage: test_iamri_client.py --server IAMRI_SERVER --data OPENCV_DOC_DATA_DIR
"""
import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, ".."))
sys.path.insert(0, os.path.join(HERE, "..", "..", "tests", "server"))

import grpc  # noqa: E402
import numpy  # noqa: E402

from iamri.v1 import frame_pb2  # noqa: E402
from iamri_client import Camera, Client, IamriError, Module, ModuleFace, Transform  # noqa: E402
from server_process import ServerProcess  # noqa: E402

ARGS = None


class ClientAgainstServer(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = ServerProcess(ARGS.server)
        cls.client = Client(cls.server.address)
        cls.box = os.path.join(ARGS.data, "box.png")

    @classmethod
    def tearDownClass(cls):
        cls.client.close()
        assert cls.server.stop() == 0, "the server did not stop cleanly on SIGTERM"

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
            self.assertGreater(d.visible_fraction, 0.5)
            self.assertEqual(result.explanations, [])
            # Every stage, 0 ms included: an untracked frame without a lens spent none in
            # tracking or lens.
            self.assertEqual(set(result.timings_ms),
                             {f.name[:-len("_ms")] for f in
                              frame_pb2.StageTimings.DESCRIPTOR.fields})
            self.assertEqual(result.timings_ms["tracking"], 0.0)
        # numpy arrays go as raw GRAY8 / BGR8 pixels: a flat frame holds no module.
        for pixels in (numpy.full((240, 320), 128, numpy.uint8),
                       numpy.full((240, 320, 3), 128, numpy.uint8)):
            self.assertEqual(self.client.identify(pixels).detections, [])
        # explain: why the box is not in a flat frame.
        explained = self.client.identify(numpy.full((240, 320), 128, numpy.uint8),
                                         template_ids=["box"], explain=True)
        self.assertEqual([e.template_id for e in explained.explanations], ["box"])
        rejected = explained.explanations[0].rejected
        self.assertGreater(len(rejected), 0)
        self.assertEqual(rejected[0].stage, "too_few_matches")
        self.assertEqual(rejected[0].outline, [])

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

    def test_pose_and_template_version(self):
        info = self.client.register_template("posed", self.box, physical_size_mm=(120.0, 80.0))
        self.addCleanup(self.client.delete_template, "posed")
        scene = os.path.join(ARGS.data, "box_in_scene.png")
        camera = Camera(fx=600.0, fy=600.0, cx=255.5, cy=191.5)  # box_in_scene is 512 x 384.
        plain = self.client.identify(scene, template_ids=["posed"]).detections
        self.assertEqual(len(plain), 1)
        self.assertIsNone(plain[0].pose)  # No camera, no pose.
        self.assertEqual(plain[0].template_version, 1)

        posed = self.client.identify(scene, template_ids=["posed"], camera=camera).detections
        self.assertEqual(len(posed), 1)
        pose = posed[0].pose
        self.assertIsNotNone(pose)
        rotation = numpy.array(pose.rotation)
        self.assertLess(numpy.abs(rotation @ rotation.T - numpy.eye(3)).max(), 1e-6)
        self.assertAlmostEqual(numpy.linalg.det(rotation), 1.0, places=6)
        x, y, z = pose.translation_mm
        self.assertGreater(z, 0.0)
        # The module's centre seen through the pose lands where the homography maps the
        # template's centre.
        seen = (camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy)
        centre = [(info.width - 1) / 2, (info.height - 1) / 2, 1]
        mapped = numpy.array(posed[0].homography) @ centre
        self.assertLess(numpy.hypot(seen[0] - mapped[0] / mapped[2],
                                    seen[1] - mapped[1] / mapped[2]), 2.0)
        self.assertLess(pose.reprojection_px, 3.0)
        streamed = list(self.client.identify_stream([scene], template_ids=["posed"],
                                                    camera=camera))
        self.assertIsNotNone(streamed[0].result.detections[0].pose)

        # Overwriting gives the id a new version, which the detections then name.
        self.client.register_template("posed", self.box, physical_size_mm=(240.0, 160.0),
                                      overwrite=True)
        again = self.client.identify(scene, template_ids=["posed"], camera=camera).detections
        self.assertEqual(again[0].template_version, 2)
        self.assertAlmostEqual(again[0].pose.translation_mm[2] / z, 2.0, places=3)

    def test_fisheye_camera_from_camera_info(self):
        with tempfile.TemporaryDirectory() as folder:
            good = os.path.join(folder, "t265.yaml")
            with open(good, "w", encoding="utf-8") as f:
                f.write("image_width: 848\nimage_height: 800\ncamera_matrix:\n  rows: 3\n"
                        "  cols: 3\n  data: [284.9, 0, 425.2, 0, 286.1, 398.2, 0, 0, 1]\n"
                        "distortion_model: equidistant\ndistortion_coefficients:\n"
                        "  rows: 1\n  cols: 4\n  data: [-0.00659, 0.04348, -0.04098, 0.00768]\n")
            camera = Camera.from_camera_info(good)
            self.assertEqual(camera.lens, "fisheye")
            self.assertEqual((camera.fx, camera.fy, camera.cx, camera.cy),
                             (284.9, 286.1, 425.2, 398.2))
            self.assertEqual(camera.distortion, (-0.00659, 0.04348, -0.04098, 0.00768))
            self.assertIsNone(Transform.camera_mount_from_camera_info(good))
            mounted = os.path.join(folder, "mounted.yaml")
            with open(good, encoding="utf-8") as f, open(mounted, "w", encoding="utf-8") as m:
                m.write(f.read() + "camera_mount:\n  rotation: [0, 0, 1, -1, 0, 0, 0, -1, 0]\n"
                        "  translation_mm: [100, 0, 300]\n")
            mount = Transform.camera_mount_from_camera_info(mounted)
            self.assertEqual(mount.rotation, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
            self.assertEqual(mount.translation_mm, (100, 0, 300))
            with open(mounted, "a", encoding="utf-8") as m:
                m.write("  translation: [1, 2, 3]\n")
            with self.assertRaises(ValueError) as error:
                Transform.camera_mount_from_camera_info(mounted)
            self.assertIn("translation", str(error.exception))
            bad = os.path.join(folder, "bad.yaml")
            with open(bad, "w", encoding="utf-8") as f:
                f.write("image_width: 848\ncamera_matrix:\n  data: [1, 0, 1\n")
            with self.assertRaises(ValueError) as error:
                Camera.from_camera_info(bad)
            self.assertIn("line", str(error.exception))
        # The lens reaches the server: a fisheye takes exactly k1..k4.
        self.client.register_template("lensed", self.box)
        self.addCleanup(self.client.delete_template, "lensed")
        scene = os.path.join(ARGS.data, "box_in_scene.png")
        self.client.identify(scene, template_ids=["lensed"],
                             camera=Camera(fx=600.0, fy=600.0, cx=255.5, cy=191.5,
                                           distortion=(0.0, 0.0, 0.0, 0.0), lens="fisheye"))
        with self.assertRaises(IamriError) as refused:
            self.client.identify(scene, template_ids=["lensed"],
                                 camera=Camera(fx=600.0, fy=600.0, cx=255.5, cy=191.5,
                                               distortion=(0.0, 0.0, 0.0, 0.0, 0.0),
                                               lens="fisheye"))
        self.assertEqual(refused.exception.code, grpc.StatusCode.INVALID_ARGUMENT)

    def test_modules_registered_listed_and_deleted(self):
        self.client.register_template("crm.front", self.box, physical_size_mm=(120.0, 80.0))
        self.addCleanup(self.client.delete_template, "crm.front")
        front = Transform([[1, 0, 0], [0, 0, -1], [0, 1, 0]], (0.0, -40.0, 0.0))
        module = Module("crm", [ModuleFace("front", "crm.front", front)], display_name="CRM")
        held = self.client.register_module(module)
        self.assertEqual((held.id, held.version, held.display_name), ("crm", 1, "CRM"))
        self.assertGreater(held.registered_unix_ms, 0)
        self.assertEqual(held.faces[0].placement, front)
        self.assertEqual([m.id for m in self.client.list_modules()], ["crm"])
        self.assertEqual(self.client.get_module("crm").faces[0].template_id, "crm.front")
        module.display_name = "renamed"
        self.assertEqual(self.client.register_module(module, overwrite=True).version, 2)
        # A face's template stays while the module has it.
        with self.assertRaises(IamriError) as error:
            self.client.delete_template("crm.front")
        self.assertEqual(error.exception.code, grpc.StatusCode.FAILED_PRECONDITION)
        self.client.delete_module("crm")
        with self.assertRaises(IamriError) as error:
            self.client.get_module("crm")
        self.assertEqual(error.exception.code, grpc.StatusCode.NOT_FOUND)
        with self.assertRaises(IamriError) as error:
            self.client.register_module(Module("bad id!", module.faces))
        self.assertEqual(error.exception.code, grpc.StatusCode.INVALID_ARGUMENT)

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
            os.chmod(path("tokens"), 0o600)  # the server refuses a group-writable one
            flags = ["--tls-cert=" + path("server.pem"), "--tls-key=" + path("server.key"),
                     "--tls-client-ca=" + path("ca.pem"), "--auth-tokens=" + path("tokens")]
            with ServerProcess(ARGS.server, flags) as server:
                target = server.address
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


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True)
    parser.add_argument("--data", required=True)
    ARGS, rest = parser.parse_known_args()
    unittest.main(argv=[sys.argv[0]] + rest)
