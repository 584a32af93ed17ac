"""Assignment of targets to (anchor, cell) positives, adapted from YOLOv5's rule to any grid.

For one output layer with an ``ny x nx`` grid and ``na`` anchors, a target with grid position
``g = (x̂ nx, ŷ ny)`` (cells; for the ground-plane head the grid tiles ``GridBounds``, for the 2-D
head the image) and size ``s`` (same units as the anchors) is a positive for

* every anchor ``a`` with ``max(s / a, a / s) < anchor_t`` over both size components
  (YOLOv5's ratio test, ``anchor_t = 4``), and
* its centre cell ``floor(g)`` plus the two nearest neighbour cells: the horizontal neighbour on
  the side of the nearer cell edge (left if ``frac(gx) < 0.5``, else right) and likewise the
  vertical one, each only if it lies inside the grid (YOLOv5's 0.5-offset rule).

The regression target of a positive is its centre offset ``g − cell`` ∈ (−0.5, 1.5), which the
heads' ``2σ(t) − 0.5`` parameterisation can reach. Targets whose (x̂, ŷ) lies outside [0, 1]
cannot be placed and are dropped.
"""

from __future__ import annotations

from typing import NamedTuple

import torch


class LayerTargets(NamedTuple):
    """Positives of one layer (P rows). All tensors are on the targets' device."""

    b: torch.Tensor  # (P,) long: image index in the batch
    a: torch.Tensor  # (P,) long: anchor index
    gj: torch.Tensor  # (P,) long: grid row (y)
    gi: torch.Tensor  # (P,) long: grid column (x)
    offset: torch.Tensor  # (P, 2) float: target centre − cell corner, in cells
    t: torch.Tensor  # (P,) long: row of the target in the input ``targets``


# (dx, dy) candidate cells: centre, left, right, up, down
_SHIFTS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


def assign_layer(
    img_idx: torch.Tensor,
    xy_hat: torch.Tensor,
    size: torch.Tensor,
    anchors: torch.Tensor,
    ny: int,
    nx: int,
    anchor_t: float = 4.0,
) -> LayerTargets:
    """Positives of one layer.

    img_idx (T,), xy_hat (T, 2) normalised centres in [0, 1], size (T, 2) target sizes and
    anchors (na, 2) in the same units; returns :class:`LayerTargets` (see module docstring).
    """
    dev = xy_hat.device
    inside = ((xy_hat >= 0) & (xy_hat <= 1)).all(dim=1)
    ratio = size[:, None, :] / anchors[None, :, :].to(size)  # (T, na, 2)
    ok = torch.maximum(ratio, 1.0 / ratio.clamp(min=1e-9)).amax(dim=2) < anchor_t
    ok &= inside[:, None] & (size > 0).all(dim=1)[:, None]
    t_idx, a_idx = ok.nonzero(as_tuple=True)
    g = xy_hat[t_idx] * torch.tensor([nx, ny], device=dev, dtype=xy_hat.dtype)  # (P0, 2) cells
    centre = g.floor().clamp(min=0).minimum(torch.tensor([nx - 1, ny - 1], device=dev))
    frac = g - centre
    size_xy = torch.tensor([nx, ny], device=dev, dtype=g.dtype)
    take = [
        torch.ones_like(frac[:, 0], dtype=torch.bool),
        (frac[:, 0] < 0.5) & (g[:, 0] > 1),
        (frac[:, 0] > 0.5) & (size_xy[0] - g[:, 0] > 1),
        (frac[:, 1] < 0.5) & (g[:, 1] > 1),
        (frac[:, 1] > 0.5) & (size_xy[1] - g[:, 1] > 1),
    ]
    parts_t, parts_a, parts_cell = [], [], []
    for (dx, dy), mask in zip(_SHIFTS, take, strict=True):
        shift = torch.tensor([dx, dy], device=dev, dtype=g.dtype)
        parts_t.append(t_idx[mask])
        parts_a.append(a_idx[mask])
        parts_cell.append(centre[mask] + shift)
    t_all = torch.cat(parts_t)
    cell = torch.cat(parts_cell)
    xy_cells = xy_hat[t_all] * size_xy
    return LayerTargets(
        b=img_idx[t_all].long(),
        a=torch.cat(parts_a).long(),
        gj=cell[:, 1].long(),
        gi=cell[:, 0].long(),
        offset=xy_cells - cell,
        t=t_all.long(),
    )
