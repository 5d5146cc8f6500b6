"""numba kernels of the EWA projection (`projection.project`'s math, fused per gaussian as gsplat's
`fully_fused_projection`): one pass forward, one pass backward with the gradients written out by hand.

Each parallel task takes a chunk of gaussians with its own small scratch matrices (no allocation per gaussian).
Compiled on first call and cached on disk; import lazily. `projection.project` (torch autograd) is the reference:
the tests hold values and gradients equal.
"""

import numpy as np
from numba import njit, prange

CHUNK = 2048  # gaussians per parallel task


@njit(cache=True, nogil=True, inline="always")
def _mm(A, ta, B, tb, out, acc):
    """out (+)= op(A) @ op(B), op a transpose where ta / tb (small dense matrices)."""
    rows = A.shape[1] if ta else A.shape[0]
    inner = A.shape[0] if ta else A.shape[1]
    cols = B.shape[0] if tb else B.shape[1]
    for i in range(rows):
        for j in range(cols):
            v = 0.0
            for k in range(inner):
                v += (A[k, i] if ta else A[i, k]) * (B[j, k] if tb else B[k, j])
            out[i, j] = out[i, j] + v if acc else v


@njit(cache=True, nogil=True, inline="always")
def _rotation(q, R):
    """R (3, 3) of the quaternion q = w x y z (normalised here); returns the norm and the unit quaternion."""
    norm = max(np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]), 1e-12)
    w, x, y, z = q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return norm, w, x, y, z


@njit(cache=True, nogil=True, inline="always")
def _argmin3(s):
    """torch.argmin of three values: the first smallest."""
    k = 0
    if s[1] < s[k]:
        k = 1
    if s[2] < s[k]:
        k = 2
    return k


@njit(cache=True, nogil=True, inline="always")
def _to_camera(m, Rw, tw):
    """A world point in the camera frame (x, y, z) and z kept off zero for the divisions (zs)."""
    x = Rw[0, 0] * m[0] + Rw[0, 1] * m[1] + Rw[0, 2] * m[2] + tw[0]
    y = Rw[1, 0] * m[0] + Rw[1, 1] * m[1] + Rw[1, 2] * m[2] + tw[1]
    z = Rw[2, 0] * m[0] + Rw[2, 1] * m[1] + Rw[2, 2] * m[2] + tw[2]
    return x, y, z, (1e-6 if abs(z) < 1e-6 else z)


@njit(cache=True, nogil=True, inline="always")
def _camera_axis(Rw, R, k, out):
    """out = Rw R[:, k]: a gaussian's axis k in the camera frame."""
    for r in range(3):
        out[r] = Rw[r, 0] * R[0, k] + Rw[r, 1] * R[1, k] + Rw[r, 2] * R[2, k]


@njit(cache=True, nogil=True, inline="always")
def _covariances(R, s, Rw, M, cov_w, tmp, cov_c):
    """M = R diag(s), the world covariance M M^T and the camera one Rw M M^T Rw^T (into the given buffers)."""
    for r in range(3):
        for c in range(3):
            M[r, c] = R[r, c] * s[c]
    _mm(M, False, M, True, cov_w, False)
    _mm(Rw, False, cov_w, False, tmp, False)
    _mm(tmp, False, Rw, True, cov_c, False)


@njit(cache=True, nogil=True, inline="always")
def _jacobian(J, fx, fy, zs, tx, ty):
    J[0, 0], J[0, 1], J[0, 2] = fx / zs, 0.0, -fx * tx / (zs * zs)
    J[1, 0], J[1, 1], J[1, 2] = 0.0, fy / zs, -fy * ty / (zs * zs)


@njit(parallel=True, cache=True, nogil=True)
def project_forward(means, quats, scales, Rw, tw, fx, fy, cx, cy, width, height, near, far, eps2d):
    """means2d (N, 2), conics (N, 3), depths (N,), normals (N, 3), radii (N,) int32, valid (N,), candidates (N,):
    `projection.project` for every gaussian (zeros where the cheap bound rules a gaussian out, as there)."""
    n = means.shape[0]
    dt = means.dtype
    means2d = np.empty((n, 2), dt)
    depths = np.empty(n, dt)
    conics = np.zeros((n, 3), dt)
    normals = np.zeros((n, 3), dt)
    radii = np.zeros(n, np.int32)
    valid = np.zeros(n, np.bool_)
    cand = np.zeros(n, np.bool_)
    lim_xp, lim_xn = (width - cx) / fx + 0.3 * width / fx, cx / fx + 0.3 * width / fx
    lim_yp, lim_yn = (height - cy) / fy + 0.3 * height / fy, cy / fy + 0.3 * height / fy
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        buf = np.empty((5, 3, 3))
        R, M, cov_w, tmp, cov_c = buf[0], buf[1], buf[2], buf[3], buf[4]
        J, JC, cov2 = np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 2))
        nc = np.empty(3)
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            m = means[i]
            x, y, z, zs = _to_camera(m, Rw, tw)
            u, v = fx * x / zs + cx, fy * y / zs + cy
            means2d[i, 0], means2d[i, 1] = u, v
            depths[i] = z
            tx = zs * min(max(x / zs, -lim_xn), lim_xp)
            ty = zs * min(max(y / zs, -lim_yn), lim_yp)
            s = scales[i]
            jf2 = (fx / zs) ** 2 * (1 + (tx / zs) ** 2) + (fy / zs) ** 2 * (1 + (ty / zs) ** 2)
            r_ub = 3.0 * np.sqrt(jf2 * max(s[0], s[1], s[2]) ** 2 + eps2d + 0.5) + 2.0
            if not (near < z < far and u + r_ub > 0 and u - r_ub < width and v + r_ub > 0 and v - r_ub < height):
                continue
            cand[i] = True
            _rotation(quats[i], R)
            _covariances(R, s, Rw, M, cov_w, tmp, cov_c)
            _jacobian(J, fx, fy, zs, tx, ty)
            _mm(J, False, cov_c, False, JC, False)
            _mm(JC, False, J, True, cov2, False)
            a, b, c = cov2[0, 0] + eps2d, cov2[0, 1], cov2[1, 1] + eps2d
            det = a * c - b * b
            ds = det if det > 0 else 1.0
            conics[i, 0], conics[i, 1], conics[i, 2] = c / ds, -b / ds, a / ds
            mid = 0.5 * (a + c)
            lam = mid + np.sqrt(max(mid * mid - det, 0.1))
            rad = np.int32(np.ceil(3.0 * np.sqrt(lam)))
            ok = (near < z < far and det > 0 and rad > 0 and u + rad > 0 and u - rad < width and v + rad > 0
                  and v - rad < height)
            valid[i] = ok
            radii[i] = rad if ok else 0
            k = _argmin3(s)
            _camera_axis(Rw, R, k, nc)
            facing = -1.0 if nc[0] * x + nc[1] * y + nc[2] * z > 0 else 1.0
            for r in range(3):
                normals[i, r] = nc[r] * facing
    return means2d, conics, depths, normals, radii, valid, cand


@njit(cache=True, nogil=True, inline="always")
def _quat_gradient(dR, norm, w, x, y, z, out):
    """out = d/d(unnormalised quaternion) from d/dR of the rotation of the normalised one."""
    gw = 2 * (-z * dR[0, 1] + y * dR[0, 2] + z * dR[1, 0] - x * dR[1, 2] - y * dR[2, 0] + x * dR[2, 1])
    gx = 2 * (y * dR[0, 1] + z * dR[0, 2] + y * dR[1, 0] - 2 * x * dR[1, 1] - w * dR[1, 2] + z * dR[2, 0]
              + w * dR[2, 1] - 2 * x * dR[2, 2])
    gy = 2 * (-2 * y * dR[0, 0] + x * dR[0, 1] + w * dR[0, 2] + x * dR[1, 0] + z * dR[1, 2] - w * dR[2, 0]
              + z * dR[2, 1] - 2 * y * dR[2, 2])
    gz = 2 * (-2 * z * dR[0, 0] - w * dR[0, 1] + x * dR[0, 2] + w * dR[1, 0] - 2 * z * dR[1, 1] + y * dR[1, 2]
              + x * dR[2, 0] + y * dR[2, 1])
    dot = gw * w + gx * x + gy * y + gz * z
    if norm <= 1e-12:  # the clamped norm is a constant
        dot = 0.0
    out[0], out[1], out[2], out[3] = (gw - w * dot) / norm, (gx - x * dot) / norm, (gy - y * dot) / norm, \
        (gz - z * dot) / norm


@njit(parallel=True, cache=True, nogil=True)
def project_backward(means, quats, scales, Rw, tw, fx, fy, cx, cy, width, height, eps2d, cand,
                     g_means2d, g_conics, g_depths, g_normals, with_view):
    """Gradients of `project_forward`'s means2d, conics, depths and normals: d/d means (N, 3), quats (N, 4),
    scales (N, 3), and (with_view) each chunk's share of d/d Rw, tw (chunks, 12: Rw row-major, then tw)."""
    n = means.shape[0]
    dt = means.dtype
    n_chunks = (n + CHUNK - 1) // CHUNK
    g_m = np.zeros((n, 3), dt)
    g_q = np.zeros((n, 4), dt)
    g_s = np.zeros((n, 3), dt)
    g_view = np.zeros((n_chunks, 12))
    lim_xp, lim_xn = (width - cx) / fx + 0.3 * width / fx, cx / fx + 0.3 * width / fx
    lim_yp, lim_yn = (height - cy) / fy + 0.3 * height / fy, cy / fy + 0.3 * height / fy
    for chunk in prange(n_chunks):
        buf = np.empty((10, 3, 3))
        R, M, cov_w, tmp, cov_c = buf[0], buf[1], buf[2], buf[3], buf[4]
        d_cov_c, d_cov_w, dM, dR, dRw = buf[5], buf[6], buf[7], buf[8], buf[9]
        J, dJ, GJ = np.empty((2, 3)), np.empty((2, 3)), np.empty((2, 3))
        G, JtG = np.zeros((2, 2)), np.empty((3, 2))
        dp, nc, dnc = np.empty(3), np.empty(3), np.empty(3)
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            m = means[i]
            x, y, z, zs = _to_camera(m, Rw, tw)
            gu, gv = g_means2d[i, 0], g_means2d[i, 1]
            dp[0], dp[1], dp[2] = gu * fx / zs, gv * fy / zs, g_depths[i]
            dzs = -gu * fx * x / (zs * zs) - gv * fy * y / (zs * zs)
            dRw[:] = 0.0
            if cand[i]:
                s = scales[i]
                norm, w, qx, qy, qz = _rotation(quats[i], R)
                _covariances(R, s, Rw, M, cov_w, tmp, cov_c)
                rx, ry = x / zs, y / zs
                ux, uy = min(max(rx, -lim_xn), lim_xp), min(max(ry, -lim_yn), lim_yp)
                tx, ty = zs * ux, zs * uy
                _jacobian(J, fx, fy, zs, tx, ty)
                _mm(J, False, cov_c, False, GJ, False)  # J cov_c, for cov2
                a = GJ[0, 0] * J[0, 0] + GJ[0, 1] * J[0, 1] + GJ[0, 2] * J[0, 2] + eps2d
                b = GJ[0, 0] * J[1, 0] + GJ[0, 1] * J[1, 1] + GJ[0, 2] * J[1, 2]
                c = GJ[1, 0] * J[1, 0] + GJ[1, 1] * J[1, 1] + GJ[1, 2] * J[1, 2] + eps2d
                det = a * c - b * b
                g0, g1, g2 = g_conics[i, 0], g_conics[i, 1], g_conics[i, 2]
                if det > 0:
                    d2 = det * det
                    da = g0 * (-c * c / d2) + g1 * (b * c / d2) + g2 * (1.0 / det - a * c / d2)
                    db = g0 * (2 * b * c / d2) + g1 * (-1.0 / det - 2 * b * b / d2) + g2 * (2 * a * b / d2)
                    dc = g0 * (1.0 / det - a * c / d2) + g1 * (a * b / d2) + g2 * (-a * a / d2)
                else:  # conic = (c, -b, a): the safe determinant is a constant
                    da, db, dc = g2, -g1, g0
                G[0, 0], G[0, 1], G[1, 1] = da, db, dc  # d/d cov2 (its [0, 1] entry is the one read)
                _mm(J, True, G, False, JtG, False)
                _mm(JtG, False, J, False, d_cov_c, False)  # J^T G J
                _mm(G, False, J, False, GJ, False)
                _mm(GJ, False, cov_c, True, dJ, False)  # G J cov_c^T
                _mm(G, True, J, False, GJ, False)
                _mm(GJ, False, cov_c, False, dJ, True)  # + G^T J cov_c
                z2, z3 = zs * zs, zs * zs * zs
                dzs += (-fx / z2 * dJ[0, 0] - fy / z2 * dJ[1, 1] + 2 * fx * tx / z3 * dJ[0, 2]
                        + 2 * fy * ty / z3 * dJ[1, 2])
                dtx, dty = -fx / z2 * dJ[0, 2], -fy / z2 * dJ[1, 2]
                if -lim_xn < rx < lim_xp:  # tx = x
                    dp[0] += dtx
                else:  # tx = zs * limit
                    dzs += dtx * ux
                if -lim_yn < ry < lim_yp:
                    dp[1] += dty
                else:
                    dzs += dty * uy
                _mm(Rw, True, d_cov_c, False, tmp, False)
                _mm(tmp, False, Rw, False, d_cov_w, False)  # Rw^T d_cov_c Rw
                if with_view:  # d_cov_c Rw cov_w^T + d_cov_c^T Rw cov_w
                    _mm(d_cov_c, False, Rw, False, tmp, False)
                    _mm(tmp, False, cov_w, True, dRw, True)
                    _mm(d_cov_c, True, Rw, False, tmp, False)
                    _mm(tmp, False, cov_w, False, dRw, True)
                for r in range(3):
                    for k in range(3):
                        tmp[r, k] = d_cov_w[r, k] + d_cov_w[k, r]
                _mm(tmp, False, M, False, dM, False)  # (G + G^T) M
                for k in range(3):
                    g_s[i, k] = dM[0, k] * R[0, k] + dM[1, k] * R[1, k] + dM[2, k] * R[2, k]
                    for r in range(3):
                        dR[r, k] = dM[r, k] * s[k]
                # the normal: the shortest axis R[:, k] in the camera frame, facing the camera (the sign a constant)
                k = _argmin3(s)
                _camera_axis(Rw, R, k, nc)
                facing = -1.0 if nc[0] * x + nc[1] * y + nc[2] * z > 0 else 1.0
                for r in range(3):
                    dnc[r] = g_normals[i, r] * facing
                for r in range(3):
                    dR[r, k] += Rw[0, r] * dnc[0] + Rw[1, r] * dnc[1] + Rw[2, r] * dnc[2]
                if with_view:
                    for r in range(3):
                        for col in range(3):
                            dRw[r, col] += dnc[r] * R[col, k]
                _quat_gradient(dR, norm, w, qx, qy, qz, g_q[i])
            if abs(z) >= 1e-6:
                dp[2] += dzs
            for col in range(3):
                g_m[i, col] = Rw[0, col] * dp[0] + Rw[1, col] * dp[1] + Rw[2, col] * dp[2]
            if with_view:
                for r in range(3):
                    for col in range(3):
                        g_view[chunk, 3 * r + col] += dRw[r, col] + dp[r] * m[col]
                    g_view[chunk, 9 + r] += dp[r]
    return g_m, g_q, g_s, g_view
