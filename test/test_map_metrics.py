"""Map and image metrics, PLY export of gaussians and dense maps, the COLMAP reader."""

from __future__ import annotations

import numpy as np
import pytest

from super4dr_core.errors import EvaluationError
from super4dr_core.eval.images import psnr, ssim
from super4dr_core.eval.maps import crop_to_views, evaluate_map
from super4dr_core.io.ply import read_points_ply, write_points_colors_ply
from super4dr_core.mapping.export import read_gaussians_ply, write_gaussians_ply, write_png
from super4dr_core.mapping.gaussians import init_gaussians


def test_map_metrics_on_known_clouds():
    ref = np.c_[np.arange(0, 10, 0.1), np.zeros(100), np.zeros(100)]
    same = evaluate_map(ref, ref, threshold_m=0.05)
    assert same.chamfer_m == 0 and same.fscore == 1.0 and same.mhd_m == 0
    shifted = evaluate_map(ref + [0, 0.2, 0], ref, threshold_m=0.3)
    assert shifted.chamfer_m == pytest.approx(0.2) and shifted.mhd_m == pytest.approx(0.2) and shifted.fscore == 1
    half = evaluate_map(ref[:50], ref, threshold_m=0.05)
    assert half.precision == 1.0 and half.recall == pytest.approx(0.5) and half.fscore == pytest.approx(2 / 3)
    assert half.mhd_m > half.chamfer_m  # the max of the two directions
    with pytest.raises(EvaluationError):
        evaluate_map(np.zeros((0, 3)), ref)


def test_crop_to_views():
    from test_mapping_modules import forward_camera

    pts = np.array([[10.0, 0, 1.5], [-10.0, 0, 1.5], [100.0, 0, 1.5]])
    assert len(crop_to_views(pts, [forward_camera()], max_depth_m=40)) == 1


def test_crop_to_views_is_the_union_of_every_cameras_view_in_order():
    """Each camera tests only the points no camera before it saw: the result is still every point some camera sees
    within the depth, in the input order, as one mask per camera over all points gives it."""
    from test_mapping_modules import forward_camera

    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(-30, 90, 5000), rng.uniform(-20, 20, 5000), rng.uniform(-2, 6, 5000)]
    cams = [forward_camera(x) for x in (0.0, 15.0, 30.0, 45.0)]
    union = np.zeros(len(pts), bool)
    for cam in cams:
        union |= cam.in_view(pts, far=40.0)[2]
    assert 0 < union.sum() < len(pts)
    np.testing.assert_array_equal(crop_to_views(pts, cams, max_depth_m=40.0), pts[union])
    np.testing.assert_array_equal(crop_to_views(pts[union], cams, max_depth_m=40.0), pts[union])


def test_maps_are_compared_inside_the_views_only():
    from test_mapping_modules import forward_camera

    from super4dr_core.eval.maps import evaluate_maps_in_views

    cam = forward_camera()
    ref = np.array([[10.0, 0, 1.5], [20.0, 0, 1.5], [60.0, 0, 1.5]])  # the far one is beyond the 40 m crop
    est = {"good": ref + [0.1, 0, 0], "far_only": np.array([[60.0, 0, 1.5]]), "behind": np.array([[-10.0, 0, 1.5]]),
           "with_far_extra": np.vstack([ref[:2], [[70.0, 0, 1.5]]])}
    m = evaluate_maps_in_views(est, ref, [cam], max_depth_m=40, threshold_m=0.3)
    assert set(m) == {"good", "with_far_extra"}  # nothing of the others lies inside the views
    assert m["good"].fscore == 1.0 and m["good"].reference_points == 2
    assert m["with_far_extra"].precision == 1.0 and m["with_far_extra"].points == 2  # beyond the crop: no error
    assert evaluate_maps_in_views(est, ref + [0, 0, -50], [cam], max_depth_m=40) == {}
    cropped = crop_to_views(ref, [cam], max_depth_m=40)  # a reference cropped once serves several evaluations
    assert evaluate_maps_in_views(est, cropped, [cam], max_depth_m=40, threshold_m=0.3, reference_cropped=True) == m


def test_image_metrics():
    rng = np.random.default_rng(0)
    a = rng.random((32, 40, 3)).astype(np.float32)
    assert psnr(a, a) > 100 and ssim(a, a) == pytest.approx(1.0, abs=1e-5)
    noisy = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    noisier = np.clip(a + rng.normal(0, 0.3, a.shape), 0, 1)
    assert 15 < psnr(noisy, a) < 25 and psnr(noisier, a) < psnr(noisy, a)
    assert ssim(noisier, a) < ssim(noisy, a) < 0.99
    assert psnr(np.zeros((4, 4)), np.full((4, 4), 0.1)) == pytest.approx(20.0)


def test_ssim_is_the_two_dimensional_gaussian_window_and_differentiable():
    """The separable filter of ssim_torch against SSIM computed directly: every pixel's 11 x 11 gaussian window
    (sigma 1.5) over the zero-padded images, in float64; and its gradient by finite differences."""
    import torch

    from super4dr_core.eval.images import ssim_torch

    rng = np.random.default_rng(3)
    a, b = rng.random((2, 14, 17, 3))
    x = np.arange(11) - 5.0
    g = np.exp(-x ** 2 / (2 * 1.5 ** 2))
    w = np.outer(g, g) / g.sum() ** 2

    def local_mean(img):
        padded = np.pad(img, ((5, 5), (5, 5), (0, 0)))
        windows = np.lib.stride_tricks.sliding_window_view(padded, (11, 11), axis=(0, 1))  # (H, W, C, 11, 11)
        return np.einsum("hwcij,ij->hwc", windows, w)

    mu_a, mu_b = local_mean(a), local_mean(b)
    s_aa, s_bb = local_mean(a * a) - mu_a ** 2, local_mean(b * b) - mu_b ** 2
    s_ab = local_mean(a * b) - mu_a * mu_b
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    expected = np.mean((2 * mu_a * mu_b + c1) * (2 * s_ab + c2) / ((mu_a ** 2 + mu_b ** 2 + c1) * (s_aa + s_bb + c2)))
    ta, tb = torch.from_numpy(a).requires_grad_(True), torch.from_numpy(b)
    assert float(ssim_torch(ta, tb).detach()) == pytest.approx(expected, abs=1e-12)
    assert torch.autograd.gradcheck(lambda t: ssim_torch(t, tb), (ta,))


def test_gaussian_ply_round_trip_in_3dgs_layout(tmp_path):
    from plyfile import PlyData

    rng = np.random.default_rng(1)
    gs = init_gaussians(rng.normal(size=(20, 3)), [], colors=rng.random((20, 3)), sh_degree=1)
    params = gs.numpy()
    params["shN"] = rng.normal(size=params["shN"].shape).astype(np.float32)
    write_gaussians_ply(tmp_path / "g.ply", params)
    names = PlyData.read(str(tmp_path / "g.ply"))["vertex"].data.dtype.names
    assert names[:9] == ("x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2")
    assert names[-8:] == ("opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3")
    assert sum(n.startswith("f_rest_") for n in names) == 9
    back = read_gaussians_ply(tmp_path / "g.ply")
    for k in ("means", "sh0", "shN", "opacities", "scales", "quats"):
        assert np.allclose(back[k], params[k], atol=1e-6), k
    write_points_colors_ply(tmp_path / "d.ply", params["means"], rng.random((20, 3)))
    assert np.allclose(read_points_ply(tmp_path / "d.ply"), params["means"], atol=1e-6)
    write_png(tmp_path / "r.png", rng.random((8, 10, 3)))
    assert (tmp_path / "r.png").stat().st_size > 0


def test_colmap_points_of_fern():
    from conftest import SHARED_DATA, require

    from super4dr_core.io.colmap import read_cameras_binary, read_points3d_binary

    root = require(SHARED_DATA / "llff_fern" / "data" / "nerf_llff_data" / "fern" / "sparse" / "0")
    xyz, rgb = read_points3d_binary(root / "points3D.bin")
    assert xyz.shape == (10091, 3) and rgb.dtype == np.uint8 and np.isfinite(xyz).all()
    cams = read_cameras_binary(root / "cameras.bin")
    (cam,) = cams.values()
    assert cam["model"] == "SIMPLE_RADIAL" and cam["width"] == 4032 and cam["params"][0] == pytest.approx(3260.53,
                                                                                                         abs=0.01)
