"""sensor_msgs/Image, CompressedImage and CameraInfo <-> numpy."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.factory import MessageFactory, as_uint8, default_factory
from msg_adapters.header import build_header
from super4dr_core.errors import AdapterError

# encoding -> (numpy kind, channels)
ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "mono16": ("u2", 1),
    "16UC1": ("u2", 1),
    "32FC1": ("f4", 1),
}


def image_to_numpy(msg: Any) -> np.ndarray:
    """Image -> (H, W) or (H, W, C) array in the message's own channel order and dtype (row padding removed)."""
    encoding = str(msg.encoding)
    if encoding not in ENCODINGS:
        raise AdapterError(f"Image encoding '{encoding}' is not supported (supported: {sorted(ENCODINGS)})")
    kind, channels = ENCODINGS[encoding]
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * channels * dtype.itemsize
    if step < row:
        raise AdapterError(f"Image step {step} is smaller than width*channels*bytes = {row}")
    data = as_uint8(msg.data)
    if data.size < h * step:
        raise AdapterError(f"Image data has {data.size} bytes, expected height*step = {h * step}")
    rows = np.ascontiguousarray(data[: h * step].reshape(h, step)[:, :row])
    arr = rows.view(dtype).reshape(h, w, channels).astype(dtype.newbyteorder("="))
    return arr[:, :, 0] if channels == 1 else arr


def image_to_rgb(msg: Any) -> np.ndarray:
    """Image -> (H, W, 3) uint8 RGB (colour encodings) or the single channel (mono, depth, thermal)."""
    arr = image_to_numpy(msg)
    encoding = str(msg.encoding)
    if encoding.startswith("bgr"):
        arr = arr[:, :, 2::-1]
    elif encoding.startswith("rgba"):
        arr = arr[:, :, :3]
    return np.ascontiguousarray(arr)


def numpy_to_image(
    array: np.ndarray, encoding: str, stamp_ns: int, frame_id: str, factory: MessageFactory | None = None
) -> Any:
    """Array (H, W[, C]) -> Image in `encoding`, little-endian, no row padding."""
    if encoding not in ENCODINGS:
        raise AdapterError(f"Image encoding '{encoding}' is not supported (supported: {sorted(ENCODINGS)})")
    kind, channels = ENCODINGS[encoding]
    arr = np.asarray(array)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != channels:
        raise AdapterError(f"encoding '{encoding}' needs {channels} channel(s); got array of shape {array.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.dtype("<" + kind))
    h, w = arr.shape[:2]
    factory = factory or default_factory()
    return factory.make(
        "sensor_msgs/msg/Image",
        header=build_header(stamp_ns, frame_id, factory),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * channels * arr.dtype.itemsize,
        data=factory.uint8_array(arr.view(np.uint8)),
    )


def compressed_to_numpy(msg: Any) -> np.ndarray:
    """CompressedImage (jpeg, png) -> (H, W, 3) uint8 RGB, or (H, W) for single-channel images."""
    import cv2

    data = as_uint8(msg.data)
    fmt = str(msg.format).lower()
    if not any(k in fmt for k in ("jpeg", "jpg", "png")):
        raise AdapterError(f"CompressedImage format '{msg.format}' is not supported (jpeg, png)")
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise AdapterError(f"CompressedImage ({msg.format}, {data.size} bytes) could not be decoded")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return img


def numpy_to_compressed(
    array: np.ndarray, stamp_ns: int, frame_id: str, fmt: str = "jpeg", factory: MessageFactory | None = None,
    *, jpeg_quality: int = 95,
) -> Any:
    """(H, W, 3) RGB or (H, W) array -> CompressedImage in jpeg or png."""
    import cv2

    if fmt not in ("jpeg", "png"):
        raise AdapterError(f"CompressedImage format '{fmt}' is not supported (jpeg, png)")
    arr = np.asarray(array)
    if arr.ndim == 3:
        arr = cv2.cvtColor(np.ascontiguousarray(arr), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", arr, params)
    if not ok:
        raise AdapterError(f"could not encode an array of shape {array.shape} as {fmt}")
    factory = factory or default_factory()
    return factory.make(
        "sensor_msgs/msg/CompressedImage",
        header=build_header(stamp_ns, frame_id, factory),
        format=fmt,
        data=factory.uint8_array(buf.reshape(-1)),
    )


@dataclass
class CameraIntrinsics:
    """Pinhole intrinsics: K (3, 3), distortion coefficients D (n,), projection P (3, 4)."""

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    P: np.ndarray
    frame_id: str = ""

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


def _get(msg: Any, *names: str) -> Any:
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AdapterError(f"CameraInfo has none of the fields {names}")


def camera_info_to_intrinsics(msg: Any) -> CameraIntrinsics:
    """CameraInfo (ROS 2 k/d/p or ROS 1 K/D/P) -> CameraIntrinsics."""
    K = np.asarray(_get(msg, "k", "K"), dtype=np.float64).reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise AdapterError(f"CameraInfo has non-positive focal lengths fx={K[0, 0]}, fy={K[1, 1]}")
    P = np.asarray(_get(msg, "p", "P"), dtype=np.float64).reshape(3, 4)
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        K=K,
        D=np.asarray(_get(msg, "d", "D"), dtype=np.float64).reshape(-1),
        distortion_model=str(msg.distortion_model),
        P=P,
        frame_id=str(msg.header.frame_id),
    )


def intrinsics_to_camera_info(intrinsics: CameraIntrinsics, stamp_ns: int, factory: MessageFactory | None = None
                              ) -> Any:
    """CameraIntrinsics -> sensor_msgs/CameraInfo (R identity: a monocular camera)."""
    factory = factory or default_factory()
    return factory.make(
        "sensor_msgs/msg/CameraInfo",
        header=build_header(stamp_ns, intrinsics.frame_id, factory),
        height=int(intrinsics.height),
        width=int(intrinsics.width),
        distortion_model=intrinsics.distortion_model,
        d=np.asarray(intrinsics.D, dtype=np.float64).reshape(-1),
        k=np.asarray(intrinsics.K, dtype=np.float64).reshape(9),
        r=np.eye(3).reshape(9),
        p=np.asarray(intrinsics.P, dtype=np.float64).reshape(12),
        binning_x=0,
        binning_y=0,
        roi=factory.make("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0,
                         do_rectify=False),
    )
