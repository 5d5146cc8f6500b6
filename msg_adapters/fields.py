"""Field-name configuration for radar point clouds."""

from __future__ import annotations

from dataclasses import dataclass

VELOCITY_ALIASES = ("v_r", "doppler", "velocity", "vel", "radial_velocity", "vr", "v_radial", "rrv", "range_rate")
RCS_ALIASES = ("rcs", "RCS", "power", "intensity", "snr", "SNR", "amplitude")


@dataclass
class FieldConfig:
    """Names of the coordinate and feature fields; `velocity`/`rcs`, when not empty, win over the alias lists.

    An explicit name that is absent from a cloud gives None for that feature, like a missing alias.
    """

    x: str = "x"  # PointCloud2 field of the x coordinate
    y: str = "y"  # PointCloud2 field of the y coordinate
    z: str = "z"  # PointCloud2 field of the z coordinate (absent: a 2-D radar, z = 0)
    velocity: str = ""  # the radial-velocity field (empty: the first of velocity_aliases the cloud has)
    rcs: str = ""  # the RCS / intensity field (empty: the first of rcs_aliases the cloud has)
    velocity_aliases: tuple[str, ...] = VELOCITY_ALIASES  # radial-velocity field names tried in order
    rcs_aliases: tuple[str, ...] = RCS_ALIASES  # RCS field names tried in order

    def resolve(self, available: list[str]) -> tuple[str | None, str | None]:
        """Names of the velocity and RCS fields among `available` (exact match first, then case-insensitive)."""
        return (
            _pick(self.velocity, self.velocity_aliases, available),
            _pick(self.rcs, self.rcs_aliases, available),
        )


def _pick(explicit: str | None, aliases: tuple[str, ...], available: list[str]) -> str | None:
    if explicit:
        return explicit if explicit in available else None
    for name in aliases:
        if name in available:
            return name
    lower = {a.lower(): a for a in available}
    for name in aliases:
        if name.lower() in lower:
            return lower[name.lower()]
    return None
