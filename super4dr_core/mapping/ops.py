"""Edits of the gaussian set that keep the Adam state and the per-gaussian strategy state in step (gsplat style).

Every edit is "keep these rows, then append these new ones": the kept rows keep their Adam moments, new rows start
from zero moments, and every per-gaussian tensor in `state` (first dimension N) follows the same edit.
"""

from __future__ import annotations

import math

import torch

from super4dr_core.mapping.gaussians import PARAM_NAMES, Gaussians
from super4dr_core.mapping.render.projection import quat_to_rotmat

__all__ = ["append", "duplicate", "keep", "make_optimizers", "replace", "reset_opacity", "split", "state_rows"]


def make_optimizers(gaussians: Gaussians, lrs: dict[str, float]) -> dict[str, torch.optim.Adam]:
    """One Adam per parameter (as gsplat), so edits can swap a parameter and its moments together."""
    return {k: torch.optim.Adam([gaussians.params[k]], lr=lrs[k], eps=1e-15) for k in PARAM_NAMES}


def _edit(gaussians: Gaussians, optimizers: dict, state: dict, rows: torch.Tensor,
          new: dict[str, torch.Tensor] | None, new_state: dict[str, torch.Tensor] | None = None) -> None:
    n_old = len(gaussians)
    n_new = 0 if new is None else int(new["means"].shape[0])
    for name in PARAM_NAMES:
        old = gaussians.params[name]
        data = old.data[rows]
        if n_new:
            data = torch.cat([data, new[name].to(data)], 0)
        p = torch.nn.Parameter(data)
        opt = optimizers[name]
        st = opt.state.pop(old, {})
        for key in ("exp_avg", "exp_avg_sq"):
            if key in st:
                v = st[key][rows]
                st[key] = torch.cat([v, v.new_zeros((n_new, *v.shape[1:]))], 0) if n_new else v
        opt.param_groups[0]["params"] = [p]
        if st:
            opt.state[p] = st
        gaussians.params[name] = p
    for key, v in list(state.items()):
        if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == n_old:
            kept = v[rows]
            if n_new:
                extra = (new_state or {}).get(key)
                extra = v.new_zeros((n_new, *v.shape[1:])) if extra is None else extra.to(v)
                kept = torch.cat([kept, extra], 0)
            state[key] = kept


def keep(gaussians: Gaussians, optimizers: dict, state: dict, mask: torch.Tensor) -> None:
    """Keep the gaussians where `mask` is true (remove the others)."""
    _edit(gaussians, optimizers, state, torch.nonzero(mask).squeeze(1), None)


def append(gaussians: Gaussians, optimizers: dict, state: dict, new: dict[str, torch.Tensor],
           new_state: dict[str, torch.Tensor] | None = None) -> None:
    """Append new gaussians given as raw parameters (same layout as `gaussians.params`)."""
    _edit(gaussians, optimizers, state, torch.arange(len(gaussians)), new, new_state)


def _rows(gaussians: Gaussians, idx: torch.Tensor) -> dict[str, torch.Tensor]:
    return {k: gaussians.params[k].data[idx].clone() for k in PARAM_NAMES}


def duplicate(gaussians: Gaussians, optimizers: dict, state: dict, mask: torch.Tensor) -> None:
    """Clone the masked gaussians (3DGS's under-reconstruction case); clones inherit the per-gaussian state."""
    idx = torch.nonzero(mask).squeeze(1)
    if len(idx):
        append(gaussians, optimizers, state, _rows(gaussians, idx), state_rows(state, len(gaussians), idx))


def state_rows(state: dict, n: int, idx: torch.Tensor) -> dict[str, torch.Tensor]:
    """Rows `idx` of every per-gaussian state tensor (first dimension n): what new gaussians made from those inherit."""
    return {k: v[idx] for k, v in state.items() if isinstance(v, torch.Tensor) and v.dim() > 0 and v.shape[0] == n}


def split(gaussians: Gaussians, optimizers: dict, state: dict, mask: torch.Tensor, *, copies: int = 2,
          scale_factor: float = 1.6, generator: torch.Generator | None = None) -> None:
    """Replace each masked gaussian by `copies` samples of itself with scales / 1.6 (3DGS's split)."""
    idx = torch.nonzero(mask).squeeze(1)
    if not len(idx):
        return
    new = _rows(gaussians, idx.repeat(copies))
    scales = torch.exp(new["scales"])
    R = quat_to_rotmat(new["quats"])
    noise = torch.randn(scales.shape, generator=generator) * scales
    new["means"] = new["means"] + (R @ noise[..., None]).squeeze(-1)
    new["scales"] = torch.log(scales / scale_factor)
    replace(gaussians, optimizers, state, mask, new, state_rows(state, len(gaussians), idx.repeat(copies)))


def replace(gaussians: Gaussians, optimizers: dict, state: dict, mask: torch.Tensor, new: dict[str, torch.Tensor],
            new_state: dict[str, torch.Tensor] | None = None) -> None:
    """Remove the masked gaussians and append `new` ones in one edit (the kept ones first, in order)."""
    _edit(gaussians, optimizers, state, torch.nonzero(~mask).squeeze(1), new, new_state)


def reset_opacity(gaussians: Gaussians, optimizers: dict, value: float) -> None:
    """Clamp opacities to at most `value` and clear their Adam moments (3DGS's periodic reset)."""
    p = gaussians.params["opacities"]
    with torch.no_grad():
        p.clamp_(max=math.log(value / (1 - value)))
    st = optimizers["opacities"].state.get(p)
    if st:
        for key in ("exp_avg", "exp_avg_sq"):
            if key in st:
                st[key].zero_()
