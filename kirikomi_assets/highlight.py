"""The kirikomi (cut-in) band of the 2013 thesis, eqs. (2.1)-(2.9), as pure vectorized numpy.

Everything the thesis computes lives here and nowhere else; the renderer, the baker and the validator
call these functions. Symbols follow the thesis (see ``../shared/METHOD.md``):

==========  ================================================================================
symbol      meaning
==========  ================================================================================
N           unit outward normal of the highlight sphere at the point seen through a pixel
A           the character's head-up vector (unit)
B           the character's forward / facing vector (unit, orthogonal to A)
G = A x B   the character's side vector (its left, for a right-handed frame)
O, P        camera position, character (head) position
E           (P - O) / |P - O|, direction from the camera to the character
C, H        the camera's up vector and forward vector
Y           world up (the thesis writes (0, 1, 0); we take the asset's up axis)
e           ``width``: maximum vertical width of the band, in units of A.N
h           ``offset``: band position along A, in units of A.N
i, j        ``upper_limit`` / ``lower_limit`` of the band position
n           ``cut``: where the cut-in ends
r           ``profile_length``: how much length the band keeps when seen from the side
==========  ================================================================================

Per view, ``f`` (2.2), ``F`` (2.6) and ``m`` (2.9) are constants; per pixel only N varies. The band
test (2.1) is written as a signed distance ``s = e*g/2 - |A.N - f|`` (inside where ``s > 0``), which
lets a renderer anti-alias the edge from the screen-space derivative of ``s``.

Where the thesis leaves a case open, this module decides:

* ``F = E x A`` is used unnormalised, as printed: when the camera looks along A it shrinks to zero,
  ``l`` tends to 1/2 everywhere and the band becomes an even ring. That limit is continuous.
* ``K/|K|`` (2.9) has no limit when the camera looks along A. We use ``K.B / max(|K|, delta)``, which
  equals the thesis for ``|K| >= delta`` and tends continuously to 0 (the side-view length) as
  ``|K| -> 0``; ``delta = KB_DEGENERATE_DELTA``.
* ``width_mode='paper'`` keeps (2.9) as printed (the back view as short as the side view);
  ``'mirrored'`` uses ``min(1 - |K^.B|, 1 - r)`` so the back is as long as the front.
* ``cut_side='right'`` is the thesis (the band is widest at the screen-right edge of the head);
  ``'left'`` flips ``F`` so a mirrored design cuts in from the other side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import ParameterError
from .parameters import ALIASES, CUT_SIDES, KNOWN_EFFECTS, WIDTH_MODES, HighlightParams, parse_color

__all__ = ["ALIASES", "CUT_SIDES", "KNOWN_EFFECTS", "WIDTH_MODES", "HighlightParams", "parse_color", "ViewTerms",
           "view_terms", "view_terms_for", "band_offset_and_half_width", "band_offsets", "band_signed_distance",
           "band_inside", "KB_DEGENERATE_DELTA"]

#: Below this length of K (eq. 2.8, the camera forward projected on the head's horizontal plane)
#: K^.B is blended towards 0 so the band length stays continuous when looking along A.
KB_DEGENERATE_DELTA = 1e-2


# ---------------------------------------------------------------------------------------------------
# Per-view terms
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ViewTerms:
    """The band's per-view constants.

    Attributes:
        f: band centre along A, eq. (2.2), in units of A.N.
        cut_direction: ``F = E x A`` (eq. 2.6), shape (3,), float64, world space; negated for
            ``cut_side='left'``. Not normalised, as printed.
        m: the length term of eq. (2.9) (after the width mode), a scalar.
        k: the camera-pitch term of eq. (2.4), kept for reports.
        kb: ``K^.B`` as used in (2.9) (blended near the degenerate view), kept for reports.
    """

    f: float
    cut_direction: np.ndarray
    m: float
    k: float
    kb: float


def _vec(v: Any, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"'{name}' must be three finite numbers, got {v!r}")
    return a


def view_terms(
    params: HighlightParams,
    head_up: Any,
    head_forward: Any,
    world_up: Any,
    camera_position: Any,
    head_position: Any,
    camera_up: Any,
    camera_forward: Any,
) -> ViewTerms:
    """Eqs. (2.2)-(2.9) for one view.

    Args:
        params: the band parameters.
        head_up: A, shape (3,), world space, unit.
        head_forward: B, shape (3,), world space, unit and orthogonal to A (see ``HeadFrame``).
        world_up: Y, shape (3,), world space, unit.
        camera_position: O, shape (3,), world space.
        head_position: P, shape (3,), world space (the sphere centre).
        camera_up: C, shape (3,), world space, any non-zero length.
        camera_forward: H, shape (3,), world space, any non-zero length.
    """
    A = _vec(head_up, "head_up")
    B = _vec(head_forward, "head_forward")
    Y = _vec(world_up, "world_up")
    C = _vec(camera_up, "camera_up")
    H = _vec(camera_forward, "camera_forward")
    eye_to_head = _vec(head_position, "head_position") - _vec(camera_position, "camera_position")

    c2 = float(C @ C)
    if c2 == 0.0:
        raise ParameterError("camera up vector C is zero: eq. (2.3) divides by |C|^2")
    dist = float(np.linalg.norm(eye_to_head))
    if dist == 0.0:
        raise ParameterError("camera position O equals the head position P: E = (P - O)/|P - O| is undefined")

    D = (B @ C) / c2 * C  # (2.3)
    k = float(D @ Y)  # (2.4)
    f = max(min(params.offset + k, params.upper_limit), params.lower_limit)  # (2.2)

    E = eye_to_head / dist
    F = np.cross(E, A)  # (2.6), unnormalised as printed
    if params.cut_side == "left":
        F = -F

    G = np.cross(A, B)
    K = (H @ B) / (B @ B) * B + (H @ G) / (G @ G) * G  # (2.8)
    kb = float(K @ B) / max(float(np.linalg.norm(K)), KB_DEGENERATE_DELTA)
    if params.width_mode == "paper":
        m = min(kb + 1.0, 1.0 - params.profile_length)  # (2.9) as printed
    else:
        m = min(1.0 - abs(kb), 1.0 - params.profile_length)  # back view as long as the front
    return ViewTerms(f=float(f), cut_direction=F, m=float(m), k=k, kb=kb)


def view_terms_for(setup: Any, camera: Any) -> ViewTerms:
    """:func:`view_terms` of a highlight setup seen from a camera: the one call every consumer makes.

    Args:
        setup: a :class:`~kirikomi_assets.setup.HighlightSetup` (``params``, ``frame.up`` = A,
            ``frame.forward`` = B, ``world_up`` = Y, ``sphere.center`` = P).
        camera: a :class:`~kirikomi_assets.render.camera.Camera` (``eye`` = O, ``true_up`` = C,
            ``forward`` = H), world space.
    """
    return view_terms(setup.params, setup.frame.up, setup.frame.forward, setup.world_up, camera.eye,
                      setup.sphere.center, camera.true_up, camera.forward)


# ---------------------------------------------------------------------------------------------------
# Per-pixel band
# ---------------------------------------------------------------------------------------------------
def band_offset_and_half_width(nx, ny, nz, ax, ay, az, fx, fy, fz, f, m_plus_cut, half_width_max):
    """The per-point math of the band test (2.1) with (2.5) and (2.7): the one definition of the band.

    Written with arithmetic and numpy ufuncs only, so that numpy runs it on whole arrays and numba
    compiles the very same function for scalars inside a per-pixel kernel (``render/kernels.py``).

    Args:
        nx, ny, nz: components of N, world space, unit: arrays of one shape (float32 or float64) or scalars.
        ax, ay, az: A, the head-up vector, world space, unit (scalars of N's dtype).
        fx, fy, fz: F = E x A from :func:`view_terms` (``ViewTerms.cut_direction``), world space.
        f: the band centre (2.2); m_plus_cut: ``m + n`` from (2.9) and the cut; half_width_max: ``e / 2``.
    Returns:
        ``(x, half_width)``: ``x = A.N - f`` and ``half_width = e*g/2``; eq. (2.1) reads ``|x| < half_width``.
    """
    x = ax * nx + ay * ny + az * nz - f  # A.N - f, eq. (2.1)
    l_term = (fx * nx + fy * ny + fz * nz + 1.0) * 0.5  # l, eq. (2.7)
    g = np.minimum(l_term - m_plus_cut, 1.0)  # g, eq. (2.5)
    return x, g * half_width_max


def band_offsets(normals: np.ndarray, head_up: np.ndarray, terms: ViewTerms,
                 params: HighlightParams) -> tuple[np.ndarray, np.ndarray]:
    """The two quantities of the band test (2.1): where the point is, and how wide the band is there.

    Args:
        normals: N, shape (3, ...) (component axis first), float32 or float64, world space, unit.
        head_up: A, shape (3,), world space, unit.
        terms: the view's constants from :func:`view_terms`.
        params: the band parameters (``width`` and ``cut`` are used).

    Returns:
        ``(x, half_width)``, each shape ``normals.shape[1:]``, dtype of ``normals``: ``x = A.N - f`` the
        offset from the band's centre line, and ``half_width = e*g/2`` with g from (2.5) and (2.7)
        (negative past the cut, where there is no band). Eq. (2.1) reads ``|x| < half_width``.
    """
    normals = np.asarray(normals)
    scalar = normals.dtype.type
    A = [scalar(a) for a in np.asarray(head_up, dtype=np.float64)]
    F = [scalar(c) for c in np.asarray(terms.cut_direction, dtype=np.float64)]
    # elementwise on purpose: a tensordot here is a BLAS call whose threads spin on after it returns
    return band_offset_and_half_width(normals[0], normals[1], normals[2], *A, *F, scalar(terms.f),
                                      scalar(terms.m + params.cut), scalar(params.width * 0.5))


def band_signed_distance(
    normals: np.ndarray, head_up: np.ndarray, terms: ViewTerms, params: HighlightParams
) -> np.ndarray:
    """Signed distance to the band edge, ``s = e*g/2 - |A.N - f|``, in units of A.N.

    Shapes and spaces as :func:`band_offsets`. The sphere point is inside the band where ``s > 0``
    (eq. 2.1 is strict). Where ``g <= 0`` (past the cut) ``s`` is negative whatever A.N is.
    """
    x, half_width = band_offsets(normals, head_up, terms, params)
    return half_width - np.abs(x)


def band_inside(normals: np.ndarray, head_up: np.ndarray, terms: ViewTerms,
                params: HighlightParams) -> np.ndarray:
    """The thesis's hard test (2.1): bool array, shape ``normals.shape[1:]``."""
    return band_signed_distance(normals, head_up, terms, params) > 0
