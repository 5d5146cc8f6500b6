"""Odometry network checkpoints: one format for training (`train`, `save_untrained`) and inference
(`LearnedMotion`). A checkpoint holds only tensors and plain types, so `torch.load(..., weights_only=True)` reads
it; `version` guards the layout."""

from __future__ import annotations

from pathlib import Path

import torch

from super4dr_core import __version__
from super4dr_core.config import from_dict, to_dict
from super4dr_core.errors import OdometryError
from super4dr_core.odometry.config import NetworkConfig
from super4dr_core.odometry.network import RadarOdometryNet

__all__ = ["CHECKPOINT_VERSION", "build_checkpoint", "load_checkpoint", "read_checkpoint"]

CHECKPOINT_VERSION = 1


def build_checkpoint(net: RadarOdometryNet, optimizer, scheduler, config, epoch: int, history: list[dict]) -> dict:
    """The checkpoint dict of a network and its training state (tensors and plain types only); `config` is the
    TrainConfig."""
    return {"version": CHECKPOINT_VERSION, "super4dr_version": __version__, "state_dict": net.state_dict(),
            "network": to_dict(config.network), "train": to_dict(config), "epoch": epoch,
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "history": history}


def read_checkpoint(path: str | Path) -> dict:
    """A checkpoint dict, loaded weights_only and checked; OdometryError otherwise."""
    try:
        ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError) as err:
        raise OdometryError(f"cannot load model {path}: {err}") from err
    if not isinstance(ckpt, dict) or ckpt.get("version") != CHECKPOINT_VERSION:
        raise OdometryError(f"{path} is not a super4dr odometry checkpoint (version {CHECKPOINT_VERSION})")
    return ckpt


def load_checkpoint(path: str | Path) -> tuple[RadarOdometryNet, dict]:
    """The network of a checkpoint (eval mode) and the checkpoint dict; weights_only loading."""
    ckpt = read_checkpoint(path)
    net = RadarOdometryNet(from_dict(NetworkConfig, ckpt["network"]))
    net.load_state_dict(ckpt["state_dict"])
    net.eval()
    return net, ckpt
