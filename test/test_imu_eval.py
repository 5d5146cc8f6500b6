"""Velocity against IMU (super4dr_core.eval.imu) on a synthetic carried sensor: exact velocities agree, wrong ones
do not (the TI recording's real check is in test_ti_mmwave.py)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from super4dr_core.errors import EvaluationError
from super4dr_core.eval.imu import compare_with_imu
from super4dr_core.types import ImuSamples

RATE = 200.0


def _carried(accel_bias=(0.0, 0.0, 0.0)):
    """3 s at rest, 10 s walking in curves while turning and tilting, 3 s at rest; the IMU at 200 Hz, the
    velocity (IMU frame) at 10 Hz."""
    t = np.arange(0, 16, 1 / RATE)
    s = np.clip((t - 3) / 10, 0, 1)
    bump = np.sin(np.pi * s) ** 2  # 0 at rest, smooth start and stop
    v_world = np.stack([1.2 * bump * np.cos(0.8 * t), 1.2 * bump * np.sin(0.8 * t), 0.1 * bump * np.sin(2 * t)], 1)
    rates = np.stack([0.3 * bump * np.sin(1.3 * t), 0.2 * bump * np.cos(0.7 * t), 0.9 * bump], 1)
    R = [np.eye(3)]
    for k in range(1, len(t)):
        R.append(R[-1] @ Rotation.from_rotvec(0.5 * (rates[k] + rates[k - 1]) / RATE).as_matrix())
    R = np.array(R)
    a_world = np.gradient(v_world, 1 / RATE, axis=0)
    accel = np.einsum("nji,nj->ni", R, a_world + [0, 0, 9.81]) + accel_bias
    imu = ImuSamples((t * 1e9).astype(np.int64), rates, accel)
    every = slice(0, None, int(RATE / 10))
    return imu, imu.stamps_ns[every], np.einsum("nji,nj->ni", R, v_world)[every]


def test_exact_velocities_agree_and_a_flipped_sign_does_not():
    imu, stamps, v = _carried(accel_bias=(0.05, -0.03, 0.02))
    c = compare_with_imu(imu, stamps, v)
    assert 10.5 < c.motion_s < 12.5 and c.tilt_error_deg < 0.1
    np.testing.assert_allclose(c.accel_bias, (0.05, -0.03, 0.02), atol=0.01)
    for w in c.windows:
        assert w.median_mps < 0.02 and w.null_median_mps > 0.3, w
    flipped = compare_with_imu(imu, stamps, -v)
    assert all(w.median_mps > w.null_median_mps for w in flipped.windows)
    rotated = compare_with_imu(imu, stamps, v @ Rotation.from_euler("z", 90, degrees=True).as_matrix().T)
    assert all(w.median_mps > 0.5 * w.null_median_mps for w in rotated.windows)


def test_missing_velocities_are_skipped_and_no_rest_is_an_error():
    imu, stamps, v = _carried()
    v[::3] = np.nan
    c = compare_with_imu(imu, stamps, v)
    assert all(w.median_mps < 0.02 for w in c.windows)
    with pytest.raises(EvaluationError, match="rest before"):
        compare_with_imu(imu, stamps, v, gravity_s=5.0)
    with pytest.raises(EvaluationError, match="nothing moved"):
        compare_with_imu(imu, stamps, np.zeros_like(v))
