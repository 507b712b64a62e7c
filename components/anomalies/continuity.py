"""A crack is one line: the pieces of a thin candidate linked across the short gaps between them.

The detector's blur and Canny (``edges.detect``) lose a crack's hairline stretches, a pixel wide at
the close scan's standoff: seed 7's crack_00, 26 cm long, came out as 17 pieces, the truth's thin
links between them missing, and its centroid (where the laser is aimed) 3.7 mm towards its thick
end. Each piece is joined to its neighbours by the shortest segment between them, as a minimum
spanning tree over the pieces (scipy's), only across gaps up to ``max_gap_cells`` and only along
the crack: the segment within ``max_angle_deg`` of the direction of each piece long enough to have
one. The frames' area is not changed by it (what they flagged is what they covered). Written
here: the endpoint linking is a few lines on top of OpenCV's components and scipy's tree; no
library links crack fragments.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import minimum_spanning_tree


def _direction(cells: np.ndarray, min_cells: int = 6, elongation: float = 2.0) -> np.ndarray | None:
    """A piece's principal direction (row, col), or None for a blob with none."""
    if len(cells) < min_cells:
        return None
    centred = cells - cells.mean(0)
    _, s, vt = np.linalg.svd(centred.astype(float), full_matrices=False)
    return vt[0] if s[0] >= elongation * s[1] else None


def linked(region: np.ndarray, max_gap_cells: float, max_angle_deg: float = 35.0) -> np.ndarray:
    """``region`` (bool cells of one thin candidate) with its pieces linked (one-cell-wide segments)."""
    count, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
    if count <= 2:
        return region
    pieces = [np.column_stack(np.nonzero(labels == i)) for i in range(1, count)]
    n = len(pieces)
    gaps, ends = np.zeros((n, n)), {}
    for i in range(n):
        for j in range(i + 1, n):
            d = np.linalg.norm(pieces[i][:, None, :] - pieces[j][None, :, :], axis=2)
            a, b = np.unravel_index(int(np.argmin(d)), d.shape)
            if d[a, b] <= max_gap_cells:
                gaps[i, j] = d[a, b]
                ends[(i, j)] = (pieces[i][a], pieces[j][b])
    out = region.astype(np.uint8)
    cos_max = np.cos(np.radians(max_angle_deg))
    directions = [_direction(p) for p in pieces]
    for i, j in zip(*minimum_spanning_tree(csr_matrix(gaps)).nonzero()):
        i, j = min(i, j), max(i, j)
        a, b = ends[(i, j)]
        step = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
        along = [abs(float(step @ d)) >= cos_max for d in (directions[i], directions[j]) if d is not None]
        if all(along):  # (two blobs with no direction of their own: the gap alone decides)
            cv2.line(out, (int(a[1]), int(a[0])), (int(b[1]), int(b[0])), 1, 1)
    return out > 0
