"""The training curve written beside a checkpoint: each loss term per batch (and its epoch mean) and the
validation t_rel / r_rel per epoch (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from super4dr_core.eval.report import _plt

__all__ = ["curve_path", "plot_training_curve"]

_SKIP = {"epoch", "seconds", "batches", "lr"}


def curve_path(checkpoint: str | Path) -> Path:
    """`<checkpoint stem>.curve.png` beside the checkpoint."""
    p = Path(checkpoint)
    return p.with_name(p.stem + ".curve.png")


def plot_training_curve(history: list[dict[str, Any]], path: str | Path) -> Path:
    """Plot a `train` history: left, every loss term against the batch count (thin: per batch, dots: epoch means);
    right, validation t_rel and r_rel per epoch when the run had validation sequences. Returns the PNG path."""
    plt = _plt()
    path = Path(path)
    has_val = any("val_t_rel" in h for h in history)
    fig, axes = plt.subplots(1, 2 if has_val else 1, figsize=(12 if has_val else 7, 4.2), squeeze=False)
    ax = axes[0, 0]
    terms = [k for k in history[0] if k not in _SKIP and not k.startswith("val_")] if history else []
    offset = 0
    colors = {}
    for h in history:
        batches = h.get("batches") or {}
        n = max((len(v) for v in batches.values()), default=1)
        for k in terms:
            c = colors.setdefault(k, f"C{len(colors) % 10}")
            if k in batches:
                ax.plot(offset + np.arange(1, len(batches[k]) + 1), batches[k], "-", color=c, lw=0.6, alpha=0.5)
            ax.plot([offset + n], [h[k]], "o", color=c, label=k if h is history[0] else None)
        offset += n
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("batch")
    ax.set_ylabel("loss (per batch; dots: epoch mean)")
    ax.grid(True, alpha=0.3)
    if terms:
        ax.legend(fontsize=8, ncol=2)
    if has_val:
        ax = axes[0, 1]
        val = [h for h in history if "val_t_rel" in h]
        epochs = [h["epoch"] + 1 for h in val]
        ax.plot(epochs, [h["val_t_rel"] for h in val], "o-", color="C0", label="t_rel (m/m)")
        ax.set_xlabel("epoch")
        ax.set_ylabel("validation t_rel (m/m)", color="C0")
        ax.grid(True, alpha=0.3)
        if any("val_r_rel" in h for h in val):
            ax2 = ax.twinx()
            ax2.plot(epochs, [h.get("val_r_rel", np.nan) for h in val], "s--", color="C3", label="r_rel (deg/m)")
            ax2.set_ylabel("validation r_rel (deg/m)", color="C3")
        ax.set_xticks(epochs)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
