"""Drawing helpers the two viewers share (`datagen.scene_view`, `datagen.object_sheet`):
a colour per integer, PNG writing, and rerun recordings that go to a file only.
"""

from __future__ import annotations

import colorsys
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import trimesh

from datagen.errors import DatagenError

GOLDEN_RATIO_CONJUGATE = 0.618033988749895  # hue step that keeps consecutive ids far apart


def distinct_colour(index: int) -> tuple[int, int, int]:
    """An RGB colour (0-255) per integer, with hues far apart for consecutive integers."""
    hue = (index * GOLDEN_RATIO_CONJUGATE) % 1.0
    r, g, b = colorsys.hsv_to_rgb(hue, 0.75, 0.95)
    return (round(r * 255), round(g * 255), round(b * 255))


def write_png(path: Path, image: np.ndarray) -> None:
    """Write a uint8 BGR (or grey) image as a PNG."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise DatagenError(f"PNG encoding failed for {path}")
    path.write_bytes(buf.tobytes())


def rerun_mesh(vertices: np.ndarray, faces: np.ndarray, colour) -> rr.Mesh3D:
    """A triangle mesh as a rerun Mesh3D in one colour, with smooth vertex normals so that
    rerun shades it instead of drawing a flat silhouette."""
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
    return rr.Mesh3D(
        vertex_positions=vertices.astype(np.float32),
        triangle_indices=faces,
        vertex_normals=np.asarray(normals, np.float32),
        albedo_factor=colour,
    )


def open_recording(application_id: str, recording_id: str, out: Path) -> rr.RecordingStream:
    """A recording that streams to `out` only (never a viewer, never the network)."""
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    rec.save(out)
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    rec.flush()
    rec.disconnect()  # writes the file's footer and closes it
