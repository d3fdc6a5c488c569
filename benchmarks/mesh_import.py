"""Mesh import on a folder of foreign-like meshes: which rung of the repair ladder each needed.

    .venv/bin/python benchmarks/mesh_import.py [--folder DIR] [--out benchmarks/results/mesh_import.json]

Writes 18 mesh files of the kinds people hand over (generated here, in millimetres: closed and
open pieces in one OBJ, GLB scenes with node transforms, STL triangle soup, PLY scans with
colours and holes, quads, an inside-out part, an overlapping union, a flat label, an empty
file) into --folder (a temporary one by default), imports them with `--scale 0.001` as
`pipelines objects import` does, and prints one JSON document: per file the rung, the steps,
the visual and proxy volumes and the time, and the rejections with their reasons. Keep the
folder to run the set through the pipeline (README "Object sets").
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse
import json
import tempfile
import time

import numpy as np
import trimesh

from common.files import write_json_atomic
from common.machine import machine
from datagen import mesh_import


def _shift(mesh: trimesh.Trimesh, x: float = 0.0, y: float = 0.0, z: float = 0.0):
    mesh = mesh.copy()
    mesh.apply_translation((x, y, z))
    return mesh


def _open(mesh: trimesh.Trimesh, keep) -> trimesh.Trimesh:
    """`mesh` with only the faces whose centres pass `keep` (an open surface)."""
    part = trimesh.Trimesh(mesh.vertices, mesh.faces[keep(mesh.triangles_center)], process=False)
    part.remove_unreferenced_vertices()
    return part


def _scene(*placed: tuple[trimesh.Trimesh, tuple[float, float, float]]) -> trimesh.Scene:
    scene = trimesh.Scene()
    for k, (mesh, xyz) in enumerate(placed):
        transform = np.eye(4)
        transform[:3, 3] = xyz
        scene.add_geometry(mesh, node_name=f"node{k}", geom_name=f"g{k}", transform=transform)
    return scene


def write_foreign_folder(folder: Path, seed: int = 0) -> list[str]:
    """The 18 files; returns their names."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    box = trimesh.creation.box((40.0, 30.0, 20.0))
    cyl = trimesh.creation.cylinder(12.0, 40.0, sections=32)
    ball = trimesh.creation.icosphere(3, 18.0)
    torus = trimesh.creation.torus(20.0, 6.0)
    files: dict[str, object] = {
        "01_block.obj": box,
        "02_peg.stl": cyl,  # STL: triangle soup
        "03_ball_scan.ply": ball,
        "04_mug_body_and_handle.obj": _scene(
            (_open(cyl, lambda c: c[:, 2] < 19.0), (0, 0, 0)),  # open top
            (trimesh.creation.torus(9.0, 2.5), (14.0, 0, 0)),
        ),
        "05_stool.glb": _scene(
            (trimesh.creation.box((50.0, 50.0, 6.0)), (0, 0, 30.0)),
            *[
                (trimesh.creation.box((6.0, 6.0, 30.0)), (x, y, 12.0))
                for x in (-20, 20)
                for y in (-20, 20)
            ],
        ),
        "06_cone_soup.stl": trimesh.creation.cone(15.0, 35.0, sections=24),
        "07_tray_open_top.obj": _open(box, lambda c: c[:, 2] < 9.9),
        "08_bowl_scan.ply": _open(ball, lambda c: c[:, 2] < 4.0),
        "09_cross_overlap.obj": trimesh.util.concatenate(
            [trimesh.creation.box((60.0, 12.0, 12.0)), trimesh.creation.box((12.0, 60.0, 12.0))]
        ),
        "10_quads.obj": None,  # written by hand below
        "11_two_bolts.obj": _scene(
            (trimesh.creation.cylinder(4.0, 30.0), (0, 0, 0)),
            (trimesh.creation.cylinder(4.0, 30.0), (15.0, 0, 0)),
        ),
        "12_holey_scan.ply": trimesh.Trimesh(
            ball.vertices, ball.faces[rng.random(len(ball.faces)) > 0.03], process=False
        ),
        "13_half_ring.obj": _open(torus, lambda c: c[:, 0] < 12.0),
        "14_label_sheet.ply": trimesh.Trimesh(
            [[0, 0, 0], [40, 0, 0], [40, 25, 0], [0, 25, 0]], [[0, 1, 2], [0, 2, 3]]
        ),
        "15_duplicated_faces.obj": trimesh.Trimesh(
            box.vertices, np.vstack([box.faces, box.faces[:4], [[0, 0, 1]]]), process=False
        ),
        "16_inside_out.obj": _inverted(box),
        "17_l_bracket.glb": _scene(
            (trimesh.creation.box((40.0, 10.0, 10.0)), (0, 0, 0)),
            (trimesh.creation.box((10.0, 10.0, 30.0)), (15.0, 0, 15.0)),
        ),
        "18_broken_export.obj": b"",  # an empty file
    }
    for name, content in files.items():
        path = folder / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        elif content is None:
            path.write_text(_quad_box_obj((35.0, 35.0, 10.0)))
        else:
            content.export(path)
    return sorted(files)


def _inverted(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh = mesh.copy()
    mesh.invert()
    return mesh


def _quad_box_obj(size) -> str:
    sx, sy, sz = (s / 2 for s in size)
    corners = [(x, y, z) for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)]
    quads = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    return (
        "\n".join(
            [f"v {x} {y} {z}" for x, y, z in corners]
            + [f"f {a} {b} {c} {d}" for a, b, c, d in quads]
        )
        + "\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, default=None, help="write the meshes here (kept)")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.folder or Path(tmp) / "foreign"
        names = write_foreign_folder(folder)
        t0 = time.perf_counter()
        report = mesh_import.import_folder(folder, "foreign", Path(tmp) / "objects", scale=0.001)
        seconds = time.perf_counter() - t0
    rungs = [r["rung"] for r in report.repairs.values()]
    result = {
        "benchmark": "mesh_import",
        "machine": machine(),
        "files": len(names),
        "imported": len(report.imported),
        "rejected": [{"file": Path(f).name, "reason": reason} for f, reason in report.rejected],
        "by_rung": {rung: rungs.count(rung) for rung in ("clean", "pieces", "remesh")},
        "with_proxy": sum(r["proxy"] for r in report.repairs.values()),
        "import_seconds": round(seconds, 2),
        "objects": report.repairs,
    }
    if args.out:
        write_json_atomic(args.out, result)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
