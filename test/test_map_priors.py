"""Priors: the geometric fallbacks on constructed views, and the model loaders with small random models of the
real architectures built from configs (no weights are downloaded)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_mapping_modules import UP, forward_camera, street_points

from super4dr_core.errors import ConfigError
from super4dr_core.mapping.gaussians import Keyframe
from super4dr_core.mapping.priors import (
    DepthAnythingPrior,
    DepthNormalPrior,
    HeuristicSkyPrior,
    PriorSet,
    RadarDepthPrior,
    SegmentationSkyPrior,
    TorchScriptNormalPrior,
    build_priors,
)


def sky_image(cam):
    img = np.zeros((cam.height, cam.width, 3), np.float32)
    img[: cam.height // 2 - 3] = [0.6, 0.75, 0.95]  # sky
    img[cam.height // 2 - 3:] = [0.3, 0.3, 0.3]  # road
    img[cam.height // 2 - 8: cam.height // 2 + 2, 40:50] = [0.5, 0.2, 0.1]  # a building above the horizon
    return img


def test_radar_depth_prior_is_the_ground_plane_and_the_structure():
    rng = np.random.default_rng(0)
    cam = forward_camera()
    kf = Keyframe(sky_image(cam), cam)
    pts = street_points(rng, n_ground=200, n_wall=400)
    depth = RadarDepthPrior(pts, UP)(kf)
    rays, origin = cam.rays()
    bottom = depth[-1, cam.width // 2]
    assert bottom == pytest.approx(-origin[2] / rays[-1, cam.width // 2, 2], rel=0.05)  # the ray hits z = 0
    assert np.isnan(depth[0, 0])  # the sky has no depth
    normals = DepthNormalPrior()(kf, depth)
    road = normals[-5, cam.width // 2]
    assert road @ np.array([0.0, -1.0, 0.0]) > 0.95  # up (optical -y) on the road


def test_heuristic_sky_prior():
    cam = forward_camera()
    kf = Keyframe(sky_image(cam), cam)
    sky = HeuristicSkyPrior(up=UP)(kf)
    assert sky[:10].mean() > 0.9 and not sky[cam.height // 2 + 2:].any()
    assert not sky[cam.height // 2 - 6, 42:48].any()  # the building


def test_prior_set_caches_and_describes():
    rng = np.random.default_rng(1)
    cam = forward_camera()
    priors = build_priors(street_points(rng), UP)
    assert "radar-geometry" in priors.describe()["depth"] and "heuristic" in priors.describe()["sky"]
    kf = Keyframe(sky_image(cam), cam)
    a = priors.get(0, kf)
    assert priors.get(0, kf) is a
    assert PriorSet().describe() == {"depth": "off", "normal": "off", "sky": "off"}


def test_missing_weights_are_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        TorchScriptNormalPrior(tmp_path / "absent.pt")


@pytest.fixture(scope="module")
def tiny_depth_anything(tmp_path_factory):
    transformers = pytest.importorskip("transformers")
    backbone = transformers.Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                                         intermediate_size=64, image_size=56, patch_size=14,
                                         out_features=["stage1", "stage2"], reshape_hidden_states=False)
    config = transformers.DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=32,
                                              neck_hidden_sizes=[16, 32], fusion_hidden_size=16,
                                              head_hidden_size=8, reassemble_factors=[2, 1], depth_estimation_type="metric",
                                              max_depth=80)
    torch.manual_seed(0)
    model = transformers.DepthAnythingForDepthEstimation(config)
    path = tmp_path_factory.mktemp("depth_anything_tiny")
    model.save_pretrained(path)
    return path


def test_depth_anything_loads_from_a_local_folder_and_predicts(tiny_depth_anything):
    cam = forward_camera()
    prior = DepthAnythingPrior(tiny_depth_anything, input_size=56)
    depth = prior(Keyframe(sky_image(cam), cam))
    assert depth.shape == (cam.height, cam.width) and np.isfinite(depth).any()
    assert "depth-anything" in prior.name


def test_segmentation_sky_prior_loads_and_predicts(tmp_path):
    transformers = pytest.importorskip("transformers")
    config = transformers.SegformerConfig(num_channels=3, num_encoder_blocks=2, depths=[1, 1], sr_ratios=[2, 1],
                                          hidden_sizes=[8, 16], num_attention_heads=[1, 1], decoder_hidden_size=16,
                                          patch_sizes=[7, 3], strides=[4, 2], mlp_ratios=[2, 2],
                                          num_labels=3, id2label={0: "road", 1: "sky", 2: "building"},
                                          label2id={"road": 0, "sky": 1, "building": 2})
    torch.manual_seed(0)
    transformers.SegformerForSemanticSegmentation(config).save_pretrained(tmp_path)
    cam = forward_camera()
    prior = SegmentationSkyPrior(tmp_path, input_size=64)
    assert prior.sky_ids == [1]
    mask = prior(Keyframe(sky_image(cam), cam))
    assert mask.shape == (cam.height, cam.width) and mask.dtype == bool


def test_torchscript_normal_prior(tmp_path):
    net = torch.nn.Conv2d(3, 3, 3, padding=1)
    torch.jit.save(torch.jit.script(net), str(tmp_path / "normals.pt"))
    cam = forward_camera()
    n = TorchScriptNormalPrior(tmp_path / "normals.pt")(Keyframe(sky_image(cam), cam), None)
    assert n.shape == (cam.height, cam.width, 3)
    assert np.allclose(np.linalg.norm(n, axis=2), 1.0, atol=1e-4)


def _warped(img: np.ndarray, dx: int) -> np.ndarray:
    out = np.roll(img, dx, axis=1)
    out[:, :dx] = img[:, :1]
    return out


def test_sky_that_moves_under_the_infinite_homography_is_not_sky():
    cam = forward_camera()
    img = sky_image(cam)
    # a bright, bluish, textured region up top: a sky (no parallax) or a near ceiling (parallax)
    shade = 0.06 * np.sin(2 * np.pi * np.arange(cam.width) / 16.0)  # smooth enough to pass for sky
    img[: cam.height // 4] = np.array([0.75, 0.8, 0.95]) + shade[None, :, None]
    kf = Keyframe(img, cam)
    prior = HeuristicSkyPrior(up=UP)
    alone = prior(kf)
    assert alone[:5].mean() > 0.9  # colour and smoothness alone take it for sky
    still = Keyframe(img.copy(), cam)  # the same view again: what the sky looks like from a nearby pose
    assert prior(kf, [still])[:5].mean() > 0.9
    moved = Keyframe(_warped(img, 8), cam)  # the same pose, the content shifted: parallax, a finite depth
    assert not prior(kf, [moved])[:5].any()
    assert prior(kf, [moved, still])[:5].mean() > 0.9  # one neighbour that agrees is enough (occlusions)


def _sky_pixels(kfs, prior, with_neighbours: bool, truth=None):
    found, ious = 0, []
    for i, kf in enumerate(kfs):
        near = [kfs[j] for j in (i - 2, i - 1, i + 1, i + 2) if 0 <= j < len(kfs)] if with_neighbours else []
        sky = prior(kf, near)
        found += int(sky.sum())
        if truth is not None:
            ious.append((sky & truth[i]).sum() / max((sky | truth[i]).sum(), 1))
    return found, (float(np.mean(ious)) if ious else None)


def test_parallax_takes_fern_s_ceiling_for_sky_less_often_and_keeps_the_street_s_sky():
    from conftest import SHARED_DATA, require

    from super4dr_core.camera import Camera
    from super4dr_core.config import from_dict
    from super4dr_core.mapping.inputs import load_llff
    from super4dr_core.sim.config import SimConfig
    from super4dr_core.sim.simulator import Simulator

    inp = load_llff(require(SHARED_DATA / "llff_fern" / "data" / "nerf_llff_data" / "fern"))
    up = (0.0, -1.0, 0.0)
    kfs = [k.resized(160) for k in inp.keyframes]
    prior = HeuristicSkyPrior(RadarDepthPrior(inp.points, np.array(up)), up)
    alone, _ = _sky_pixels(kfs, prior, False)
    parallax, _ = _sky_pixels(kfs, prior, True)
    assert alone > 0 and parallax < 0.7 * alone, (alone, parallax)  # measured: 1.05 % -> 0.52 % of the pixels

    sim = Simulator(from_dict(SimConfig, {"scene": "street", "seconds": 10.0, "seed": 0,
                                          "camera": {"width": 160, "height": 120, "rate_hz": 5.0}}))
    kfs, truth = [], []
    for k in range(0, len(sim.camera_times), 2):
        f = sim.camera_frame(k)
        T = sim.T_world_base(float(sim.camera_times[k])) @ sim.T_base_camera
        kfs.append(Keyframe(f.image, Camera.from_pose(sim.camera.K, T, 160, 120), f.stamp_ns))
        truth.append(f.sky)
    prior = HeuristicSkyPrior(None, UP)
    _, iou_alone = _sky_pixels(kfs, prior, False, truth)
    _, iou = _sky_pixels(kfs, prior, True, truth)
    assert iou > 0.6 and iou > iou_alone - 0.05, (iou_alone, iou)
