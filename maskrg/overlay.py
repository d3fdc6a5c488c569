"""The paper-style segmentation overlay: the depth image in grey, matched detections in colour,
missed objects in red, confident false positives outlined yellow.

Kept apart from `maskrg.evaluate` (the COCO report) because the push benchmark draws the same
overlay: an edit to the report must not change the benchmark's fingerprint.
"""

from __future__ import annotations

import cv2
import matplotlib
import numpy as np

FALSE_POSITIVE_SCORE = 0.5  # unmatched detections drawn as false positives from this confidence
OVERLAY_SIDE_PX = 512  # overlays are upscaled (nearest) to about this side so outlines stay visible
# Matched detections take tab10's colours without its red (missed objects) and grey (the depth).
MATCH_COLOURS = tuple(matplotlib.colormaps["tab10"](k)[:3] for k in (0, 1, 2, 4, 5, 6, 8, 9))


def _depth_grey(depth_m: np.ndarray) -> np.ndarray:
    """H x W x 3 in [0, 1]: nearer is brighter, scaled to the image's own depth range; missing
    returns are black."""
    valid = depth_m > 0
    grey = np.zeros(depth_m.shape, np.float32)
    if valid.any():
        lo, hi = np.percentile(depth_m[valid], [1, 99])
        near = 1.0 - np.clip((depth_m - lo) / max(hi - lo, 1e-6), 0, 1)
        grey = np.where(valid, 0.15 + 0.7 * near, 0.0)
    return np.repeat(grey[..., None], 3, axis=2).astype(np.float32)


def _outline(mask: np.ndarray, width: int) -> np.ndarray:
    m = mask.astype(np.uint8)
    kernel = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    return (m > 0) & (cv2.erode(m, kernel) == 0)


def _upscale(a: np.ndarray, s: int) -> np.ndarray:
    return np.repeat(np.repeat(a, s, axis=-2), s, axis=-1) if s > 1 else a


def overlay_rgb(
    depth_m: np.ndarray,
    gt_masks: np.ndarray,
    dt_masks: np.ndarray,
    owner: np.ndarray,
    scores: np.ndarray,
) -> np.ndarray:
    """The paper-style overlay: matched detections in translucent colours with outlines, missed GT
    filled red, unmatched confident detections outlined yellow. owner: per GT its detection or -1."""
    s = max(1, OVERLAY_SIDE_PX // max(depth_m.shape))
    rgb = _upscale(_depth_grey(depth_m).transpose(2, 0, 1), s).transpose(1, 2, 0)
    matched = sorted({int(d) for d in owner if d >= 0})
    for k, d in enumerate(matched):
        mask = _upscale(dt_masks[d], s).astype(bool)
        colour = np.asarray(MATCH_COLOURS[k % len(MATCH_COLOURS)], np.float32)
        rgb[mask] = 0.55 * rgb[mask] + 0.45 * colour
        rgb[_outline(mask, max(1, s // 2))] = colour
    for g in np.flatnonzero(owner < 0):
        mask = _upscale(gt_masks[g], s).astype(bool)
        rgb[mask] = 0.35 * rgb[mask] + 0.65 * np.array([0.9, 0.05, 0.05], np.float32)
    unmatched = set(range(len(scores))) - set(matched)
    for d in sorted(unmatched):
        if scores[d] >= FALSE_POSITIVE_SCORE:
            rgb[_outline(_upscale(dt_masks[d], s).astype(bool), max(1, s // 2))] = (1.0, 0.9, 0.0)
    return np.clip(rgb, 0, 1)
