#!/usr/bin/env python3
"""Bytes that are not the request message, sent raw (identity serializers) to every RPC of a
real iamri-server process: each call is answered INVALID_ARGUMENT naming the message type and
the size, and logged in one line (the call's request id, its code, the same message). On a
stream the frame read before the malformed message is answered, nothing after it is read, and
the stream ends INVALID_ARGUMENT (not OK). A valid request on the same channel still works."""
import argparse
import json
import os
import sys
import time

import grpc

from server_process import ServerProcess

MALFORMED = b"\xff\xff\xff\x0f"  # One tag of wire type 7, which does not exist: never a message.

UNARY = [
    ("TemplateService", "RegisterTemplate", "RegisterTemplateRequest"),
    ("TemplateService", "GetTemplate", "GetTemplateRequest"),
    ("TemplateService", "ListTemplates", "ListTemplatesRequest"),
    ("TemplateService", "DeleteTemplate", "DeleteTemplateRequest"),
    ("TemplateService", "RegisterModule", "RegisterModuleRequest"),
    ("TemplateService", "GetModule", "GetModuleRequest"),
    ("TemplateService", "ListModules", "ListModulesRequest"),
    ("TemplateService", "DeleteModule", "DeleteModuleRequest"),
    ("IdentificationService", "Identify", "IdentifyRequest"),
]
STREAMS = [
    ("IdentifyStream", "IdentifyStreamRequest"),
    ("BatchIdentify", "BatchIdentifyRequest"),
]


def rpc_lines(server, request_id):
    """The call log lines (--log-format json) of `request_id`, once there is one (waits up to
    10 s for the log reader; a line the server never writes fails the test)."""
    for _ in range(100):
        found = [json.loads(l) for l in server.log_lines()
                 if l.startswith("{") and request_id in l]
        found = [l for l in found if l.get("request_id") == request_id]
        if found:
            return found
        time.sleep(0.1)
    return []


def request_id(error):
    ids = [v for k, v in (error.trailing_metadata() or ()) if k == "x-request-id"]
    assert len(ids) == 1, error.trailing_metadata()
    return ids[0]


def check_logged(server, error, method):
    lines = rpc_lines(server, request_id(error))
    assert len(lines) == 1, lines
    line = lines[0]
    assert line["message"] == "rpc" and line["method"] == method, line
    assert line["code"] == "INVALID_ARGUMENT", line
    assert line["error"] == error.details(), (line, error.details())


def check_unary(channel, server, service, method, request_type):
    call = channel.unary_unary("/iamri.v1.%s/%s" % (service, method))
    try:
        call(MALFORMED, timeout=30)
        raise AssertionError("%s accepted malformed bytes" % method)
    except grpc.RpcError as error:
        assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, (method, error)
        expected = "the request is not a valid iamri.v1.%s protobuf (4 bytes)" % request_type
        assert error.details() == expected, (method, error.details())
        check_logged(server, error, method)
        print("%s: INVALID_ARGUMENT \"%s\", logged" % (method, error.details()))


def check_stream(channel, server, method, request_type, pb2, frame):
    before = getattr(pb2, request_type)(frame_id=7, frame=frame).SerializeToString()
    after = getattr(pb2, request_type)(frame_id=9, frame=frame).SerializeToString()
    call = channel.stream_stream("/iamri.v1.IdentificationService/%s" % method)
    answers = call(iter([before, MALFORMED, after]), timeout=60)
    frame_ids = []
    try:
        for answer in answers:
            frame_ids.append(pb2.FrameResult.FromString(answer).frame_id)
        raise AssertionError("%s ended OK after a malformed message" % method)
    except grpc.RpcError as error:
        assert error.code() == grpc.StatusCode.INVALID_ARGUMENT, (method, error)
        expected = ("stream message 2: the request is not a valid iamri.v1.%s protobuf "
                    "(4 bytes); the stream ends there, nothing after it was read" % request_type)
        assert error.details() == expected, (method, error.details())
        check_logged(server, error, method)
        assert frame_ids == [7], (method, frame_ids)
        print("%s: frame 7 answered, then INVALID_ARGUMENT \"%s\", logged" %
              (method, error.details()))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--server", required=True, help="path of the iamri-server binary")
    parser.add_argument("--stubs", required=True, help="folder of the generated Python stubs")
    parser.add_argument("--data", required=True, help="folder of the opencv-doc photographs")
    args = parser.parse_args()
    sys.path.insert(0, args.stubs)
    from iamri.v1 import frame_pb2, identification_service_pb2, template_service_pb2

    with open(os.path.join(args.data, "box.png"), "rb") as f:
        frame = frame_pb2.Image(encoded=f.read())
    with ServerProcess(args.server, ["--log-format=json"]) as server:
        with grpc.insecure_channel(server.address) as channel:
            grpc.channel_ready_future(channel).result(timeout=30)
            for service, method, request_type in UNARY:
                check_unary(channel, server, service, method, request_type)
            for method, request_type in STREAMS:
                check_stream(channel, server, method, request_type, identification_service_pb2,
                             frame)
            # The typed path is unchanged: a valid request on the same channel is answered.
            listed = channel.unary_unary(
                "/iamri.v1.TemplateService/ListTemplates",
                request_serializer=template_service_pb2.ListTemplatesRequest.SerializeToString,
                response_deserializer=template_service_pb2.ListTemplatesResponse.FromString)(
                    template_service_pb2.ListTemplatesRequest(), timeout=30)
            assert len(listed.templates) == 0, listed
    return 0


if __name__ == "__main__":
    sys.exit(main())
