"""Where the band shows from the front, and an offset and limits that put it on visible hair.

The thesis places the band by hand, watching it (h, i, j). A fixed default offset (A.N = 0.45) lies under a
hat, a cap or a hood, or above short hair, and then no band shows at all. :func:`band_placement` renders the
front view once (small, no shading) and compares, pixel by pixel through the sphere:

* **the band's place**: sphere pixels inside the band at the setup's parameters (eq. 2.1 with the front
  view's terms, the renderer's own ``band_inside``);
* **visible hair**: pixels whose visible surface is a hair target and whose mask texel is not black.

``visible_fraction`` is the share of the band's place that is visible hair. When the band shows on less
visible hair than :data:`MIN_SHOWN` of what the best offset shows, it is *hidden*, and what covers its place
is named: a surface nearer the camera than the sphere's own
surface is an **occluder** (a hat's brim, a cap), one on or behind it means the band lies **off the hair**
(on the face, or on nothing). The **proposal** slides the band's centre f over A.N in steps of
:data:`STEP` and keeps the offset whose band shows the most visible hair (within 10 % of the best, the one
nearest the current offset); the limits keep their distances from the offset (i - h above, h - j below),
cut to the range of offsets whose band still shows at least half as much hair, so the band stays on
visible hair as the camera pitches. ``--auto-place`` applies the proposal as ordinary parameters.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .highlight import band_inside, view_terms_for

#: the band counts as hidden when it shows on less visible hair (front view, pixels) than this share of what
#: the best offset shows: the face between the bangs is never hair, so a share of the band's own place
#: would call a band on the bangs of a capped head hidden wherever it goes
MIN_SHOWN = 0.35
#: offsets tried by the proposal, in A.N
STEP = 0.025
#: the lowest offset tried (A.N): a kirikomi lies on the upper half of the head; below the sphere's equator
#: the band would sit by the eyes or the chin (a helmet's hanging locks were proposed at -0.65)
LOWEST_OFFSET = 0.0
#: the front view's size for the check, pixels
SIZE = 128


def pixel_cover(fb, setup, part_names: list[str]) -> dict:
    """What each pixel of a rendered view shows, for comparing the band's place with the hair.

    Args:
        fb: the view's :class:`~kirikomi_assets.render.buffers.FrameBuffers` (``render_view(...,
            keep_buffers=True).buffers``); every buffer is computed at its resolution.
        setup: the highlight setup it was rendered with.
        part_names: the names of the scene's parts in order (the character's parts that have triangles).
    Returns:
        ``hit`` (N,) bool, the ray meets the sphere; ``normal`` (3, N) float32, world orientation, the sphere's
        unit normal there; ``part`` (N,) int64, the visible part's index (-1: background); ``hair`` (N,) bool, a
        hair target is visible and its mask texel is not black; ``hair_part`` (N,) bool, a hair target is
        visible (whatever its mask); ``in_front`` (N,) bool, the visible surface lies
        nearer the camera than the sphere's; ``names``, the part index's names; ``terms``, the view's band terms.
    """
    from .render.buffers import intersect_sphere
    from .render.effects import sample_hair_textures

    rays = fb.get("rays")  # the render's own rays (cached)
    n = fb.width * fb.height
    # only rays inside the sphere's cone can meet it (a quarter of the frame at the usual framing)
    to_centre = -fb.eye / np.linalg.norm(fb.eye)
    cone = np.sqrt(max(0.0, 1.0 - (setup.sphere.radius / np.linalg.norm(fb.eye)) ** 2))
    sel = np.flatnonzero(rays @ to_centre.astype(np.float32) >= cone - 1e-4)
    hit = np.zeros(n, dtype=bool)
    normal = np.zeros((3, n), dtype=np.float32)
    cone_rays = rays[sel]
    hit[sel], cone_normal = intersect_sphere(fb.eye, cone_rays, setup.sphere.radius)
    normal[:, sel] = cone_normal
    part = np.full(n, -1, dtype=np.int64)
    px = fb.get("pixels")
    part[px["index"]] = px["part"]
    hits = fb.get("hits")
    # the sphere's near surface along each ray, head-relative: p = R N, t = (p - eye) . d
    t_sphere = np.full(n, np.inf)
    r, eye = setup.sphere.radius, fb.eye
    t_sphere[sel] = sum((cone_normal[k] * r - eye[k]) * cone_rays[:, k] for k in range(3))  # per axis: no (n, 3) sum
    in_front = (hits.face >= 0) & (hits.t < t_sphere - 1e-3 * setup.sphere.radius)
    hair_visible = np.zeros(n, dtype=bool)
    hair_idx, mask_value = sample_hair_textures(fb, fb.scene.masks, fill=1.0)
    hair_visible[hair_idx[mask_value > 0]] = True
    is_hair = np.zeros(n, dtype=bool)
    is_hair[px["index"]] = px["hair"]
    return {"hit": hit, "normal": normal, "part": part, "hair": hair_visible, "in_front": in_front,
            "hair_part": is_hair, "names": list(part_names),
            "terms": view_terms_for(setup, fb.camera), "params": setup.params}


def cover_text(cover: list[dict]) -> str:
    """The first three entries of a :func:`cover_of` list, as a message names them ("" for none)."""
    return ", ".join(f"'{c['part']}' ({c['kind']}, {c['share']:.0%})" for c in cover[:3])


def cover_of(view: dict, place: np.ndarray, total: int | None = None) -> list[dict]:
    """What covers the band's place where it does not show on visible hair, largest first:
    ``[{"part", "kind": "occluder" | "off the hair" | "black mask", "share"}]`` (share of ``total``, default the
    place's size): a part nearer the camera than the sphere's surface is an occluder, one on or behind it (or
    ``(nothing)``, the background) means the band lies off the hair, hair whose mask texel is black is masked."""
    covered = place & ~view["hair"]
    total = int(place.sum()) if total is None else total
    if not covered.any():
        return []
    idx = np.flatnonzero(covered)
    part = view["part"][idx]
    kind = np.where(view["hair_part"][idx], 2, np.where((part >= 0) & view["in_front"][idx], 0, 1))
    out = []
    for (p, k), count in zip(*np.unique(np.stack([part, kind], axis=1), axis=0, return_counts=True), strict=True):
        name = view["names"][p] if p >= 0 else "(nothing)"
        out.append({"part": name, "kind": ("occluder", "off the hair", "black mask")[k],
                    "share": round(float(count) / max(total, 1), 4)})
    return sorted(out, key=lambda c: -c["share"])


def _front_pixels(character, setup, size: int):
    """:func:`pixel_cover` of the front view, rendered with the band's effects only."""
    from .render.camera import named_camera
    from .render.renderer import RenderOptions, render_view
    from .render.scene import RenderScene

    params = dataclasses.replace(setup.params, effects=("highlight", "mask"))
    flat = dataclasses.replace(setup, params=params)
    scene = RenderScene(character, flat)
    camera = named_camera("front", flat.frame, flat.sphere)
    result = render_view(scene, flat, camera, RenderOptions(width=size, height=size), keep_buffers=True)
    return pixel_cover(result.buffers, flat, [p.name for p in character.parts if len(p.faces)])


def _band(view, setup, offset_f: float | None = None) -> np.ndarray:
    terms = view["terms"] if offset_f is None else dataclasses.replace(view["terms"], f=float(offset_f))
    return band_inside(view["normal"], setup.frame.up, terms, view["params"]) & view["hit"]


def _band_amounts(view, setup, offsets: np.ndarray) -> np.ndarray:
    """How many visible-hair pixels the band shows at each centre ``offsets`` (f, in A.N), all at once: the
    band test is ``|A.N - f| < e*g/2`` and only ``f`` changes, so A.N and the half width are computed once
    (the same float32 arithmetic as :func:`_band` for each offset in turn)."""
    from .highlight import band_offsets

    pick = np.flatnonzero(view["hit"] & view["hair"])
    if len(pick) == 0:
        return np.zeros(len(offsets), dtype=np.int64)
    at_zero = dataclasses.replace(view["terms"], f=0.0)
    dot, half_width = band_offsets(view["normal"][:, pick], setup.frame.up, at_zero, view["params"])
    f = np.asarray([np.float32(float(o)) for o in offsets], dtype=dot.dtype)[:, None]
    return (np.abs(dot[None, :] - f) < half_width[None, :]).sum(axis=1)


def band_placement(character, setup, size: int = SIZE) -> dict:
    """Check where the band shows from the front and propose an offset and limits when it hides.

    Args:
        character: the loaded character (world space, the setup's pose).
        setup: the highlight setup (its hair targets' masks are used).
    Returns:
        JSON-able: ``visible_fraction`` (of the band's place), ``band_pixels``, ``shown_pixels``,
        ``best_pixels`` (the most any offset shows), ``hidden`` (bool), ``hidden_by`` (what covers the band's
        hidden place: ``[{"part", "share", "kind": "occluder" | "off the hair"}]``, largest first; ``part`` is
        ``(nothing)`` where the band's place shows background), ``message`` and, when hidden, ``proposal``
        (``offset``, ``upper_limit``, ``lower_limit``, ``visible_fraction``, ``shown_pixels``).
    """
    view = _front_pixels(character, setup, size)
    params = setup.params
    band = _band(view, setup)
    shown = band & view["hair"]
    total = int(band.sum())
    fraction = float(shown.sum() / total) if total else 0.0
    tries = np.arange(LOWEST_OFFSET, 0.95 + 1e-9, STEP)
    amount = _band_amounts(view, setup, tries)
    # the offset set by hand counts too, also below the tried range (an artist's band by the chin is theirs)
    best_amount = max(int(amount.max()), int(shown.sum()))
    hidden = best_amount > 0 and shown.sum() < MIN_SHOWN * best_amount
    out: dict = {"view": "front", "offset": params.offset, "band_pixels": total, "shown_pixels": int(shown.sum()),
                 "best_pixels": best_amount, "visible_fraction": round(fraction, 4), "hidden": bool(hidden),
                 "hidden_by": [], "proposal": None, "applied": False}
    out["hidden_by"] = cover_of(view, band)
    what = cover_text(out["hidden_by"])
    if not hidden:
        out["message"] = (f"the band shows on visible hair from the front ({fraction:.0%} of its place)"
                          if best_amount else "no offset on the upper half of the head shows the band on visible hair "
                          f"from the front{f' (its place: {what})' if what else ''}")
        return out
    out["message"] = (f"the band at offset {params.offset:g} shows on only {fraction:.0%} of its place on visible hair "
                      f"from the front ({int(shown.sum())} pixels where another offset shows {best_amount}); hidden by "
                      f"{what or 'nothing it could land on'}")
    near_best = np.flatnonzero(amount >= 0.9 * best_amount)
    best = int(near_best[np.argmin(np.abs(tries[near_best] - params.offset))])
    f = float(np.round(tries[best], 3))
    # the contiguous run of offsets around the best that still show half as much hair
    good = amount >= 0.5 * amount[best]
    lo = hi = best
    while lo > 0 and good[lo - 1]:
        lo -= 1
    while hi < len(tries) - 1 and good[hi + 1]:
        hi += 1
    upper = float(np.round(min(f + (params.upper_limit - params.offset), tries[hi], 1.0), 3))
    lower = float(np.round(max(f - (params.offset - params.lower_limit), tries[lo], -1.0), 3))
    upper, lower = max(upper, f), min(lower, f)
    placed = _band(view, setup, f)
    visible = float((placed & view["hair"]).sum() / max(int(placed.sum()), 1))
    out["proposal"] = {"offset": f, "upper_limit": upper, "lower_limit": lower, "visible_fraction": round(visible, 4),
                       "shown_pixels": int(amount[best])}
    out["message"] += f"; offset {f:g} with limits [{lower:g}, {upper:g}] puts it on visible hair"
    return out


def placed_params(params, placement: dict):
    """``params`` with the proposal of :func:`band_placement` applied (unchanged when there is none)."""
    proposal = placement.get("proposal")
    if not placement.get("hidden") or not proposal:
        return params
    return dataclasses.replace(params, offset=proposal["offset"], upper_limit=proposal["upper_limit"],
                               lower_limit=proposal["lower_limit"])
