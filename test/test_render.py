"""The rasterizer: gradcheck, numba vs torch parity, projection vs gsplat's formulas, 3DGS compositing rules."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from super4dr_core.errors import ConfigError
from super4dr_core.mapping.render import Camera, available_backends, render
from super4dr_core.mapping.render.projection import EPS2D, project
from super4dr_core.mapping.render.sh import C0, C1, eval_sh, rgb_to_sh0, sh0_to_rgb


def scene(n: int, seed: int, dtype=torch.float64, W: int = 40, H: int = 32):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * torch.tensor([1.5, 1.0, 0.5], dtype=dtype)
    means = means + torch.tensor([0.0, 0.0, 6.0], dtype=dtype)
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.3 + 0.05
    opac = torch.rand(n, generator=g, dtype=dtype) * 0.6 + 0.2
    cols = torch.rand(n, 3, generator=g, dtype=dtype)
    K = np.array([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]])
    return means, quats, scales, opac, cols, Camera(K, np.eye(4), W, H)


def _outputs(backend, cam):
    def f(m, q, s, o, c):
        r = render(m, q, s, o, c, cam, backend=backend)
        return r.rgb, r.depth, r.normal, r.alpha
    return f


@pytest.mark.parametrize("backend", ["torch", "numba"])
@pytest.mark.parametrize("seed", [0, 1])  # (a scene whose finite differences cross the 1/255 cut-off would fail)
def test_gradcheck_float64(backend, seed):
    m, q, s, o, c, _ = scene(6, seed=seed)
    cam = Camera(np.array([[12.0, 0, 8], [0, 12.0, 6], [0, 0, 1]]), np.eye(4), 16, 12)
    inputs = tuple(t.clone().requires_grad_(True) for t in (m, q, s, o, c))
    assert torch.autograd.gradcheck(_outputs(backend, cam), inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numba_matches_torch_forward_and_backward(seed):
    m, q, s, o, c, cam = scene(80, seed)
    res = {}
    for backend in ("numba", "torch"):
        ps = [t.clone().requires_grad_(True) for t in (m, q, s, o, c)]
        r = render(*ps, cam, backend=backend, background=torch.tensor([0.2, 0.3, 0.4], dtype=torch.float64))
        loss = (r.rgb ** 2).sum() + 0.1 * r.depth.sum() + r.normal.sum() + r.alpha.sum()
        res[backend] = (r.rgb.detach(), r.alpha.detach(), torch.autograd.grad(loss, ps))
    a, b = res["numba"], res["torch"]
    assert torch.allclose(a[0], b[0], atol=1e-10) and torch.allclose(a[1], b[1], atol=1e-10)
    assert float(a[1].max()) > 0.5  # the scene covers the image
    for ga, gb in zip(a[2], b[2], strict=True):
        assert torch.allclose(ga, gb, atol=1e-8, rtol=1e-6)
        assert float(ga.abs().max()) > 0


def test_depth_order_is_the_stable_sort():
    # the binning's radix sort gives mergesort's order: ties in id order, negatives, one shared digit, 100k depths
    from super4dr_core.mapping.render._kernels import depth_order

    rng = np.random.default_rng(0)
    for d in (np.round(rng.normal(size=20_000), 2) + 0.0, rng.uniform(2.0, 3.0, 100_000), np.full(7, 4.5),
              rng.exponential(10.0, 100_000), np.array([], np.float64)):
        assert np.array_equal(depth_order(d), np.argsort(d, kind="mergesort"))


@pytest.mark.parametrize("seed", [0, 1])
def test_alpha_extent_binning_changes_nothing_but_the_work(seed, monkeypatch):
    # binning by the box where alpha >= 1/255 (per axis, opacity-aware) must give the image and gradients of
    # binning by the 3-sigma square, with fewer gaussian-tile pairs: faint and elongated gaussians here
    from super4dr_core.mapping.render import rasterize

    m, q, s, o, c, cam = scene(300, seed, W=64, H=48)
    s = s * torch.tensor([3.0, 0.3, 1.0], dtype=s.dtype)
    o = o * 0.1

    def run():
        ps = [t.clone().requires_grad_(True) for t in (m, q, s, o, c)]
        r = render(*ps, cam, backend="numba")
        loss = (r.rgb ** 2).sum() + 0.1 * r.depth.sum() + r.normal.sum() + r.alpha.sum()
        return r.rgb.detach(), r.alpha.detach(), torch.autograd.grad(loss, ps)

    seen = {}
    real = rasterize.tile_extents

    def capture(conics, opacities, radii):
        seen["extents"] = real(conics, opacities, radii)
        return seen["extents"]

    monkeypatch.setattr(rasterize, "tile_extents", capture)
    tight = run()
    ext_tight = seen["extents"]
    monkeypatch.setattr(rasterize, "tile_extents",
                        lambda conics, opacities, radii: np.repeat(radii.numpy().astype(np.float64)[:, None], 2, 1))
    square = run()
    assert torch.allclose(tight[0], square[0], atol=1e-12) and torch.allclose(tight[1], square[1], atol=1e-12)
    assert float(tight[1].max()) > 0.3
    for ga, gb in zip(tight[2], square[2], strict=True):
        assert torch.allclose(ga, gb, atol=1e-10, rtol=1e-8)
    radii = project(m, q, s, torch.eye(4, dtype=m.dtype), torch.from_numpy(cam.K), cam.width, cam.height).radii
    vis = radii.numpy() > 0
    assert np.all(ext_tight[vis] <= radii.numpy()[vis, None])
    assert ext_tight[vis].prod(1).sum() < 0.6 * (radii.numpy()[vis].astype(float) ** 2).sum()


@pytest.mark.parametrize("threads", [2, 3, 5])
def test_the_tiles_order_across_threads_changes_nothing_but_the_speed(threads, monkeypatch):
    # the kernels' prange visits the tiles interleaved across threads (`tile_order`); every tile is computed by
    # one task alone, so the image and the gradients must equal, bit for bit, those of the tiles in row order
    from super4dr_core.mapping.render import _kernels

    order = _kernels.tile_order(17, threads)
    assert sorted(order.tolist()) == list(range(17))
    assert order[:3].tolist() == list(range(0, 3 * threads, threads))
    m, q, s, o, c, cam = scene(200, 3, W=64, H=48)

    def run(tile_order):
        monkeypatch.setattr(_kernels, "tile_order", tile_order)
        ps = [t.clone().requires_grad_(True) for t in (m, q, s, o, c)]
        r = render(*ps, cam, backend="numba")
        loss = (r.rgb ** 2).sum() + 0.1 * r.depth.sum() + r.normal.sum() + r.alpha.sum()
        return (r.rgb.detach(), r.alpha.detach(), *torch.autograd.grad(loss, ps))

    real = _kernels.tile_order
    interleaved = run(lambda n, _: real(n, threads))
    rows = run(lambda n, _: np.arange(n, dtype=np.int64))
    assert float(interleaved[1].max()) > 0.3
    for a, b in zip(interleaved, rows, strict=True):
        assert torch.equal(a, b)


def _gsplat_projection_reference(mean, cov3d, K, W, H):
    """gsplat's persp_proj + eps2d, written out in numpy for one gaussian in the camera frame."""
    x, y, z = mean
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lim_xp, lim_xn = (W - cx) / fx + 0.3 * W / fx, cx / fx + 0.3 * W / fx
    lim_yp, lim_yn = (H - cy) / fy + 0.3 * H / fy, cy / fy + 0.3 * H / fy
    tx = z * min(lim_xp, max(-lim_xn, x / z))
    ty = z * min(lim_yp, max(-lim_yn, y / z))
    J = np.array([[fx / z, 0, -fx * tx / z**2], [0, fy / z, -fy * ty / z**2]])
    cov2 = J @ cov3d @ J.T + EPS2D * np.eye(2)
    det = np.linalg.det(cov2)
    conic = np.array([cov2[1, 1], -cov2[0, 1], cov2[0, 0]]) / det
    b = 0.5 * (cov2[0, 0] + cov2[1, 1])
    radius = np.ceil(3 * np.sqrt(b + np.sqrt(max(0.1, b * b - det))))
    return np.array([fx * x / z + cx, fy * y / z + cy]), conic, radius


@pytest.mark.parametrize("offaxis", [0.0, 0.7, 4.0])  # 4.0: outside the frustum margin, the Jacobian is clamped
def test_projection_matches_gsplat_formulas(offaxis):
    W, H = 64, 48
    K = np.array([[50.0, 0, 31.0], [0, 55.0, 25.0], [0, 0, 1]])
    mean = np.array([offaxis, -0.4, 5.0])
    quat = np.array([0.9, 0.1, -0.3, 0.2])
    scale = np.array([0.4, 0.1, 0.25])
    proj = project(torch.tensor(mean[None]), torch.tensor(quat[None]), torch.tensor(scale[None]),
                   torch.eye(4, dtype=torch.float64), torch.tensor(K), W, H)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat([quat[1], quat[2], quat[3], quat[0]]).as_matrix()
    cov = R @ np.diag(scale**2) @ R.T
    m2, conic, radius = _gsplat_projection_reference(mean, cov, K, W, H)
    assert np.allclose(proj.means2d[0].numpy(), m2)
    assert np.allclose(proj.conics[0].numpy(), conic)
    if proj.valid[0]:
        assert int(proj.radii[0]) == int(radius)
    n = proj.normals[0].numpy()
    assert np.isclose(np.linalg.norm(n), 1.0) and n @ mean < 0  # the shortest axis, facing the camera
    assert np.allclose(np.abs(n), np.abs(R[:, 1]))


def _gaussians_around_camera(n: int):
    """n gaussians all around a camera at the origin (80x60 px, f 60): many outside its view, some with
    footprints reaching in, varied sizes. Returns means, quats, scales, K and the generator (seeded, for more)."""
    g = torch.Generator().manual_seed(3)
    means = (torch.rand(n, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([40.0, 30.0, 30.0],
                                                                                      dtype=torch.float64)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = torch.exp(torch.randn(n, 3, generator=g, dtype=torch.float64) * 1.2 - 1.0)
    K = torch.tensor([[60.0, 0, 40], [0, 60.0, 30], [0, 0, 1]], dtype=torch.float64)
    return means, quats, scales, K, g


def test_projection_prefilter_keeps_every_gaussian_a_view_can_show():
    # gaussians all around the camera, many outside the view with footprints reaching into it: the cheap bound
    # must keep every one the full projection finds valid, with the same conics, radii and normals
    from super4dr_core.mapping.render.projection import _project_covariances

    means, quats, scales, K, g = _gaussians_around_camera(4000)
    n = len(means)
    view = torch.eye(4, dtype=torch.float64)
    p = project(means, quats, scales, view, K, 80, 60)
    zs = torch.where(means[:, 2].abs() < 1e-6, torch.full_like(means[:, 2], 1e-6), means[:, 2])
    lx, ly = (80 - 40) / 60 + 0.3 * 80 / 60, (60 - 30) / 60 + 0.3 * 60 / 60
    tx = zs * torch.clamp(means[:, 0] / zs, -lx, lx)
    ty = zs * torch.clamp(means[:, 1] / zs, -ly, ly)
    conics, radii, valid, normals = _project_covariances(means, zs, tx, ty, p.means2d, quats, scales, view[:3, :3],
                                                         K, 80, 60, 0.05, 1e4)
    assert 200 < int(valid.sum()) < n // 2  # a mix of seen and unseen
    outside = valid & ((p.means2d[:, 0] < 0) | (p.means2d[:, 0] > 80) | (p.means2d[:, 1] < 0)
                       | (p.means2d[:, 1] > 60))
    assert int(outside.sum()) > 20  # centres off the image whose footprint reaches in
    assert torch.equal(p.valid, valid) and torch.equal(p.radii, radii)
    assert torch.allclose(p.conics[valid], conics[valid]) and torch.allclose(p.normals[valid], normals[valid])


@pytest.mark.parametrize("masked", [True, False])
def test_numba_projection_equals_the_torch_one_with_its_gradients(masked):
    # the fused numba projection (forward and hand-written backward) against autograd through `project`: gaussians
    # all around a posed camera (culled, clamped Jacobians, footprints reaching in from outside), gradients into
    # means, quaternions, scales and the view matrix (pose refinement); masked: only what the rasterizer reads
    from scipy.spatial.transform import Rotation

    from super4dr_core.mapping.render.projection import project_numba

    means, quats, scales, K, g = _gaussians_around_camera(4000)
    n = len(means)
    view = np.eye(4)
    view[:3, :3] = Rotation.from_rotvec([0.1, -0.2, 0.05]).as_matrix()
    view[:3, 3] = [0.3, -0.2, 1.0]
    weights = [torch.randn(shape, generator=g, dtype=torch.float64) for shape in ((n, 2), (n, 3), (n,), (n, 3))]
    res = {}
    for name, fn in (("torch", project), ("numba", project_numba)):
        ps = [t.clone().requires_grad_(True) for t in (means, quats, scales)]
        vm = torch.tensor(view, requires_grad=True)
        p = fn(*ps, vm, K, 80, 60)
        m = p.valid.double() if masked else torch.ones(n, dtype=torch.float64)
        loss = sum(((out if out.dim() == 2 else out[:, None]) * (w if w.dim() == 2 else w[:, None]) * m[:, None]).sum()
                   for out, w in zip((p.means2d, p.conics, p.depths, p.normals), weights, strict=True))
        res[name] = (p, torch.autograd.grad(loss, ps + [vm]))
    (a, ga), (b, gb) = res["torch"], res["numba"]
    assert 200 < int(a.valid.sum()) < n // 2
    assert torch.equal(a.valid, b.valid) and torch.equal(a.radii, b.radii)
    for k in ("means2d", "conics", "depths", "normals"):
        x, y = getattr(a, k).detach(), getattr(b, k).detach()
        assert torch.allclose(x, y, rtol=1e-10, atol=1e-9), k
    for x, y in zip(ga, gb, strict=True):
        assert torch.allclose(x, y, rtol=1e-9, atol=1e-9 * float(x.abs().max()))
        assert float(x.abs().max()) > 0


def test_culling_and_radii():
    m = torch.tensor([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [100.0, 0.0, 5.0]], dtype=torch.float64)
    q = torch.tensor([[1.0, 0, 0, 0]] * 3, dtype=torch.float64)
    s = torch.full((3, 3), 0.1, dtype=torch.float64)
    K = torch.tensor([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]], dtype=torch.float64)
    p = project(m, q, s, torch.eye(4, dtype=torch.float64), K, 64, 48)
    assert p.valid.tolist() == [True, False, False]
    sigma = np.sqrt((50 * 0.1 / 5.0) ** 2 + EPS2D)
    assert int(p.radii[0]) == int(np.ceil(3 * sigma)) and int(p.radii[1]) == 0


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_front_to_back_compositing_and_early_stop(backend):
    # 12 opaque gaussians in a row along the optical axis: the front one's colour dominates, transmittance stops
    # at 1e-4 (3DGS's early stop), so alpha never exceeds 1 - 1e-4 and the far ones add nothing
    n = 12
    m = torch.stack([torch.zeros(n), torch.zeros(n), torch.arange(n) + 3.0], 1).double()
    q = torch.tensor([[1.0, 0, 0, 0]]).double().repeat(n, 1)
    s = torch.full((n, 3), 2.0).double()
    o = torch.full((n,), 0.99).double()
    c = torch.zeros(n, 3).double()
    c[0, 0] = 1.0
    c[1:, 2] = 1.0
    cam = Camera(np.array([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]]), np.eye(4), 16, 16)
    r = render(m, q, s, o, c, cam, backend=backend)
    centre = r.rgb[8, 8]
    assert float(centre[0]) > 0.98 and float(centre[2]) < 0.02
    assert float(r.alpha.max()) <= 1 - 1e-4 + 1e-12
    assert float(r.expected_depth()[8, 8]) == pytest.approx(3.0, abs=0.1)


def test_single_channel_and_background():
    m, q, s, o, c, cam = scene(30, 5)
    r = render(m, q, s, o, c[:, :1], cam, background=torch.tensor([1.0], dtype=torch.float64))
    assert r.rgb.shape == (cam.height, cam.width, 1)
    far = r.alpha < 1e-3
    assert torch.allclose(r.rgb[far][:, 0], torch.ones(int(far.sum()), dtype=torch.float64), atol=1e-3)


@pytest.mark.parametrize("backend", ["torch", "numba"])
def test_colour_only_render_equals_the_full_one_for_a_colour_loss(backend):
    # geometry=False composites the colours alone: the same image, alpha and colour-loss gradients, no depth/normal
    m, q, s, o, c, cam = scene(80, 3)
    bg = torch.tensor([0.2, 0.3, 0.4], dtype=torch.float64)
    res = {}
    for geometry in (True, False):
        ps = [t.clone().requires_grad_(True) for t in (m, q, s, o, c)]
        r = render(*ps, cam, backend=backend, background=bg, geometry=geometry)
        res[geometry] = (r, torch.autograd.grad((r.rgb ** 2).sum() + r.alpha.sum(), ps))
    (full, g_full), (colour, g_colour) = res[True], res[False]
    assert colour.depth is None and colour.normal is None and full.depth is not None
    assert torch.allclose(full.rgb, colour.rgb, atol=1e-12) and torch.allclose(full.alpha, colour.alpha, atol=1e-12)
    for a, b in zip(g_full, g_colour, strict=True):
        assert torch.allclose(a, b, atol=1e-10, rtol=1e-8)
        assert float(a.abs().max()) > 0


def test_unknown_backend_is_a_config_error():
    m, q, s, o, c, cam = scene(3, 0)
    with pytest.raises(ConfigError, match="backend"):
        render(m, q, s, o, c, cam, backend="vulkan")


def test_spherical_harmonics():
    rgb = torch.rand(10, 3)
    assert torch.allclose(sh0_to_rgb(rgb_to_sh0(rgb)), rgb, atol=1e-6)
    coeffs = torch.randn(10, 16, 3)
    dirs = torch.randn(10, 3)
    assert torch.allclose(eval_sh(0, coeffs[:, :1], dirs), C0 * coeffs[:, 0] + 0.5)
    # band 1 is linear in the direction: only the y coefficient set, seen along +y and -y
    one = torch.zeros(1, 16, 1)
    one[0, 1, 0] = 1.0
    up, down = torch.tensor([[0.0, 1.0, 0.0]]), torch.tensor([[0.0, -1.0, 0.0]])
    assert float(eval_sh(1, one[:, :4], up)) == pytest.approx(0.5 - C1)
    assert float(eval_sh(1, one[:, :4], down)) == pytest.approx(0.5 + C1)
    # the degree-3 band is orthogonal to direction-independent colour: it averages to 0 over the sphere
    band3 = torch.zeros(1, 16, 1)
    band3[0, 12, 0] = 1.0
    dirs = torch.randn(20000, 3)
    assert float(eval_sh(3, band3.expand(20000, -1, -1), dirs).mean()) == pytest.approx(0.5, abs=0.01)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="gsplat parity needs CUDA (no GPU on this machine)")
def test_gsplat_matches_numba_on_gpu():
    pytest.importorskip("gsplat")
    assert "gsplat" in available_backends()
    m, q, s, o, c, cam = scene(200, 1, dtype=torch.float32, W=64, H=48)
    ref = render(m, q, s, o, c, cam, backend="numba")
    dev = [t.cuda() for t in (m, q, s, o, c)]
    out = render(*dev, cam, backend="gsplat")
    assert torch.allclose(out.rgb.cpu(), ref.rgb, atol=2e-3)
    assert torch.allclose(out.alpha.cpu(), ref.alpha, atol=2e-3)
