"""The rotating Q-network: shapes, and the rotation convention against the push directions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pushdqn.actions import N_DIRECTIONS, cell_step
from pushdqn.policy import PushQNet, padded_side, rotate

SIDE = 96


def _blob(row: float, col: float, side: int = SIDE, width: float = 4.0) -> torch.Tensor:
    r, c = torch.meshgrid(torch.arange(side).float(), torch.arange(side).float(), indexing="ij")
    return torch.exp(-((r - row) ** 2 + (c - col) ** 2) / width)[None, None]


def test_rotating_there_and_back_is_the_identity_inside_the_circle():
    image = _blob(40, 55, width=32.0)  # smooth: two bilinear resamplings blur a sharp one
    for k in range(N_DIRECTIONS):
        back = rotate(rotate(image, [k]), [k], inverse=True)
        assert torch.allclose(back[..., 20:76, 20:76], image[..., 20:76, 20:76], atol=0.05), k


@pytest.mark.parametrize("k", range(N_DIRECTIONS))
def test_canonical_plus_column_is_the_push_direction(k):
    # A "network" that, in the canonical frame, reads the input 10 cells further along +column:
    # its un-rotated output at p is hot where p + 10 * step(k) holds the blob.
    target = (48.0, 48.0)
    canonical = rotate(_blob(*target), [k])
    shifted = F.pad(canonical[..., 10:], (0, 10))  # out[q] = in[q + 10 columns]
    out = rotate(shifted, [k], inverse=True)[0, 0]
    row, col = np.unravel_index(int(out.argmax()), out.shape)
    d_row, d_col = cell_step(k)
    assert row == pytest.approx(target[0] - 10 * d_row, abs=1.0)
    assert col == pytest.approx(target[1] - 10 * d_col, abs=1.0)


def test_rotation_grids_are_float32_under_bf16_autocast():
    """The cached grid is the same tensor in and out of autocast, and exact: bf16 would move
    sampling points by up to 2^-7 of the half-width (over a pixel at 320 cells)."""
    from pushdqn.policy import rotation_grid

    rotation_grid.cache_clear()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under = rotation_grid((3, 5), False, 320, 320, torch.device("cpu"))
    assert under.dtype == torch.float32
    rotation_grid.cache_clear()
    plain = rotation_grid((3, 5), False, 320, 320, torch.device("cpu"))
    assert torch.equal(under, plain)
    assert rotation_grid((3, 5), False, 320, 320, torch.device("cpu")) is plain


def test_q_map_shape_and_dtype():
    torch.manual_seed(0)
    net = PushQNet("light").eval()
    colour = torch.zeros(2, SIDE, SIDE, 3, dtype=torch.uint8)
    height = torch.zeros(2, SIDE, SIDE)
    with torch.no_grad():
        q = net(colour, height)
        q3 = net(colour, height, directions=[3])
    assert q.shape == (2, N_DIRECTIONS, SIDE, SIDE) and q.dtype == torch.float32
    assert q3.shape == (2, 1, SIDE, SIDE)
    assert torch.allclose(q3[:, 0], q[:, 3], atol=1e-5)
    assert padded_side(224) == 320


def test_the_network_that_learns_is_the_one_that_acts_and_labels():
    # An update runs in train mode on one state; acting and labelling run in eval mode. With
    # batch statistics (BatchNorm) the two would normalise differently; they must agree.
    torch.manual_seed(0)
    net = PushQNet("light")
    colour = torch.randint(0, 256, (1, SIDE, SIDE, 3), dtype=torch.uint8)
    height = torch.rand(1, SIDE, SIDE) * 0.05
    with torch.no_grad():
        trained = net.train()(colour, height, directions=[5])
        acting = net.eval()(colour, height, directions=[5])
    assert torch.allclose(trained, acting, atol=1e-6)
