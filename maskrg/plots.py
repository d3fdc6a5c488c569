"""Mask-RG's training curves (curves.png) and the moving average the figures share; drawn with
common.figures (no pyplot, no backend switch)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.figures import save_figure, subplots
from common.runlog import read_jsonl


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to `window` values (shorter at the start)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return values
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, values.size + 1)
    lo = np.maximum(0, idx - window)
    return (csum[idx] - csum[lo]) / (idx - lo)


def plot_training_curves(train_log: Path, val_log: Path, out_png: Path) -> None:
    """Total and per-head losses (smoothed) and validation segm / bbox AP per epoch."""
    train, val = read_jsonl(train_log), read_jsonl(val_log)
    fig, (ax_loss, ax_ap) = subplots(1, 2, figsize=(11, 4))
    if train:
        its = np.array([r["iteration"] for r in train])
        window = max(1, len(train) // 50)
        for key in (
            "loss",
            "loss_classifier",
            "loss_box_reg",
            "loss_mask",
            "loss_objectness",
            "loss_rpn_box_reg",
        ):
            if key in train[0]:
                vals = moving_average(np.array([r[key] for r in train]), window)
                ax_loss.plot(its, vals, lw=2 if key == "loss" else 1, label=key)
        ax_loss.set_yscale("log")
    ax_loss.set(xlabel="iteration", ylabel="loss (moving average)", title="training loss")
    ax_loss.legend(fontsize=7)
    ax_loss.grid(alpha=0.3)
    if val:
        epochs = [r["epoch"] + 1 for r in val]
        for iou_type, style in (("segm", "-o"), ("bbox", "--s")):
            ax_ap.plot(epochs, [r[iou_type]["AP"] for r in val], style, label=f"{iou_type} AP")
            ax_ap.plot(
                epochs,
                [r[iou_type]["AR100"] for r in val],
                style,
                alpha=0.4,
                label=f"{iou_type} AR100",
            )
    ax_ap.set(xlabel="epoch", ylabel="COCO AP@[.5:.95]", title="validation", ylim=(0, 1))
    ax_ap.legend(fontsize=7)
    ax_ap.grid(alpha=0.3)
    save_figure(fig, out_png)
