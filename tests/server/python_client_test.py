#!/usr/bin/env python3
"""A Python client (Debian's python3-grpcio, stubs generated from our protos) registers a
template from a real photograph and identifies it in a real scene through iamri-server."""
import argparse
import os
import sys

import grpc

from server_process import ServerProcess


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True, help="path of the iamri-server binary")
    parser.add_argument("--stubs", required=True, help="folder of the generated Python stubs")
    parser.add_argument("--data", required=True, help="folder of the opencv-doc photographs")
    args = parser.parse_args()
    sys.path.insert(0, args.stubs)
    from iamri.v1 import frame_pb2, identification_service_pb2, identification_service_pb2_grpc
    from iamri.v1 import template_service_pb2, template_service_pb2_grpc

    with ServerProcess(args.server) as server:
        with grpc.insecure_channel(server.address) as channel:
            grpc.channel_ready_future(channel).result(timeout=30)
            templates = template_service_pb2_grpc.TemplateServiceStub(channel)
            identification = identification_service_pb2_grpc.IdentificationServiceStub(channel)
            with open(os.path.join(args.data, "box.png"), "rb") as f:
                box = f.read()
            registered = templates.RegisterTemplate(
                template_service_pb2.RegisterTemplateRequest(
                    id="box", display_name="box", image=frame_pb2.Image(encoded=box)),
                timeout=60)
            assert registered.template_info.version == 1, registered
            assert registered.template_info.feature_count >= 20, registered

            with open(os.path.join(args.data, "box_in_scene.png"), "rb") as f:
                scene = f.read()
            response = identification.Identify(
                identification_service_pb2.IdentifyRequest(
                    frame=frame_pb2.Image(encoded=scene)),
                timeout=60)
            assert len(response.detections) >= 1, response
            detection = response.detections[0]
            assert detection.template_id == "box", detection
            assert len(detection.homography) == 9, detection
            # The box lies in the left half of the 512 x 384 scene, centred near (190, 225).
            assert 140 < detection.center.x < 240 and 170 < detection.center.y < 280, detection

            try:
                identification.Identify(
                    identification_service_pb2.IdentifyRequest(
                        frame=frame_pb2.Image(encoded=b"not an image")),
                    timeout=60)
                raise AssertionError("garbage was accepted")
            except grpc.RpcError as error:
                assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, error
            print("python client: box found at (%.1f, %.1f) with %d inliers" %
                  (detection.center.x, detection.center.y, detection.inliers))
    return 0


if __name__ == "__main__":
    sys.exit(main())
