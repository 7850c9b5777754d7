"""Mask -> ordered centreline pixels: largest component, skeleton on the cropped box, geodesic path from the base."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from skimage.morphology import skeletonize

from cosserat.validation import as_vector

from ._checks import as_mask
from ._stats import median

_OFFSETS = np.array([(0, 1), (1, -1), (1, 0), (1, 1)])  # half of the 8-neighbourhood (row, col)
MIN_ROD_ELONGATION = 8.0   # area / (inscribed radius)² of a rod region: 2 length / radius (a disc: π, a square: 4)
MAX_HOLE_FRACTION = 0.02   # enclosed background above this fraction of the region (and a rod width squared): a ring


@dataclass(frozen=True)
class SkeletonPath:
    """An ordered skeleton path of one rod silhouette (image coordinates, pixel centres at integers)."""

    uv: np.ndarray            # (N, 2) path pixels (u = column, v = row), base end first
    component: np.ndarray     # (h, w) bool mask of the kept component inside the crop
    offset: tuple[int, int]   # (row0, col0) of the crop in the full image
    half_width: float         # median half-width of the silhouette (pixels)
    image_shape: tuple[int, int]

    def inside(self, uv: np.ndarray) -> np.ndarray:
        """Return a bool array: whether each (u, v) pixel position falls inside the kept component."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        c = np.rint(uv[:, 0]).astype(int) - self.offset[1]
        r = np.rint(uv[:, 1]).astype(int) - self.offset[0]
        h, w = self.component.shape
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out = np.zeros(len(uv), dtype=bool)
        out[ok] = self.component[r[ok], c[ok]]
        return out


def mask_bbox(mask: np.ndarray, margin: int = 2) -> tuple[slice, slice]:
    """Return (row slice, col slice) of the mask's bounding box grown by `margin` pixels (clipped)."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask is empty: no rod pixels to reconstruct")
    H, W = mask.shape
    return (slice(max(rows[0] - margin, 0), min(rows[-1] + margin + 1, H)),
            slice(max(cols[0] - margin, 0), min(cols[-1] + margin + 1, W)))


def largest_component(mask: np.ndarray) -> np.ndarray:
    """Return the largest 8-connected component of a bool mask (same shape, bool)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, dtype=bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def check_not_border_only(mask: np.ndarray) -> None:
    """Raise ValueError if the mask is empty or every mask pixel lies on the image's outer frame."""
    if not mask.any():
        raise ValueError("mask is empty: no rod pixels to reconstruct")
    inner = mask[1:-1, 1:-1]
    if not inner.any():
        raise ValueError("mask touches the image border only: no rod pixels inside the image")


def check_rod_like(comp: np.ndarray, inscribed: float) -> None:
    """Raise ValueError naming the mask when its region (h, w) bool, of inscribed radius ``inscribed`` px, cannot be a
    rod seen from the side: a ring or loop (it encloses background) or a blob no longer than about two widths."""
    from scipy.ndimage import binary_fill_holes
    area = int(comp.sum())
    holes = int(np.sum(binary_fill_holes(comp) & ~comp))
    if holes > max(MAX_HOLE_FRACTION * area, 4.0 * inscribed**2):
        raise ValueError(f"mask encloses {holes} px of background inside its region of {area} px (a ring or loop): "
                         "that is not one rod seen from the side")
    if inscribed > 1.0 and area < MIN_ROD_ELONGATION * inscribed**2:
        raise ValueError(f"mask does not look like a rod: its region of {area} px is {2 * inscribed:.0f} px wide, "
                         f"at most {area / (4 * inscribed**2):.1f} widths long (a blob such as a filled square; a "
                         f"rod must be seen over at least {MIN_ROD_ELONGATION / 4:.0f} of its widths)")


def trace_skeleton(mask, base_uv) -> SkeletonPath:
    """Skeletonise the largest component of `mask` and return the geodesic path from `base_uv` to the far end.

    mask: (H, W) bool; base_uv: (u, v) pixel near the base end. Returns a SkeletonPath (pixels).
    """
    mask = as_mask("mask", mask)
    base = as_vector("base_uv", base_uv, 2)
    check_not_border_only(mask)
    rs, cs = mask_bbox(mask, margin=2)
    comp = largest_component(mask[rs, cs])
    dist = cv2.distanceTransform(np.pad(comp, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    check_rod_like(comp, float(dist.max()))
    # a wide silhouette is skeletonised at a reduced scale: the path only seeds the sub-pixel fit
    step = int(max(1, dist.max() // 6))
    small = comp[step // 2::step, step // 2::step] if step > 1 else comp
    skel = skeletonize(small)
    rr, cc = np.nonzero(skel)
    if rr.size < 2:
        raise ValueError("mask is too thin or too small to hold a rod (skeleton has < 2 pixels)")
    half_width = median(dist[np.minimum(rr * step + step // 2, comp.shape[0] - 1),
                             np.minimum(cc * step + step // 2, comp.shape[1] - 1)])
    local_base = (base - (cs.start, rs.start) - step // 2) / step
    order = _geodesic_path(skel, rr, cc, local_base)
    uv = np.stack([cc[order] * step + step // 2 + cs.start, rr[order] * step + step // 2 + rs.start], axis=1)
    uv = uv.astype(float)
    return SkeletonPath(uv=uv, component=comp, offset=(rs.start, cs.start),
                        half_width=max(half_width, 0.5), image_shape=mask.shape)


def _geodesic_path(skel: np.ndarray, rr: np.ndarray, cc: np.ndarray, base_uv_local: np.ndarray) -> np.ndarray:
    """Return indices into (rr, cc): the shortest skeleton path from the pixel nearest the base to the farthest one."""
    n = rr.size
    index = -np.ones(skel.shape, dtype=np.int64)
    index[rr, cc] = np.arange(n)
    h, w = skel.shape
    src, dst, wts = [], [], []
    for dr, dc in _OFFSETS:
        r2, c2 = rr + dr, cc + dc
        ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
        j = np.full(n, -1)
        j[ok] = index[r2[ok], c2[ok]]
        hit = j >= 0
        src.append(np.flatnonzero(hit))
        dst.append(j[hit])
        wts.append(np.full(hit.sum(), np.hypot(dr, dc)))
    src, dst, wts = np.concatenate(src), np.concatenate(dst), np.concatenate(wts)
    graph = coo_matrix((wts, (src, dst)), shape=(n, n)).tocsr()
    start = int(np.argmin((cc - base_uv_local[0]) ** 2 + (rr - base_uv_local[1]) ** 2))
    d, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
    d[~np.isfinite(d)] = -1.0
    node = int(np.argmax(d))
    path = [node]
    while node != start:
        node = int(pred[node])
        path.append(node)
    return np.array(path[::-1])
