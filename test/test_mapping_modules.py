"""Gaussian edits, the growth and separation modules, and the strategies, on small constructed scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from super4dr_core.mapping import ops
from super4dr_core.mapping.gaussians import Keyframe, colors_from_keyframes, init_gaussians, neighbour_scales
from super4dr_core.mapping.growth import (
    Plane,
    fit_ground_plane,
    ground_completion,
    interpolate,
    plane_alignment,
    resplit,
)
from super4dr_core.mapping.render import Camera
from super4dr_core.mapping.separation import neighbourhood_prune_mask, sky_votes
from super4dr_core.mapping.strategy import RadarGrowth, RefineContext, Vanilla3DGS

UP = np.array([0.0, 0.0, 1.0])


def forward_camera(x: float = 0.0, width: int = 64, height: int = 48, z: float = 1.5) -> Camera:
    """A camera at (x, 0, z) looking along +x (optical z) with y down = -world z."""
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: optical x, y, z in world
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [x, 0.0, z]
    f = width / 2 / np.tan(np.radians(40))
    return Camera.from_pose(np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]), T, width, height)


def street_points(rng, n_ground=150, n_wall=300) -> np.ndarray:
    ground = np.c_[rng.uniform(3, 30, n_ground), rng.uniform(-5, 5, n_ground), rng.normal(0, 0.03, n_ground)]
    wall = np.c_[rng.uniform(3, 30, n_wall), np.full(n_wall, 6.0) + rng.normal(0, 0.03, n_wall),
                 rng.uniform(0, 5, n_wall)]
    return np.vstack([ground, wall])


def test_edits_keep_adam_state_and_per_gaussian_state():
    rng = np.random.default_rng(0)
    gs = init_gaussians(rng.normal(size=(10, 3)), [], colors=np.full((10, 3), 0.5))
    opts = ops.make_optimizers(gs, {k: 1e-2 for k in gs.params})
    gs.params["means"].sum().backward()
    for o in opts.values():
        o.step()
    avg = opts["means"].state[gs.params["means"]]["exp_avg"].clone()
    state = {"tag": torch.arange(10.0), "flag": torch.zeros(10, dtype=torch.bool)}
    mask = torch.tensor([True, False] * 5)
    ops.keep(gs, opts, state, mask)
    assert len(gs) == 5 and state["tag"].tolist() == [0.0, 2.0, 4.0, 6.0, 8.0]
    assert torch.equal(opts["means"].state[gs.params["means"]]["exp_avg"], avg[mask])
    assert opts["means"].param_groups[0]["params"][0] is gs.params["means"]
    ops.duplicate(gs, opts, state, torch.tensor([True, False, False, False, True]))
    assert len(gs) == 7 and state["tag"][-2:].tolist() == [0.0, 8.0]  # clones inherit their state
    assert float(opts["means"].state[gs.params["means"]]["exp_avg"][-1].abs().sum()) == 0  # fresh moments
    before = gs.scales()[0].clone()
    ops.split(gs, opts, state, torch.tensor([True] + [False] * 6), generator=torch.Generator().manual_seed(0))
    assert len(gs) == 8 and torch.allclose(gs.scales()[-1], before / 1.6)
    ops.reset_opacity(gs, opts, 0.01)
    assert float(gs.opacities().detach().max()) <= 0.01 + 1e-6


def test_init_gaussians_from_map_and_images():
    cam = forward_camera()
    img = np.zeros((48, 64, 3), np.float32)
    img[:, :32] = [1.0, 0.0, 0.0]
    img[:, 32:] = [0.0, 0.0, 1.0]
    kf = Keyframe(img, cam)
    pts = np.array([[10.0, 2.0, 1.5], [10.0, -2.0, 1.5], [-10.0, 0.0, 1.5]])  # left, right, behind the camera
    colors, count = colors_from_keyframes(pts, [kf])
    assert np.allclose(colors[0], [1, 0, 0]) and np.allclose(colors[1], [0, 0, 1]) and count.tolist() == [1, 1, 0]
    assert np.allclose(colors[2], 0.5)
    gs = init_gaussians(pts, [kf])
    assert torch.allclose(gs.opacities(), torch.full((3,), 0.1))
    assert torch.allclose(gs.params["quats"], torch.tensor([[1.0, 0, 0, 0]]).repeat(3, 1))
    assert np.allclose(gs.scales()[:, 0].detach().numpy(), neighbour_scales(pts), rtol=1e-5)
    assert torch.allclose(gs.colors()[0], torch.tensor([1.0, 0.0, 0.0]), atol=1e-5)


def test_iterative_ransac_rejects_a_wall_and_finds_the_ground():
    rng = np.random.default_rng(1)
    pts = street_points(rng, n_ground=60, n_wall=600)  # the wall outnumbers the ground 10:1
    fit = fit_ground_plane(pts, UP, rng=rng)
    assert fit is not None
    plane, inliers = fit
    assert plane.normal @ UP > 0.99 and abs(plane.d) < 0.05
    assert inliers[:60].mean() > 0.9 and inliers[60:].mean() < 0.05


def test_plane_alignment_rodrigues():
    a = Plane(np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0]), 0.5)
    b = Plane(np.array([0.0, 0.0, 1.0]), -0.2)
    R, t = plane_alignment(a, b)
    assert np.allclose(R @ R.T, np.eye(3)) and np.allclose(R @ a.normal, b.normal)
    pts = np.array([[1.0, 2.0, 0.0], [3.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    pts[:, 2] = -(a.d + pts[:, :2] @ a.normal[:2]) / a.normal[2]  # on plane a
    assert np.allclose(b.distance(pts @ R.T + t), 0.0)


def test_ground_completion_fills_the_road_from_the_depth_prior():
    rng = np.random.default_rng(2)
    cam = forward_camera()
    pts = street_points(rng, n_ground=40, n_wall=200)  # sparse radar ground
    rays, origin = cam.rays()
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -origin[2] / rays[..., 2]
    depth = np.where((rays[..., 2] < 0) & (t < 40), t, np.nan).astype(np.float32)  # a perfect ground prior
    depth = depth * np.float32(1.05)  # ...with a 5% scale error: the plane alignment takes it onto the radar ground
    img = np.full((48, 64, 3), 0.4, np.float32)
    res = ground_completion(pts, depth, img, cam, UP, stride=2, voxel_m=0.3, rng=rng)
    assert res is not None
    new, cols, normal = res
    assert len(new) > 100 and normal @ UP > 0.99
    assert np.abs(new[:, 2]).max() < 0.1  # on the radar ground plane z = 0
    from scipy.spatial import cKDTree

    assert cKDTree(pts).query(new)[0].min() > 0.3  # only where no gaussian is
    assert np.allclose(cols, 0.4)


def test_resplit_and_interpolation():
    means = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]])
    quats = torch.tensor([[1.0, 0, 0, 0]]).repeat(3, 1)
    scales = torch.full((3, 3), 0.8)
    new_m, new_s = resplit(means, quats, scales, torch.tensor([0]), copies=4, decay=0.5,
                           generator=torch.Generator().manual_seed(0))
    assert new_m.shape == (4, 3) and torch.allclose(new_s, torch.full((4, 3), 0.4))
    assert float((new_m - means[0]).norm(dim=1).max()) < 4.0  # offsets ~ N(0, 1 m: the nearest neighbour)
    flat = torch.tensor([[0.5, 0.5, 0.01]]).repeat(3, 1)  # a flat gaussian re-splits within its own extent
    new_m, _ = resplit(means, quats, flat, torch.tensor([0]).repeat(50), copies=4, decay=0.5,
                       generator=torch.Generator().manual_seed(0))
    assert float(new_m[:, 2].abs().max()) < 0.06 and float(new_m[:, :2].abs().max()) > 0.5
    square = np.array([[0.0, 0, 0], [0.4, 0, 0], [0.0, 0.4, 0], [0.4, 0.4, 0]])
    cols = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0]])
    centres, c, s = interpolate(square, cols, k=3, d_max=0.6, min_gap=0.05)
    assert len(centres) > 0 and np.allclose(centres[:, 2], 0)
    assert np.all((centres[:, :2] > 0) & (centres[:, :2] < 0.4))  # inside the gap between them
    assert np.all(s <= 0.6) and np.allclose(c.sum(1) > 0, True) and np.all((c >= 0) & (c <= 1))
    far = np.array([[0.0, 0, 0], [10.0, 0, 0], [20.0, 0, 0]])
    assert len(interpolate(far, np.zeros((3, 3)), d_max=0.6)[0]) == 0  # nothing within d_max


def _ransac_plane_loop(points, threshold, iterations, rng):
    """growth._ransac_plane's hypotheses one at a time (its obvious version: the reference)."""
    best, best_count = None, 0
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n = n / np.linalg.norm(n)
        count = int((np.abs(points @ n - n @ a) < threshold).sum())
        if count > best_count:
            best, best_count = (n, -float(n @ a)), count
    return best, best_count


@pytest.mark.parametrize("ground, wall", [(150, 300), (2000, 3000), (6000, 4500), (3, 0)])
def test_ransac_plane_scores_every_hypothesis_as_the_loop_does(ground, wall):
    from super4dr_core.mapping.growth import _ransac_plane

    rng = np.random.default_rng(ground)
    pts = street_points(rng, ground, wall)
    got = _ransac_plane(pts, 0.15, 200, np.random.default_rng(1))
    (n, d), count = _ransac_plane_loop(pts, 0.15, 200, np.random.default_rng(1))
    # the same hypothesis wins (then both refit it on its inliers the same way)
    inliers = np.abs(pts @ n + d) < 0.15
    assert got is not None and inliers.sum() == count
    centre = pts[inliers].mean(0)
    normal = np.linalg.svd(pts[inliers] - centre, full_matrices=False)[2][-1]
    assert np.allclose(got[0].normal, normal / np.linalg.norm(normal), atol=1e-12)
    assert np.array_equal(got[1], np.abs(pts @ got[0].normal + got[0].d) < 0.15)
    assert _ransac_plane(np.zeros((20, 3)), 0.15, 50, np.random.default_rng(0)) is None  # no plane through one point


def test_neighbourhood_pruning_matches_the_mask_over_every_gaussian():
    rng = np.random.default_rng(3)
    means = torch.from_numpy(np.r_[rng.normal(0, 1, (400, 3)), rng.uniform(-40, 40, (100, 3))])
    scales = torch.from_numpy(rng.uniform(0, 2, 500))
    radii = torch.from_numpy(rng.uniform(0, 1, 500))
    d, _ = cKDTree(means.numpy()).query(means.numpy(), k=5)
    expected = (torch.from_numpy(d[:, 1:].mean(1)) > 1.0) & ((scales > 1.5) | (radii > 0.9))
    got = neighbourhood_prune_mask(means, scales, radii, k=4, tau_d=1.0, tau_s=1.5, tau_r=0.9)
    assert got.dtype == torch.bool and 0 < int(got.sum()) < int(((scales > 1.5) | (radii > 0.9)).sum())
    assert torch.equal(got, expected)


def test_neighbourhood_pruning_spares_large_gaussians_with_neighbours():
    dense = torch.tensor([[x, 0.0, 0.0] for x in np.arange(0, 2, 0.1)] + [[50.0, 0, 0]])
    big = torch.full((len(dense),), 2.0)
    radii = torch.zeros(len(dense))
    mask = neighbourhood_prune_mask(dense, big, radii, k=4, tau_d=1.0, tau_s=1.0, tau_r=0.5)
    assert mask.tolist() == [False] * 20 + [True]  # only the isolated large one goes
    small = torch.full((len(dense),), 0.1)
    assert not neighbourhood_prune_mask(dense, small, radii, k=4, tau_d=1.0, tau_s=1.0, tau_r=0.5).any()


def _line_and_one_gaussian(strat, where, scale: float, step: int, min_radius: float = 0.0):
    """30 opaque gaussians on a line 10 m ahead of `forward_camera()` and one more at `where` with `scale`, through
    `strat`'s hooks at `step` (scene scale 10). The extra one's screen radius must exceed `min_radius` (of the
    width). Returns (gaussians, report)."""
    cam = forward_camera()
    pts = np.vstack([np.c_[np.full(30, 10.0), np.linspace(-1, 1, 30), np.full(30, 1.5)], [where]])
    gs = init_gaussians(pts, [], colors=np.full((31, 3), 0.5))
    with torch.no_grad():
        gs.params["scales"][-1] = np.log(scale)
        gs.params["opacities"][:] = 2.0
    opts = ops.make_optimizers(gs, {k: 1e-3 for k in gs.params})
    state = strat.initialize_state(len(gs), scene_scale=10.0)
    out = gs.render(cam)
    assert float(out.radii[-1]) / cam.width > min_radius
    strat.step_pre_backward(out)
    out.rgb.sum().backward()
    return gs, strat.step_post_backward(gs, opts, state, step, out, _context(pts, cam))


def test_short_runs_apply_the_neighbourhood_pruning():
    # a run too short for an opacity reset (the default 1500 iterations) must still prune by Eq. 31: it used to
    # wait for the first reset, as 3DGS's size pruning does (Vanilla3DGS still does), so there it never ran
    from super4dr_core.config import from_dict
    from super4dr_core.mapping.config import MapOptimizerConfig
    from super4dr_core.mapping.optimizer import MapOptimizer

    strat = MapOptimizer(from_dict(MapOptimizerConfig, {"iterations": 400, "modules": {
        "ground_completion": False, "ga_densification": False}})).strategy()
    assert isinstance(strat, RadarGrowth) and strat.nb_pruning
    assert strat.nb_after < strat.refine_stop_iter < 400 < strat.reset_every
    step = (strat.nb_after // strat.refine_every + 1) * strat.refine_every
    assert step <= strat.refine_stop_iter
    gs, report = _line_and_one_gaussian(strat, [12.0, 2.0, 1.5], 3.0, step)  # isolated and large: Eq. 31's case
    assert report["pruned"] >= 1 and len(gs) >= 30
    assert float(gs.means.detach()[:, 1].max()) < 1.5  # the isolated one (and any copy grown from it) went


@pytest.mark.parametrize("scale2d_stop", [0, 10**6])
def test_screen_radius_pruning_is_off_unless_asked(scale2d_stop):
    # gsplat's DefaultStrategy leaves the screen-radius criterion off (refine_scale2d_stop_iter 0): a small isolated
    # gaussian 1 m from a camera covers most of its image and survives, unless the criterion is switched on
    strat = RadarGrowth(ground_completion=False, ga_densification=False, sky_decoupling=False, nb_after=0,
                        refine_start_iter=0, refine_every=10, refine_stop_iter=100,
                        refine_scale2d_stop_iter=scale2d_stop)
    # scale 0.3: below prune_scale3d x scene scale (1.0), not large in 3D
    gs, _ = _line_and_one_gaussian(strat, [1.0, 0.0, 1.5], 0.3, 10, min_radius=strat.prune_scale2d)
    near_kept = bool((gs.means.detach()[:, 0] < 5.0).any())
    assert near_kept == (scale2d_stop == 0)


def test_sky_votes():
    cam = forward_camera()
    sky = np.zeros((48, 64), bool)
    sky[:20] = True
    uv, z = cam.project(np.array([[10.0, 0, 5.0], [10.0, 0, 0.0], [-5.0, 0, 1.0], [10.0, 0, 60.0]]))
    seen, in_sky = sky_votes(uv, z, sky)
    assert seen.tolist() == [True, True, False, False] and in_sky.tolist() == [True, False, False, False]


def _context(points, cam):
    img = np.full((cam.height, cam.width, 3), 0.5, np.float32)
    return RefineContext(Keyframe(img, cam), 0)


def test_vanilla_clones_and_splits_high_gradient_gaussians():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(8, 12, 50), rng.uniform(-1, 1, 50), rng.uniform(1, 2, 50)]
    cam = forward_camera()
    gs = init_gaussians(pts, [], colors=np.full((50, 3), 0.2))
    opts = ops.make_optimizers(gs, {k: 1e-3 for k in gs.params})
    strat = Vanilla3DGS(refine_start_iter=0, refine_every=1, reset_every=1000, grow_scale3d=0.02)
    state = strat.initialize_state(len(gs), scene_scale=10.0)
    out = gs.render(cam)
    strat.step_pre_backward(out)
    (out.rgb - 1.0).abs().mean().backward()
    ctx = _context(pts, cam)
    report = strat.step_post_backward(gs, opts, state, 1, out, ctx)
    assert report["cloned"] + report["split"] > 0
    assert len(gs) == 50 + report["cloned"] + report["split"] - report["pruned"]
    assert state["grad2d"].shape[0] == len(gs) and float(state["grad2d"].abs().sum()) == 0  # reset


def test_radar_growth_keeps_the_sky_mask_through_edits():
    cam = forward_camera()
    pts = np.array([[10.0, 0.0, 5.0], [10.0, 0.3, 5.0], [10.0, 0.0, 0.5], [10.0, 0.3, 0.5]])
    gs = init_gaussians(pts, [], colors=np.full((4, 3), 0.5))
    opts = ops.make_optimizers(gs, {k: 1e-3 for k in gs.params})
    strat = RadarGrowth(refine_start_iter=100, ground_completion=False, ga_densification=False)
    state = strat.initialize_state(len(gs), scene_scale=10.0)
    sky = np.zeros((48, 64), bool)
    sky[: cam.height // 2 - 2] = True
    ctx = _context(pts, cam)
    ctx.sky = sky
    out = gs.render(cam)
    strat.step_pre_backward(out)
    out.rgb.sum().backward()
    report = strat.step_post_backward(gs, opts, state, 1, out, ctx)
    mask = RadarGrowth.sky_mask(state)
    assert mask[:2].all() and not mask[2:4].any()
    # sky completion: far gaussians behind the 2D sky, in the 3D sky mask from the start
    assert report["sky"] > 0 and len(gs) == 4 + report["sky"] and mask[4:].all()
    depth = gs.means.detach().numpy()[4:, 0]  # the camera looks along +x
    assert np.all(depth > 2.0 * 10.0)
    out = gs.render(cam)
    strat.step_pre_backward(out)
    again = strat.step_post_backward(gs, opts, state, 2, out, ctx)
    assert "sky" not in again  # each view once
    ops.duplicate(gs, opts, state, torch.tensor([True] + [False] * (len(gs) - 1)))
    assert bool(RadarGrowth.sky_mask(state)[-1])  # a clone of a sky gaussian is a sky gaussian
    from super4dr_core.errors import ConfigError
    from super4dr_core.mapping.strategy import make_strategy

    with pytest.raises(ConfigError, match="unknown strategy"):
        make_strategy("nope")
