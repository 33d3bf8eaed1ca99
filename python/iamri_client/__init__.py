"""Python client of the iamri identification server (iamri.v1 over gRPC).

Uses Debian's python3-grpcio and python3-protobuf; numpy only when frames are numpy arrays.
The iamri.v1 modules beside this package (python/iamri/v1/*_pb2*.py) are generated from proto/
by python3-grpc-tools and committed; tests/python regenerates them and fails on any difference.

    from iamri_client import Client
    client = Client("localhost:50051")
    client.register_template("crm-1", "module.png", display_name="CRM module")
    for d in client.identify("frame.png").detections:
        print(d.template_id, d.center, d.score)

Modules (a body whose faces are registered templates placed on it):

    client.register_template("crm-07.top", "top.png", physical_size_mm=(425, 270))
    client.register_module(Module("crm-07", [ModuleFace("top", "crm-07.top",
        Transform([[1, 0, 0], [0, -1, 0], [0, 0, -1]], (0, 0, 90)))], display_name="CRM 7"))
    result = client.identify("frame.png", camera=Camera(600, 600, 424, 400),
                             camera_mount=Transform([[0, 0, 1], [-1, 0, 0], [0, -1, 0]],
                                                    (100, 0, 50)))
    for m in result.modules:
        print(m.module_id, m.faces, m.module_pose, m.guidance)
"""
from __future__ import annotations

import dataclasses
import os
from typing import Iterable, Iterator, List, Optional, Sequence, Tuple, Union

import grpc

from iamri.v1 import frame_pb2
from iamri.v1 import identification_service_pb2 as identification_pb2
from iamri.v1 import identification_service_pb2_grpc as identification_grpc
from iamri.v1 import template_service_pb2 as template_pb2
from iamri.v1 import template_service_pb2_grpc as template_grpc

__all__ = ["Camera", "Client", "Detection", "FrameResult", "Guidance", "IamriError",
           "IdentifyResult", "Module", "ModuleDetection", "ModuleFace", "Pose", "TemplateInfo",
           "Transform"]

# A frame or template image: encoded file bytes, a path to an image file, or a numpy array of
# 8-bit gray (H x W) or BGR (H x W x 3) pixels.
Image = Union[bytes, str, os.PathLike, "numpy.ndarray"]
Point = Tuple[float, float]


class IamriError(Exception):
    """A failed call: `code` is the grpc.StatusCode, `message` the server's explanation."""

    def __init__(self, code: grpc.StatusCode, message: str):
        super().__init__(f"{code.name}: {message}")
        self.code = code
        self.message = message


@dataclasses.dataclass
class Camera:
    """Intrinsics (pixels) and the lens: "pinhole" with OpenCV's distortion k1, k2, p1, p2[, k3[,
    k4, k5, k6]] (none, 4, 5 or 8 values), or "fisheye" with k1..k4 (cv::fisheye's equidistant
    model). With a lens, frames are identified in its rectified image (Camera.from_camera_info
    reads a ROS camera_info YAML file)."""
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: Sequence[float] = ()
    lens: str = "pinhole"

    # ROS distortion_model -> (lens, number of coefficients).
    _ROS_MODELS = {"plumb_bob": ("pinhole", 5), "rational_polynomial": ("pinhole", 8),
                   "equidistant": ("fisheye", 4)}

    @classmethod
    def from_camera_info(cls, path: Union[str, os.PathLike]) -> "Camera":
        """The camera of a ROS camera_info YAML file (camera_matrix.data, distortion_model,
        distortion_coefficients.data). ValueError naming the file and the problem."""
        import yaml  # Debian's python3-yaml; only this reader needs it.
        try:
            with open(path, encoding="utf-8") as f:
                info = yaml.safe_load(f)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f", line {mark.line + 1}" if mark is not None else ""
            raise ValueError(f"camera file {path}{where}: {e}") from e
        try:
            k = [float(v) for v in info["camera_matrix"]["data"]]
            model = info["distortion_model"]
            coefficients = [float(v) for v in info["distortion_coefficients"]["data"] or []]
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"camera file {path}: missing or malformed {e}") from e
        if len(k) != 9 or k[1] != 0 or k[3] != 0 or k[6:] != [0, 0, 1]:
            raise ValueError(f"camera file {path}: camera_matrix.data must be fx, 0, cx, 0, fy, "
                             "cy, 0, 0, 1")
        if model not in cls._ROS_MODELS:
            raise ValueError(f"camera file {path}: distortion_model {model!r} is none of "
                             + ", ".join(cls._ROS_MODELS))
        lens, count = cls._ROS_MODELS[model]
        if len(coefficients) != count and not (model == "plumb_bob" and not coefficients):
            raise ValueError(f"camera file {path}: {model} takes {count} distortion "
                             f"coefficients, got {len(coefficients)}")
        return cls(fx=k[0], fy=k[4], cx=k[2], cy=k[5], distortion=tuple(coefficients), lens=lens)


@dataclasses.dataclass
class Pose:
    """x_camera = rotation x_module + translation_mm (OpenCV camera frame; module frame: origin
    at the template centre, x along its columns, y along its rows, millimetres)."""
    rotation: List[List[float]]  # 3 x 3.
    translation_mm: Tuple[float, float, float]
    reprojection_px: float  # RMS reprojection error of the points it was fitted to.
    ambiguous: bool  # The two planar solutions explain the points about equally well.


@dataclasses.dataclass
class Detection:
    template_id: str
    template_version: int  # TemplateInfo.version of the template that matched.
    homography: List[List[float]]  # 3 x 3, template pixels -> frame pixels, h33 = 1.
    outline: List[Point]  # Frame pixels.
    center: Point
    matches: int
    inliers: int
    score: float
    # The share of the face seen (inside the frame, agreeing with the template), in [0, 1].
    visible_fraction: float = 1.0
    # With a camera in the call and a template with a physical size.
    pose: Optional[Pose] = None
    # In a stream with tracking: the module's track (> 0, stable while it stays in view) and
    # whether its track found it (True) or the whole frame did (False).
    track_id: int = 0
    tracked: bool = False


@dataclasses.dataclass
class RejectedCandidate:
    # "too_few_matches", "robust_fit", "outline_implausible", "verification", "duplicate".
    stage: str
    reason: str  # What the stage said.
    matches: int
    inliers: int
    score: float
    visible_fraction: float
    outline: List[Point]  # The candidate model's outline, frame pixels; empty without a model.
    center: Optional[Point]


@dataclasses.dataclass
class TemplateExplanation:
    template_id: str
    rejected: List[RejectedCandidate]  # The best rejected candidates, most inliers first.


@dataclasses.dataclass
class Transform:
    """A rigid motion, millimetres: x_to = rotation x_from + translation_mm. A face's placement
    (face frame -> module frame) and a camera mount (camera frame -> observer frame: x forward,
    y left, z up)."""
    rotation: List[List[float]]  # 3 x 3, a rotation.
    translation_mm: Tuple[float, float, float]

    @classmethod
    def camera_mount_from_camera_info(cls, path: Union[str, os.PathLike]) -> Optional["Transform"]:
        """The camera mount of a ROS camera_info YAML file (iamri's key beside ROS's, as the
        command line's --camera-file reads it: camera_mount: {rotation: [9 numbers, row-major],
        translation_mm: [3]}); None when the file has none. ValueError naming the file and the
        problem."""
        import yaml  # Debian's python3-yaml; only this reader needs it.
        try:
            with open(path, encoding="utf-8") as f:
                info = yaml.safe_load(f)
        except yaml.YAMLError as e:
            mark = getattr(e, "problem_mark", None)
            where = f", line {mark.line + 1}" if mark is not None else ""
            raise ValueError(f"camera file {path}{where}: {e}") from e
        mount = info.get("camera_mount") if isinstance(info, dict) else None
        if mount is None:
            return None
        try:
            unknown = set(mount) - {"rotation", "translation_mm"}
            r = [float(v) for v in mount["rotation"]]
            t = [float(v) for v in mount["translation_mm"]]
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"camera file {path}: missing or malformed camera_mount {e}") from e
        if unknown:
            raise ValueError(f"camera file {path}: camera_mount: unknown key "
                             + ", ".join(sorted(unknown)))
        if len(r) != 9 or len(t) != 3:
            raise ValueError(f"camera file {path}: camera_mount takes rotation (9 numbers) and "
                             "translation_mm (3)")
        return cls([r[0:3], r[3:6], r[6:9]], (t[0], t[1], t[2]))


@dataclasses.dataclass
class ModuleFace:
    id: str  # Unique within the module.
    template_id: str  # The registered template (with a physical size) that shows the face.
    placement: Transform  # Face frame -> module frame.


@dataclasses.dataclass
class Module:
    id: str  # Validated like a template id.
    faces: List[ModuleFace]
    display_name: str = ""
    version: int = 0  # Set by the server: 1 at registration, +1 per overwrite.
    registered_unix_ms: int = 0


@dataclasses.dataclass
class Guidance:
    """Seen from the observer (x forward, y left, z up)."""
    distance_mm: float  # To the module's origin.
    bearing_deg: float  # Positive to the left of the observer's x.
    elevation_deg: float  # Positive up.
    yaw_deg: float  # Of the module's x axis about the observer's z from its x.


@dataclasses.dataclass
class ModuleDetection:
    module_id: str
    module_version: int
    faces: List[str]  # Face ids seen, most inliers first.
    face_detections: List[Detection]  # face_detections[i] is faces[i]'s.
    # Module frame in the camera frame, with a camera in the call.
    module_pose: Optional[Pose] = None
    # Module frame in the observer's frame and the docking guidance, with a camera mount.
    observer_pose: Optional[Transform] = None
    guidance: Optional[Guidance] = None
    track_id: int = 0


@dataclasses.dataclass
class IdentifyResult:
    detections: List[Detection]
    timings_ms: dict  # Every stage name (decode, pyramid, ..., queue) -> milliseconds, 0 included.
    frame_features: int
    # With identify(..., explain=True): why templates were not found, per template.
    explanations: List[TemplateExplanation] = dataclasses.field(default_factory=list)
    # Registered modules found; their faces' detections are there, not in `detections`.
    modules: List[ModuleDetection] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class FrameResult:
    frame_id: int
    code: grpc.StatusCode  # OK when the frame was identified.
    message: str
    skipped: bool  # Stale frame of a stream, skipped by the server.
    result: Optional[IdentifyResult]


@dataclasses.dataclass
class TemplateInfo:
    id: str
    display_name: str
    version: int
    feature_count: int
    width: int
    height: int
    outline: List[Point]
    physical_size_mm: Optional[Tuple[float, float]]
    registered_unix_ms: int


_CODES = {code.value[0]: code for code in grpc.StatusCode}


def _image(image: Image) -> frame_pb2.Image:
    if isinstance(image, (bytes, bytearray)):
        return frame_pb2.Image(encoded=bytes(image))
    if isinstance(image, (str, os.PathLike)):
        with open(image, "rb") as f:
            return frame_pb2.Image(encoded=f.read())
    import numpy  # Only needed for pixel arrays.

    pixels = numpy.ascontiguousarray(image)
    if pixels.dtype != numpy.uint8 or pixels.ndim not in (2, 3) or (
            pixels.ndim == 3 and pixels.shape[2] != 3):
        raise ValueError("pixel arrays must be uint8, H x W (gray) or H x W x 3 (BGR)")
    pixel_format = frame_pb2.PIXEL_FORMAT_GRAY8 if pixels.ndim == 2 else frame_pb2.PIXEL_FORMAT_BGR8
    return frame_pb2.Image(raw=frame_pb2.RawImage(
        width=pixels.shape[1], height=pixels.shape[0], format=pixel_format, data=pixels.tobytes()))


def _point(p) -> Point:
    return (p.x, p.y)


def _rows3(values) -> List[List[float]]:
    v = list(values)
    return [v[0:3], v[3:6], v[6:9]] if len(v) == 9 else []


def _pose(p) -> Optional[Pose]:
    if len(p.rotation) != 9 or len(p.translation_mm) != 3:
        return None
    return Pose(rotation=_rows3(p.rotation), translation_mm=tuple(p.translation_mm),
                reprojection_px=p.reprojection_px, ambiguous=p.ambiguous)


def _detection(d) -> Detection:
    return Detection(template_id=d.template_id, template_version=d.template_version,
                     homography=_rows3(d.homography),
                     outline=[_point(p) for p in d.outline], center=_point(d.center),
                     matches=d.matches, inliers=d.inliers, score=d.score,
                     visible_fraction=d.visible_fraction,
                     pose=_pose(d.pose) if d.HasField("pose") else None,
                     track_id=d.track_id, tracked=d.tracked)


_STAGE_PREFIX = "REJECTION_STAGE_"


def _rejected(c) -> RejectedCandidate:
    stage = frame_pb2.RejectionStage.Name(c.stage)
    return RejectedCandidate(stage=stage[len(_STAGE_PREFIX):].lower(), reason=c.reason,
                             matches=c.matches, inliers=c.inliers, score=c.score,
                             visible_fraction=c.visible_fraction,
                             outline=[_point(p) for p in c.outline],
                             center=_point(c.center) if c.HasField("center") else None)


def _transform(t) -> Optional[Transform]:
    if len(t.rotation) != 9 or len(t.translation_mm) != 3:
        return None
    return Transform(rotation=_rows3(t.rotation), translation_mm=tuple(t.translation_mm))


def _transform_pb(t: Transform) -> frame_pb2.RigidTransform:
    return frame_pb2.RigidTransform(rotation=[v for row in t.rotation for v in row],
                                    translation_mm=list(t.translation_mm))


def _module_detection(m) -> ModuleDetection:
    g = m.guidance
    return ModuleDetection(
        module_id=m.module_id, module_version=m.module_version, faces=list(m.faces),
        face_detections=[_detection(d) for d in m.face_detections],
        module_pose=_pose(m.module_pose) if m.HasField("module_pose") else None,
        observer_pose=_transform(m.observer_pose) if m.HasField("observer_pose") else None,
        guidance=(Guidance(g.distance_mm, g.bearing_deg, g.elevation_deg, g.yaw_deg)
                  if m.HasField("guidance") else None),
        track_id=m.track_id)


def _module(m) -> Module:
    return Module(id=m.id, display_name=m.display_name, version=m.version,
                  registered_unix_ms=m.registered_unix_ms,
                  faces=[ModuleFace(f.id, f.template_id, _transform(f.placement))
                         for f in m.faces])


def _result(response) -> IdentifyResult:
    # Every stage of StageTimings, 0 ms included (proto3 leaves zeros out of ListFields).
    timings = {field.name[:-len("_ms")]: getattr(response.timings, field.name)
               for field in response.timings.DESCRIPTOR.fields}
    explanations = [TemplateExplanation(template_id=e.template_id,
                                        rejected=[_rejected(c) for c in e.rejected])
                    for e in response.explanations]
    return IdentifyResult(detections=[_detection(d) for d in response.detections],
                          timings_ms=timings, frame_features=response.frame_features,
                          explanations=explanations,
                          modules=[_module_detection(m) for m in response.modules])


def _frame_result(r) -> FrameResult:
    code = _CODES.get(r.status.code, grpc.StatusCode.UNKNOWN)
    ok = code == grpc.StatusCode.OK and not r.skipped
    return FrameResult(frame_id=r.frame_id, code=code, message=r.status.message,
                       skipped=r.skipped, result=_result(r.result) if ok else None)


def _info(info) -> TemplateInfo:
    size = ((info.physical_size.width_mm, info.physical_size.height_mm)
            if info.HasField("physical_size") else None)
    return TemplateInfo(id=info.id, display_name=info.display_name, version=info.version,
                        feature_count=info.feature_count, width=info.width, height=info.height,
                        outline=[_point(p) for p in info.outline], physical_size_mm=size,
                        registered_unix_ms=info.registered_unix_ms)


def _options(template_ids: Sequence[str], max_instances: int, camera: Optional[Camera],
             explain: bool = False, module_ids: Sequence[str] = (),
             camera_mount: Optional[Transform] = None):
    options = identification_pb2.IdentifyOptions(template_ids=list(template_ids),
                                                 max_instances=max_instances, explain=explain,
                                                 module_ids=list(module_ids))
    if camera is not None:
        options.camera.CopyFrom(frame_pb2.CameraIntrinsics(
            fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy,
            distortion=list(camera.distortion),
            lens=frame_pb2.LENS_MODEL_FISHEYE if camera.lens == "fisheye"
            else frame_pb2.LENS_MODEL_PINHOLE))
    if camera_mount is not None:
        options.camera_mount.CopyFrom(_transform_pb(camera_mount))
    return options


class Client:
    """A connection to one iamri-server. Thread-safe (one gRPC channel)."""

    def __init__(self, target: str, tls_ca: Optional[str] = None, token: Optional[str] = None,
                 timeout: float = 30.0, tls_cert: Optional[str] = None,
                 tls_key: Optional[str] = None):
        """`target` HOST:PORT; `tls_ca` a PEM file of the CA that signed the server's certificate
        (TLS when given); `tls_cert` and `tls_key` PEM files of this client's certificate and
        key (mutual TLS, with `tls_ca`); `token` a bearer token sent with every call; `timeout`
        seconds per unary call."""
        options = [("grpc.max_receive_message_length", 64 << 20),
                   ("grpc.max_send_message_length", -1)]
        if (tls_cert is None) != (tls_key is None) or (tls_cert is not None and tls_ca is None):
            raise ValueError("tls_cert needs tls_key and tls_ca")
        if tls_ca is not None:
            def read(path):
                with open(path, "rb") as f:
                    return f.read()
            credentials = grpc.ssl_channel_credentials(
                root_certificates=read(tls_ca),
                private_key=read(tls_key) if tls_key else None,
                certificate_chain=read(tls_cert) if tls_cert else None)
            self._channel = grpc.secure_channel(target, credentials, options=options)
        else:
            self._channel = grpc.insecure_channel(target, options=options)
        self._metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self._timeout = timeout
        self._templates = template_grpc.TemplateServiceStub(self._channel)
        self._identification = identification_grpc.IdentificationServiceStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _call(self, method, request):
        try:
            return method(request, timeout=self._timeout, metadata=self._metadata)
        except grpc.RpcError as e:
            raise IamriError(e.code(), e.details() or "") from None

    def register_template(self, template_id: str, image: Image, display_name: str = "",
                          outline: Optional[Sequence[Point]] = None,
                          physical_size_mm: Optional[Tuple[float, float]] = None,
                          overwrite: bool = False) -> TemplateInfo:
        request = template_pb2.RegisterTemplateRequest(
            id=template_id, display_name=display_name, image=_image(image),
            outline=[frame_pb2.Point(x=x, y=y) for x, y in (outline or [])], overwrite=overwrite)
        if physical_size_mm is not None:
            request.physical_size.width_mm, request.physical_size.height_mm = physical_size_mm
        return _info(self._call(self._templates.RegisterTemplate, request).template_info)

    def get_template(self, template_id: str) -> TemplateInfo:
        return _info(self._call(self._templates.GetTemplate,
                                template_pb2.GetTemplateRequest(id=template_id)))

    def list_templates(self) -> List[TemplateInfo]:
        return [_info(t) for t in self._paged(self._templates.ListTemplates,
                                              template_pb2.ListTemplatesRequest, "templates")]

    def delete_template(self, template_id: str) -> None:
        self._call(self._templates.DeleteTemplate,
                   template_pb2.DeleteTemplateRequest(id=template_id))

    def register_module(self, module: Module, overwrite: bool = False) -> Module:
        """The module as the server holds it (version set, placements made orthonormal). Its
        faces' templates must be registered first, with a physical size."""
        request = template_pb2.RegisterModuleRequest(overwrite=overwrite, module=template_pb2.Module(
            id=module.id, display_name=module.display_name,
            faces=[template_pb2.ModuleFace(id=f.id, template_id=f.template_id,
                                           placement=_transform_pb(f.placement))
                   for f in module.faces]))
        return _module(self._call(self._templates.RegisterModule, request).module)

    def get_module(self, module_id: str) -> Module:
        return _module(self._call(self._templates.GetModule,
                                  template_pb2.GetModuleRequest(id=module_id)))

    def list_modules(self) -> List[Module]:
        return [_module(m) for m in self._paged(self._templates.ListModules,
                                                template_pb2.ListModulesRequest, "modules")]

    def _paged(self, method, request_type, field: str):
        """Every entry of a listing, page after page until the server gives no next page."""
        token = ""
        while True:
            page = self._call(method, request_type(page_token=token))
            yield from getattr(page, field)
            token = page.next_page_token
            if not token:
                return

    def delete_module(self, module_id: str) -> None:
        """Its faces' templates stay registered."""
        self._call(self._templates.DeleteModule, template_pb2.DeleteModuleRequest(id=module_id))

    def identify(self, frame: Image, template_ids: Sequence[str] = (), max_instances: int = 0,
                 camera: Optional[Camera] = None, explain: bool = False,
                 module_ids: Sequence[str] = (),
                 camera_mount: Optional[Transform] = None) -> IdentifyResult:
        """With `camera`, detections of templates with a physical size carry a pose, and module
        detections a module pose; with `camera_mount` too, their observer pose and guidance.
        Without ids every template and every module is looked for. With `explain`, the
        result's explanations say why templates were not found."""
        request = identification_pb2.IdentifyRequest(
            frame=_image(frame),
            options=_options(template_ids, max_instances, camera, explain, module_ids,
                             camera_mount))
        return _result(self._call(self._identification.Identify, request))

    def identify_stream(self, frames: Iterable[Image], template_ids: Sequence[str] = (),
                        max_instances: int = 0, skip_stale: bool = False,
                        camera: Optional[Camera] = None, explain: bool = False,
                        module_ids: Sequence[str] = (),
                        camera_mount: Optional[Transform] = None) -> Iterator[FrameResult]:
        """IdentifyStream: one FrameResult per frame, in order (frame_id = its index)."""
        def requests():
            for i, frame in enumerate(frames):
                yield identification_pb2.IdentifyStreamRequest(
                    frame_id=i, frame=_image(frame),
                    options=_options(template_ids, max_instances, camera, explain, module_ids,
                                     camera_mount),
                    skip_stale=skip_stale)
        return self._stream(self._identification.IdentifyStream, requests())

    def batch(self, frames: Iterable[Image], template_ids: Sequence[str] = (),
              max_instances: int = 0, camera: Optional[Camera] = None,
              explain: bool = False, module_ids: Sequence[str] = (),
              camera_mount: Optional[Transform] = None) -> Iterator[FrameResult]:
        """BatchIdentify: one FrameResult per frame as they finish (frame_id = its index)."""
        def requests():
            for i, frame in enumerate(frames):
                yield identification_pb2.BatchIdentifyRequest(
                    frame_id=i, frame=_image(frame),
                    options=_options(template_ids, max_instances, camera, explain, module_ids,
                                     camera_mount))
        return self._stream(self._identification.BatchIdentify, requests())

    def _stream(self, method, requests) -> Iterator[FrameResult]:
        try:
            for result in method(requests, metadata=self._metadata):
                yield _frame_result(result)
        except grpc.RpcError as e:
            raise IamriError(e.code(), e.details() or "") from None
