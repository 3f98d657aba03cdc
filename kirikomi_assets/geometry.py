"""Small geometry and texture-lookup helpers every layer uses (a leaf module: numpy only).

Shapes, dtypes and spaces are in each docstring.
"""

from __future__ import annotations

import numpy as np


def distinct_indices(values: np.ndarray, size: int | None = None) -> np.ndarray:
    """The distinct values of ``values`` (any shape, non-negative integers below ``size``; default: their
    maximum + 1), sorted, shape (U,), int64: ``np.unique(values)`` for such, e.g. the vertices faces (F, 3) use.

    A scatter into a flag per value instead of a sort: ~10x faster at 100k triangles, and no first use of
    ``np.unique`` (which imports ``numpy.ma``, ~10 ms of a short command's start-up).
    """
    flat = np.asarray(values).reshape(-1)
    if len(flat) == 0:
        return np.zeros(0, dtype=np.int64)
    seen = np.zeros(int(flat.max()) + 1 if size is None else size, dtype=bool)
    seen[flat] = True
    return np.flatnonzero(seen)


def median(values: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """``np.median(values, axis)`` in float64 (the values converted first: for float64 input the same numbers),
    without its NaN check's first use importing ``numpy.ma`` (~10 ms of a short command's start-up): the middle
    element(s) of a partition, averaged as np.median does. Values with a NaN or an infinity, or none, go to
    np.median itself (its rules for them)."""
    a = np.asarray(values, dtype=np.float64)
    if axis is None:
        a, axis = a.reshape(-1), 0
    n = a.shape[axis]
    if n == 0 or not np.all(np.isfinite(a)):
        return np.median(values, axis=axis)
    middle = [n // 2 - 1, n // 2] if n % 2 == 0 else [n // 2]
    out = np.take(np.partition(a, middle, axis=axis), middle, axis=axis).mean(axis=axis)
    return out if out.ndim else float(out)


def finite_bounds(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), each shape (C,), of the rows of ``values`` (N, C) (or (N, ...), flattened per row) whose values
    are all finite: a vertex no triangle uses may hold NaN, which bounds (a glTF accessor's min/max, a USD extent)
    cannot. Zeros where no row is finite."""
    rows = values.reshape(len(values), -1)
    if rows.dtype.kind == "f":
        rows = rows[np.all(np.isfinite(rows), axis=1)]
    if not len(rows):
        return np.zeros(rows.shape[1], dtype=rows.dtype), np.zeros(rows.shape[1], dtype=rows.dtype)
    return rows.min(axis=0), rows.max(axis=0)


def triangle_areas(triangles: np.ndarray) -> np.ndarray:
    """Areas of triangles, shape (T,), float64, from their corners ``triangles`` (T, 3, 3) in any one space."""
    return 0.5 * np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)


def area_weighted_mean(vertices: np.ndarray, faces: np.ndarray, per_triangle: np.ndarray) -> np.ndarray | None:
    """Mean of a per-triangle value weighted by the triangles' areas, shape (C,), float64, or None when the
    triangles have no area or a value is not finite.

    Args:
        vertices: shape (V, 3), float, any one space; faces: shape (F, 3), int; per_triangle: shape (F, C).
    """
    if not len(faces):
        return None
    area = triangle_areas(vertices[faces].astype(np.float64))
    total = float(area.sum())
    if not (np.isfinite(total) and total > 0 and np.all(np.isfinite(per_triangle))):
        return None
    return (np.asarray(per_triangle, dtype=np.float64) * area[:, None]).sum(axis=0) / total


def sample_nearest(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest-texel lookup with repeat wrap. image (H, W[, C]); uv (2, n) image convention -> (n[, C])."""
    h, w = image.shape[:2]
    x = np.floor(np.mod(uv[0], 1.0) * w).astype(np.int64).clip(0, w - 1)
    y = np.floor(np.mod(uv[1], 1.0) * h).astype(np.int64).clip(0, h - 1)
    return image[y, x]


def rigid_motion(rest: np.ndarray, posed: np.ndarray) -> np.ndarray:
    """Best rotation, uniform scale and translation taking points ``rest`` (N, 3) to ``posed`` (N, 3)
    (Umeyama 1991), as a 4x4 matrix for column vectors. Used when no head joint says how the head moved."""
    mu_r, mu_p = rest.mean(axis=0), posed.mean(axis=0)
    a, b = rest - mu_r, posed - mu_p
    u, sv, vt = np.linalg.svd(b.T @ a / len(rest))
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    fix = np.diag([1.0, 1.0, d])
    rot = u @ fix @ vt
    var = float((a**2).sum() / len(rest))
    scale = float((sv * np.diag(fix)).sum() / var) if var > 0 else 1.0
    m = np.eye(4)
    m[:3, :3] = scale * rot
    m[:3, 3] = mu_p - scale * rot @ mu_r
    return m
