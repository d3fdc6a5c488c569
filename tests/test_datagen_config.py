"""datagen.config: the range checks of the two sections and the config -> parameters mapping."""

from __future__ import annotations

from dataclasses import asdict

import pytest

from datagen.config import DatagenConfig
from datagen.objects import DecompositionParams
from datagen.objects_config import ObjectsConfig


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (
            lambda: ObjectsConfig(coacd_threshold=2.0),
            r"coacd_threshold must be in \[0.01, 1\], got 2.0",
        ),
        (lambda: ObjectsConfig(max_hull_vertices=3), r"max_hull_vertices must be in \[4, 256\]"),
        (lambda: DatagenConfig(image_size=8), r"image_size must be in \[16, 4096\], got 8"),
        (lambda: DatagenConfig(depth_scale_m=0.1), r"depth_scale_m must be in \[1e-05, 0.01\]"),
        (lambda: DatagenConfig(camera_fov_deg=150.0), r"camera_fov_deg must be in \[1, 120\]"),
    ],
)
def test_out_of_range_values_name_the_field_and_its_range(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_range_ends_are_allowed():
    ObjectsConfig(coacd_threshold=0.01, max_hull_vertices=256)
    DatagenConfig(image_size=16, depth_scale_m=1e-2, camera_fov_deg=1.0)


def test_decomposition_params_read_the_coacd_fields():
    cfg = ObjectsConfig(coacd_threshold=0.2, coacd_seed=7, max_convex_hulls=5)
    assert asdict(DecompositionParams.from_config(cfg)) == {
        "threshold": 0.2,
        "max_convex_hulls": 5,
        "max_hull_vertices": cfg.max_hull_vertices,
        "preprocess_resolution": cfg.preprocess_resolution,
        "sample_resolution": cfg.sample_resolution,
        "seed": 7,
    }
