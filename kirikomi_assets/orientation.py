"""Which way the character stands and faces, from its geometry, where the file's convention is wrong.

A loader takes the head frame from the format's convention: glTF's front is +Z and its up +Y, VRM 0.x faces
-Z, USD says its up axis. Exporters break these: VRM 0.x content re-saved as plain glTF faces -Z, a Z-up
scene written without its root rotation stands on its back. Every thesis view is then seen from behind or
from above, and the band is evaluated in the wrong frame. Two facts of any character correct that:

- the rest of the character (its body) hangs *below* the head, so the direction from the head to the
  centroid of everything else is "down" (:func:`body_down`; no verdict for a head-only asset);
- the face is the side of the head where skin, not hair, is outermost (:func:`face_direction`): hair
  covers the crown, the back and the sides, and the face is left open.

Both are coarse on purpose: they only choose among the world axes (conventions are axis-aligned) and only
overrule the convention when the geometry disagrees clearly (:func:`checked_frame`). ``fit`` uses it on every
asset; the validator's ``setup-sane`` rule uses it to flag a stored frame that the geometry contradicts.
"""

from __future__ import annotations

import numpy as np

from .setup import HeadFrame

#: the six world axes, rows, shape (6, 3): a convention's up and front are one of them
AXES = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
#: the body counts when its centroid lies this many head radii from the head's centre
BODY_DISTANCE = 2.0
#: up is overruled when the body lies more than this angle away from straight below (degrees)
MAX_BODY_ANGLE = 60.0
#: facing is overruled when the open skin's mean direction (length 0: skin all round or none; a face on one
#: side: 0.15-0.9 by how much of the head's lower half the hair leaves open) weighs at least this much on another
#: horizontal axis, and this much more than on the convention's front, seen in at least MIN_FACE_BINS bins
MIN_FACE_SIGNAL = 0.15
MIN_FACE_BINS = 6
#: a body lying this far (degrees) from straight below the head, towards the side the face test picks, is
#: bowing that way: the front is not turned towards it
MIN_LEAN = 12.0
#: ... unless the face shows that clearly (a face on one side: ~0.7; a bowing head's nape: 0.43-0.45)
CLEAR_FACE = 0.55
#: direction bins of the face test: azimuth x elevation; elevations between these (degrees from the centre)
_AZIMUTHS, _ELEVATIONS = 24, 6
_ELEVATION_RANGE = (-50.0, 30.0)


def body_down(center: np.ndarray, radius: float, others: np.ndarray,
              weights: np.ndarray | None = None) -> np.ndarray | None:
    """Unit direction from the head's centre to the centroid of ``others`` (shape (N, 3), world space: the
    surface that is neither hair nor within two radii of the head, e.g. triangle centroids with their areas as
    ``weights`` (N,), so a densely meshed accessory does not outweigh the body), or None without a body."""
    if len(others) < 8:
        return None
    w = np.ones(len(others)) if weights is None else np.asarray(weights, dtype=np.float64)
    if not w.sum() > 0:
        return None
    d = (others * w[:, None]).sum(axis=0) / w.sum() - center
    length = float(np.linalg.norm(d))
    if not length > BODY_DISTANCE * radius:
        return None
    return d / length


def face_direction(center: np.ndarray, radius: float, hair: np.ndarray, skin: np.ndarray,
                   up: np.ndarray) -> tuple[np.ndarray, int]:
    """Where the head shows skin rather than hair, as a horizontal vector (perpendicular to ``up``).

    Args:
        center, radius: the head (a fitted sphere, or any rough one).
        hair: hair points, shape (N, 3), world space; skin: the points of every other part, shape (M, 3).
        up: unit head-up.
    Returns:
        (direction, count): ``direction`` shape (3,) is the mean horizontal direction of the bins (24 azimuths x
        6 elevations around the head's middle) whose outermost point is skin, not hair; its length is the
        signal: ~0.7 for a face on one side, near 0 for skin all round (a hood) or none. ``count``: how many
        bins showed skin.
    """
    side = np.cross(up, AXES[np.argmin(np.abs(AXES @ up))])
    side /= np.linalg.norm(side)
    front = np.cross(side, up)

    def outermost(points: np.ndarray) -> np.ndarray:
        rel = (points - center) / radius
        r = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        keep = (r > 0.3) & (r < 1.8)  # the head's shell, not the neck and shoulders far below
        rel, r = rel[keep], r[keep]
        elev = np.degrees(np.arcsin(np.clip(rel @ up / r, -1, 1)))
        azim = np.arctan2(rel @ side, rel @ front)
        lo, hi = _ELEVATION_RANGE
        ok = (elev >= lo) & (elev < hi)
        e = ((elev[ok] - lo) / (hi - lo) * _ELEVATIONS).astype(int)
        a = ((azim[ok] + np.pi) / (2 * np.pi) * _AZIMUTHS).astype(int) % _AZIMUTHS
        out = np.full(_AZIMUTHS * _ELEVATIONS, -np.inf)
        np.maximum.at(out, e * _AZIMUTHS + a, r[ok])
        return out

    hair_outer, skin_outer = outermost(hair), outermost(skin)
    open_skin = np.isfinite(skin_outer) & (skin_outer >= hair_outer)
    count = int(open_skin.sum())
    if count == 0:
        return np.zeros(3), 0
    azimuth = (np.arange(_AZIMUTHS * _ELEVATIONS) % _AZIMUTHS + 0.5) / _AZIMUTHS * 2 * np.pi - np.pi
    directions = np.cos(azimuth)[:, None] * front + np.sin(azimuth)[:, None] * side
    return directions[open_skin].mean(axis=0), count


def checked_frame(frame: HeadFrame, center: np.ndarray, radius: float, hair: np.ndarray, skin: np.ndarray,
                  others: np.ndarray, weights: np.ndarray | None = None,
                  report: dict | None = None) -> tuple[HeadFrame, str]:
    """``frame`` (the convention's) with up and front replaced where the geometry clearly contradicts them.

    Args:
        center, radius: the head; hair, skin: see :func:`face_direction`; others, weights: see :func:`body_down`.
    Returns:
        (frame, why): ``why`` is "" when the frame stands, else one sentence of what changed and why.
        ``report`` (a dict, when given) gets ``face_turn``: the degrees between the open face's direction and
        the frame's front when the face shows clearly (a head turned in its rest pose: the frame keeps to
        world axes), else nothing.

    The body is weighed by surface area, so an accessory counts its size, not its vertex count; one as large
    as the body beside it (wide wings at head height) can still turn up: ``--frame convention`` keeps the
    file's frame. (The face cannot vouch for up: the open skin of the neck makes a wrong up look as clear.)
    """
    up, forward, notes = frame.up, frame.forward, []
    down = body_down(center, radius, others, weights)
    if down is not None and float(-down @ up) < np.cos(np.radians(MAX_BODY_ANGLE)):
        new_up = AXES[np.argmax(AXES @ -down)]
        notes.append(f"up {_axis_name(up)} -> {_axis_name(new_up)}: the body lies along "
                     f"{_axis_name(AXES[np.argmax(AXES @ down)])} from the head, not below it")
        up = new_up
    face, count = face_direction(center, radius, hair, skin, up)
    horizontal = AXES[np.abs(AXES @ up) < 0.5]
    weights = horizontal @ face
    best = horizontal[np.argmax(weights)]
    front = forward - (forward @ up) * up
    if np.linalg.norm(front) <= 0.5:  # the old front became the new up: take the face's side, or any
        forward = best
        notes.append(f"front -> {_axis_name(best)}: " + ("the face (the head's skin not covered by hair) looks "
                                                        "that way" if count else "the old front is the new up"))
    else:
        front_weight = float(face @ front / np.linalg.norm(front))
        best_weight = float(weights.max())
        # a body bowing forward lies behind the head: its nape and the back of its skull then tip up into the
        # band of elevations the face test looks at, and read as open skin at the back; the face is not taken
        # to look the way the body lies unless it shows clearly (a head turned round and leaning back)
        lean = np.zeros(3) if down is None else down - (down @ up) * up
        towards_body = float(np.linalg.norm(lean)) > np.sin(np.radians(MIN_LEAN)) and float(
            best @ lean / np.linalg.norm(lean)) > 0.5 and best_weight < CLEAR_FACE
        # ... nor turned while the old front still shows face itself: skin bared at one side (a head rolled 30
        # degrees lifts its hair off one temple: +X 0.63, the face's own +Z 0.41) is not a face looking that way;
        # a front that shows none (a character modelled facing +X: 0.0) or the back of the head is turned
        if (count >= MIN_FACE_BINS and best_weight >= MIN_FACE_SIGNAL and best_weight - front_weight >= MIN_FACE_SIGNAL
                and float(best @ front) < 0.9 and not towards_body and front_weight < MIN_FACE_SIGNAL):
            notes.append(f"front {_axis_name(forward)} -> {_axis_name(best)}: the face (the head's skin not covered "
                         f"by hair) looks along {_axis_name(best)}")
            forward = best
    if report is not None and count >= MIN_FACE_BINS and float(np.linalg.norm(face)) >= MIN_FACE_SIGNAL:
        cosine = float(face @ forward) / (float(np.linalg.norm(face)) * float(np.linalg.norm(forward)))
        report["face_turn"] = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
    if not notes:
        return frame, ""
    return HeadFrame(up=up, forward=forward), "; ".join(notes)


def _axis_name(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    if abs(float(v[k])) > 0.999:
        return ("+" if v[k] > 0 else "-") + "XYZ"[k]
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"
