"""Image, CompressedImage and CameraInfo adapters on rclpy and rosbags messages."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from msg_adapters import (
    RclpyFactory,
    RosbagsFactory,
    camera_info_to_intrinsics,
    compressed_to_numpy,
    image_to_numpy,
    image_to_rgb,
    numpy_to_compressed,
    numpy_to_image,
)
from msg_adapters.image import ENCODINGS
from super4dr_core.errors import AdapterError

FACTORIES = {"rclpy": RclpyFactory(), "rosbags": RosbagsFactory()}


def _random_image(rng, encoding, h, w):
    kind, c = ENCODINGS[encoding]
    shape = (h, w) if c == 1 else (h, w, c)
    if kind == "f4":
        return rng.normal(size=shape).astype(np.float32)
    info = np.iinfo(np.dtype(kind))
    return rng.integers(info.min, info.max, size=shape, endpoint=True).astype(kind)


@settings(max_examples=50, deadline=None)
@given(encoding=st.sampled_from(sorted(ENCODINGS)), h=st.integers(1, 9), w=st.integers(1, 9),
       backend=st.sampled_from(list(FACTORIES)), seed=st.integers(0, 2**31 - 1))
def test_image_roundtrip(encoding, h, w, backend, seed):
    arr = _random_image(np.random.default_rng(seed), encoding, h, w)
    msg = numpy_to_image(arr, encoding, 123, "camera", FACTORIES[backend])
    back = image_to_numpy(msg)
    assert back.dtype == arr.dtype and back.shape == arr.shape
    np.testing.assert_array_equal(back, arr)


def test_big_endian_and_row_padding_mono16():
    f = RosbagsFactory()
    arr = np.array([[1, 258, 65535], [7, 8, 9]], dtype=np.uint16)
    rows = np.zeros((2, 8), np.uint8)  # step 8 = 6 bytes of pixels + 2 padding
    rows[:, :6] = arr.astype(">u2").view(np.uint8).reshape(2, 6)
    msg = numpy_to_image(arr, "mono16", 0, "cam", f)
    msg.is_bigendian, msg.step, msg.data = 1, 8, f.uint8_array(rows)
    np.testing.assert_array_equal(image_to_numpy(msg), arr)


@pytest.mark.parametrize("encoding", ["bgr8", "bgra8", "rgba8", "rgb8"])
def test_image_to_rgb_channel_order(encoding):
    rgb = np.array([[[10, 20, 30]]], np.uint8)
    native = {"bgr8": rgb[..., ::-1], "bgra8": np.concatenate([rgb[..., ::-1], [[[255]]]], -1),
              "rgba8": np.concatenate([rgb, [[[255]]]], -1), "rgb8": rgb}[encoding]
    msg = numpy_to_image(native.astype(np.uint8), encoding, 0, "cam", RosbagsFactory())
    np.testing.assert_array_equal(image_to_rgb(msg), rgb)


def test_image_errors():
    f = RosbagsFactory()
    with pytest.raises(AdapterError, match="not supported"):
        numpy_to_image(np.zeros((2, 2), np.uint8), "yuv422", 0, "cam", f)
    msg = numpy_to_image(np.zeros((2, 2, 3), np.uint8), "rgb8", 0, "cam", f)
    msg.data = msg.data[:5]
    with pytest.raises(AdapterError, match="expected height\\*step"):
        image_to_numpy(msg)
    with pytest.raises(AdapterError, match="needs 3 channel"):
        numpy_to_image(np.zeros((2, 2), np.uint8), "rgb8", 0, "cam", f)


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_compressed_png_is_lossless_and_jpeg_is_close(backend):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (24, 32, 3)).astype(np.uint8)
    png = numpy_to_compressed(img, 5, "cam", "png", FACTORIES[backend])
    np.testing.assert_array_equal(compressed_to_numpy(png), img)
    smooth = np.dstack([np.tile(np.linspace(0, 255, 32, dtype=np.uint8), (24, 1))] * 3)
    jpg = numpy_to_compressed(smooth, 5, "cam", "jpeg", FACTORIES[backend])
    assert np.abs(compressed_to_numpy(jpg).astype(int) - smooth).mean() < 3.0
    mono = numpy_to_compressed(img[..., 0], 5, "cam", "png", FACTORIES[backend])
    np.testing.assert_array_equal(compressed_to_numpy(mono), img[..., 0])


def test_compressed_real_vod_jpeg(vod_example):
    import cv2

    path = vod_example / "radar" / "training" / "image_2" / "00549.jpg"
    f = RosbagsFactory()
    msg = f.make("sensor_msgs/msg/CompressedImage", header=f.make(
        "std_msgs/msg/Header", stamp=f.make("builtin_interfaces/msg/Time", sec=1, nanosec=2), frame_id="camera"),
        format="jpeg", data=np.fromfile(path, np.uint8))
    rgb = compressed_to_numpy(msg)
    assert rgb.shape == (1216, 1936, 3)
    np.testing.assert_array_equal(rgb, cv2.imread(str(path))[..., ::-1])
    msg.data = msg.data[:100]
    with pytest.raises(AdapterError, match="could not be decoded"):
        compressed_to_numpy(msg)


@pytest.mark.parametrize("backend", list(FACTORIES))
def test_camera_info_intrinsics(backend):
    f = FACTORIES[backend]
    K = [1495.47, 0, 961.27, 0, 1495.47, 624.90, 0, 0, 1]
    P = [1495.47, 0, 961.27, 0, 0, 1495.47, 624.90, 0, 0, 0, 1, 0]
    hdr = f.make("std_msgs/msg/Header", stamp=f.make("builtin_interfaces/msg/Time", sec=0, nanosec=0),
                 frame_id="camera")
    roi = f.make("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    msg = f.make("sensor_msgs/msg/CameraInfo", header=hdr, height=1216, width=1936, distortion_model="plumb_bob",
                 d=np.array([0.1, -0.2, 0.0, 0.0, 0.0]), k=np.array(K, float), r=np.eye(3).reshape(-1),
                 p=np.array(P, float), binning_x=0, binning_y=0, roi=roi)
    intr = camera_info_to_intrinsics(msg)
    assert (intr.width, intr.height, intr.distortion_model, intr.frame_id) == (1936, 1216, "plumb_bob", "camera")
    assert intr.fx == pytest.approx(1495.47) and intr.cy == pytest.approx(624.90)
    np.testing.assert_allclose(intr.D, [0.1, -0.2, 0, 0, 0])
    np.testing.assert_allclose(intr.P[:, :3], intr.K)
