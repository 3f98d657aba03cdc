"""Built-in validation rules (entry-point group ``kirikomi_assets.rules``).

Each rule has an ``id``, a one-line ``description``, a default ``severity`` and ``thresholds`` a studio
can override in a config file::

    {"rules": {"edges-smooth": {"severity": "warning", "thresholds": {"max_roughness_px": 1.5}}}}

A rule reads the sweep's measurements (:class:`kirikomi_assets.validate.SweepContext`) and returns
findings; where it cannot measure (no band to measure in a view) it says so as ``info``, so one broken
setting shows up as one failed rule. All checks are grounded in the thesis (``../shared/METHOD.md``).
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError
from .masks import MIN_LIT_SHARE
from .placement import MIN_SHOWN, cover_text
from .validation_api import Rule, SweepContext, worst


def _hair_prims(ctx: SweepContext) -> str:
    return ", ".join(h.usd_path or h.part for h in ctx.setup.hair)


def _what_hides(v, params, size: int) -> str:
    """Why a view shows no band, from the parameters and what covers its place (``ViewMeasure.covered_by``).

    Args:
        params: the setup's :class:`~kirikomi_assets.highlight.HighlightParams`.
        size: the check's image height in pixels (a band thinner than a pixel there draws no band pixel).
    """
    from .render.renderer import enabled_effects

    if not any(e.provides == "highlight" for e in enabled_effects(params.effects)):
        return (f"no effect draws the band (effects = [{', '.join(params.effects)}]): add 'highlight' (or "
                "'baked' with a bake)")
    if params.opacity <= 1e-6:
        return "opacity is 0: the band is drawn fully transparent"
    if v.band_place_pixels == 0:
        return ("the band has no extent at these parameters (width, cut and profile_length leave nothing of eq. "
                f"2.1 on the sphere), or it is thinner than a pixel of this {size}-pixel check")
    cover = v.covered_by
    hidden = v.covered_share  # all that covers the place, not only the four parts named
    if hidden < 0.5:  # most of its place is on visible hair: nothing hides it, it is too faint or thin to count
        return (f"{1 - hidden:.0%} of its place is on visible hair, but no pixel there is half covered by it at "
                f"{size} pixels: the band is thinner than about a pixel here (width e = {params.width:g}); widen "
                "it, or check at a larger --size")
    occluders = [c for c in cover if c["kind"] == "occluder"]
    occluded = sum(c["share"] for c in occluders)
    if occluders and occluded >= 0.5 * sum(c["share"] for c in cover):
        text = "its place is covered by " + ", ".join(f"'{c['part']}' ({c['share']:.0%})" for c in occluders[:3])
        if occluded >= 0.95:  # all of it: no offset shows a band there; a hood may mean so
            text += ("; where that headwear hides the band by design, a studio config accepts it: --config with "
                     '{"rules": {"band-visible-front-back": {"severity": "warning"}}}')
        return text
    masked = [c for c in cover if c["kind"] == "black mask"]
    if masked and sum(c["share"] for c in masked) >= 0.5 * sum(c["share"] for c in cover):
        return "its place on the hair is black in the mask (" + ", ".join(f"'{c['part']}'" for c in masked) + ")"
    off = [c for c in cover if c["kind"] == "off the hair"]
    if off:
        return "the band lies off the hair, on " + ", ".join(
            f"'{c['part']}' ({c['share']:.0%})" if c["part"] != "(nothing)" else f"nothing ({c['share']:.0%})"
            for c in off[:3])
    return "nothing covers its place, yet no band pixel is bright enough (opacity?)"


def _placement_advice(ctx) -> str:
    """What to do about a band that shows on little of its place from the front: the offset process's placement
    check proposes where another one shows it on much more hair, else say that none does (the advice to use
    --auto-place, given to a setup made with it, sent a trial's capped character round in a circle)."""
    from .placement import band_placement

    general = "kirikomi fit proposes an offset and limits that show it (--auto-place)"
    try:
        placement = band_placement(ctx.character, ctx.setup)
    except Exception:  # noqa: BLE001 - advice only: the finding stands without it
        return general
    proposal = placement["proposal"]
    if placement["hidden"] and proposal:
        return (f"offset {proposal['offset']:g} with limits [{proposal['lower_limit']:g}, "
                f"{proposal['upper_limit']:g}] shows it on more visible hair (kirikomi fit; --auto-place applies it)")
    return (f"no offset shows it on much more visible hair (here {placement['shown_pixels']} pixels of it in the "
            f"front check, at the best offset {placement['best_pixels']}): what covers its place covers the others "
            "too; if that is the design (a cap, a hood), the band shows where the hair does")


class BandVisibleFrontBack(Rule):
    id = "band-visible-front-back"
    description = ("the band is visible from the front and from the back (the thesis's longest views); when it is "
                   "not, the finding names what hides it: an occluding part, or the band lying off the hair")
    #: min_shown: the least share of the band's place that shows from the front before a warning (process's
    #: placement check warns below the same share, and proposes an offset)
    thresholds = {"min_band_fraction": 0.0005, "min_shown": MIN_SHOWN}

    def check(self, ctx, t):
        out = []
        for name in ("front", "back"):
            v = ctx.view(0.0 if name == "front" else 180.0, 0.0)
            height, width = ctx.size_of(v.name)
            fraction = v.band_pixels / (height * width)
            if fraction < t["min_band_fraction"]:
                why = _what_hides(v, ctx.setup.params, height)
                out.append(self.finding(f"no band visible from the {name} ({v.band_pixels} pixels): {why}",
                                        [v.name], _hair_prims(ctx), fraction, t["min_band_fraction"]))
            elif name == "front" and v.band_place_pixels and 1.0 - v.covered_share < t["min_shown"]:
                # a band that shows, but on a sliver of its place: what process warned about, passed in silence
                out.append(self.finding(
                    f"the band shows on only {1.0 - v.covered_share:.0%} of its place from the front (hidden by "
                    f"{cover_text(v.covered_by)}); {_placement_advice(ctx)}", [v.name], _hair_prims(ctx),
                    round(1.0 - v.covered_share, 4), t["min_shown"], severity="warning"))
        return out


class SideShorterThanFront(Rule):
    id = "side-shorter-than-front"
    description = "seen from the side the band is shorter than from the front (the thesis shows about half)"
    thresholds = {"max_ratio": 0.85}

    def check(self, ctx, t):
        front, side = ctx.view(0.0, 0.0), ctx.view(90.0, 0.0)
        if front.length <= 0:
            return [self.finding("no band from the front to compare the side with", ["front"], severity="info")]
        ratio = side.length / front.length
        if ratio > t["max_ratio"]:
            # width_mode changes the back half of the turn (eq. 2.9), not the side: the one knob is r
            return [self.finding(f"side band is {ratio:.2f} of the front's length; the thesis shortens it to "
                                 f"about half (lower profile_length r, now {ctx.setup.params.profile_length:g})",
                                 ["front", "side"], _hair_prims(ctx), ratio, t["max_ratio"])]
        return [self.finding(f"side/front band length ratio {ratio:.2f}", ["front", "side"], value=ratio,
                             threshold=t["max_ratio"], severity="info")]


class ArcsFlipWithPitch(Rule):
    id = "arcs-flip-with-pitch"
    description = "the band's arc curves opposite ways for face-up and face-down views (fit of its centre line)"
    #: ``min_shown``: the share of the band's place on the sphere that must show on visible hair for its arc to be
    #: judged: a few pixels of it at the silhouette or under the fringe give any curvature (on the shared VRM
    #: 8-35 pixels of 60-170 face-up: the rule failed or passed with the width)
    thresholds = {"min_curvature": 0.02, "min_shown": 0.25}

    def check(self, ctx, t):
        up, down = ctx.view(0.0, -30.0), ctx.view(0.0, 30.0)
        if up.curvature is None or down.curvature is None:
            missing = [v.name for v in (up, down) if v.curvature is None]
            return [self.finding(f"too little band to fit its centre line in {', '.join(missing)}", missing,
                                 severity="info")]
        hidden = [(v.name, v.band_pixels, v.band_place_pixels) for v in (up, down)
                  if v.band_pixels < t["min_shown"] * max(v.band_place_pixels, 1)]
        if hidden:
            return [self.finding("too little of the band shows to judge its arc in " + ", ".join(
                f"{name} ({shown} of its {place} pixels on visible hair)" for name, shown, place in hidden),
                [name for name, _, _ in hidden], severity="info")]
        ok = up.curvature > t["min_curvature"] and down.curvature < -t["min_curvature"]
        if not ok:
            return [self.finding(f"face-up arc curvature {up.curvature:+.3f} and face-down {down.curvature:+.3f} "
                                 "do not flip (cap up, cup down)", ["face_up", "face_down"], _hair_prims(ctx),
                                 min(up.curvature, -down.curvature), t["min_curvature"])]
        return []


class PositionWithinLimits(Rule):
    id = "position-within-limits"
    description = "over the pitch sweep the band's position on the head stays within its upper and lower limits"
    thresholds = {"tolerance": 0.08}

    def check(self, ctx, t):
        p = ctx.setup.params
        lo, hi = p.lower_limit - t["tolerance"], p.upper_limit + t["tolerance"]
        outside = [(v.name, v.position) for v in ctx.views
                   if v.yaw == 0.0 and v.position is not None and not lo <= v.position <= hi]
        return worst(self, outside, "band centre leaves [lower_limit, upper_limit] = "
                     f"[{p.lower_limit}, {p.upper_limit}] in {{n}} pitch views (A.N up to {{worst:.3f}})",
                     hi, _hair_prims(ctx))


class BandOnHairAndMask(Rule):
    id = "band-on-hair-and-mask"
    description = ("the band never lands off the hair (by its geometry, not its names: eyebrows and lashes are not "
                   "hair) or on black mask texels")
    thresholds = {"max_fraction": 0.002}

    def check(self, ctx, t):
        off, black = [], []
        parts: set[str] = set()
        for v in ctx.views:
            if v.band_pixels:
                if v.off_hair / v.band_pixels > t["max_fraction"]:
                    off.append((v.name, v.off_hair / v.band_pixels))
                    parts |= set(v.off_hair_parts)
                if v.on_black / v.band_pixels > t["max_fraction"]:
                    black.append((v.name, v.on_black / v.band_pixels))
        prim = _hair_prims(ctx)
        where = "; ".join(f"'{p}': {ctx.not_hair[p]}" if p in ctx.not_hair else f"'{p}'" for p in sorted(parts))
        return (worst(self, off, "the band lands off the hair in {n} views (up to {worst:.1%} of its pixels)"
                      + (f", on {where}".replace("{", "{{").replace("}", "}}") if where else ""),
                      t["max_fraction"], prim)
                + worst(self, black, "the band lands on black mask texels in {n} views (up to {worst:.1%} of its "
                        "pixels): is the mask effect off?", t["max_fraction"], prim))


class BandShowsOverHair(Rule):
    id = "band-contrast"
    description = ("the band differs from the hair under it enough to be seen: the composite over the hair's "
                   "colour (its base colour and texture under the mask) against the hair, sRGB, strongest channel")
    #: 8-bit sRGB steps; the automatic colour on near-white hair gives 3-4, on mid-blue hair ~45, black hair ~110
    thresholds = {"min_difference": 12.0}

    def check(self, ctx, t):
        from .band_color import hair_color, srgb8, srgb_difference
        from .render.renderer import enabled_effects

        params = ctx.setup.params
        if isinstance(params.color, str) or params.opacity <= 1e-6 or not ctx.setup.hair or not any(
                e.provides == "highlight" for e in enabled_effects(params.effects)):
            return []  # no band to see: band-visible-front-back says why
        hair, _ = hair_color(ctx.character, ctx.setup.hair)
        band = np.asarray(params.color, dtype=np.float64)
        over = hair + (band - hair) * float(params.opacity)  # the composite's lerp in linear light
        difference = 255.0 * srgb_difference(over, hair)
        if difference >= t["min_difference"]:
            return []
        return [self.finding(f"the band (sRGB {srgb8(band)} at opacity {params.opacity:g}) lays sRGB {srgb8(over)} "
                             f"over the hair's {srgb8(hair)}: {difference:.0f}/255 at most, too close to be seen; set "
                             "a colour that stands out from the hair (--set color=#RRGGBB)", prim=_hair_prims(ctx),
                             value=round(difference, 2), threshold=t["min_difference"])]


class EdgesSmooth(Rule):
    id = "edges-smooth"
    description = "the band's edges are smooth curves in screen space, not saw-toothed (the thesis's claim)"
    thresholds = {"max_roughness_px": 1.2}

    def check(self, ctx, t):
        rough = [(v.name, v.roughness) for v in ctx.views
                 if v.roughness is not None and v.roughness > t["max_roughness_px"]]
        return worst(self, rough, "band edges are saw-toothed in {n} views (roughness up to {worst:.2f} px): "
                     "a texture-painted band on bumpy hair?", t["max_roughness_px"], _hair_prims(ctx))


class SmoothAcrossViews(Rule):
    id = "smooth-across-views"
    description = "the band changes smoothly between neighbouring views of the sweep (no popping or flicker)"
    severity = "warning"
    thresholds = {"max_length_jump": 0.5, "max_position_jump": 0.3}

    def check(self, ctx, t):
        by_pitch: dict[float, list] = {}
        for v in ctx.views:
            by_pitch.setdefault(v.pitch, []).append(v)
        lengths, positions = [], []
        for row in by_pitch.values():
            row = sorted(row, key=lambda v: v.yaw)
            pairs = list(zip(row, row[1:], strict=False))
            if len(row) > 2 and row[-1].yaw - row[0].yaw >= 270:  # a full turn: the last and first are neighbours
                pairs.append((row[-1], row[0]))
            for a, b in pairs:
                if abs(a.length - b.length) > t["max_length_jump"]:
                    lengths.append((f"{a.name}->{b.name}", abs(a.length - b.length)))
                if a.position is not None and b.position is not None and \
                        abs(a.position - b.position) > t["max_position_jump"]:
                    positions.append((f"{a.name}->{b.name}", abs(a.position - b.position)))
        prim = _hair_prims(ctx)
        return (worst(self, lengths, "band length pops between {n} neighbouring views (by up to {worst:.2f} of the "
                      "sphere diameter)", t["max_length_jump"], prim)
                + worst(self, positions, "band position pops between {n} neighbouring views (by up to {worst:.2f} "
                        "in A.N)", t["max_position_jump"], prim))


def _nearest_hair(character, parts: list[str], center: np.ndarray, share: float = 0.05) -> float:
    """The distance from ``center`` within which ``share`` of the hair's surface lies (triangle centroids
    weighed by area: densely meshed tails cannot hide a sparsely meshed cap on the head)."""
    from .geometry import triangle_areas

    tri = np.concatenate([part.rest[part.faces] for part in map(character.part, parts)])
    with np.errstate(invalid="ignore", over="ignore"):
        area = triangle_areas(tri)
        distance = np.linalg.norm(tri.mean(axis=1) - center, axis=1)
    ok = np.isfinite(area) & np.isfinite(distance)
    if not ok.any() or not area[ok].sum() > 0:
        return 0.0
    order = np.argsort(distance[ok])
    cumulative = np.cumsum(area[ok][order])
    return float(distance[ok][order][np.searchsorted(cumulative, share * cumulative[-1])])


def _skeleton_head_joint(character):
    """The head joint's rest position when it is a joint of the skeleton (not a mesh node named Head), or None."""
    hint = character.head_hint
    if hint.joint_position is None:
        return None
    names = {j.name for j in character.joints}
    if hint.joint_name in names or hint.joint_name.rsplit("/", 1)[-1] in names:
        return np.asarray(hint.joint_position, dtype=np.float64)
    return None


def sphere_problems(character, setup, t: dict | None = None) -> list[tuple[str, float | None, float | None]]:
    """What is wrong with a setup's sphere against the character's hair and head joint (or neck), as (message,
    value, threshold) triples: ``setup-sane``'s geometric checks (thresholds ``t``, default the rule's), which
    ``kirikomi process`` and ``fit`` also warn with (a few ms: no rendering)."""
    t = {**SetupSane.thresholds, **(t or {})}
    s = setup
    out: list[tuple[str, float | None, float | None]] = []
    pts = np.concatenate([character.part(h.part).used_vertices for h in s.hair])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if np.any(s.sphere.center < lo) or np.any(s.sphere.center > hi):
        out.append((f"sphere centre {np.round(s.sphere.center, 4).tolist()} lies outside the hair's bounds "
                    f"{np.round(lo, 4).tolist()}..{np.round(hi, 4).tolist()}", None, None))
    half = 0.5 * float(max(hi[i] - lo[i] for i in range(3) if abs(s.frame.up[i]) < 0.9))
    ratio = s.sphere.radius / half if half > 0 else float("inf")
    if ratio > t["max_radius_ratio"]:
        out.append((f"sphere radius is {ratio:.2f} x the hair's horizontal half-size", ratio, t["max_radius_ratio"]))
    # too small or off the head: the scalp hair lies on a sphere fitted to head and hair (the nearest 5 % of
    # its surface at 0.9-1.0 radii on every fixture and the shared characters); twin tails or a ponytail beside
    # the head, which the hair's bounds include, cannot make a correct sphere look small
    gap = _nearest_hair(character, [h.part for h in s.hair], s.sphere.center) / s.sphere.radius
    if gap > t["max_hair_gap"]:
        out.append((f"the nearest 5 % of the hair's surface lie {gap:.2f} radii from the sphere's centre: a sphere "
                    "far smaller than the head, or off it (fitted to the eyes?), shows the band nowhere near the "
                    "hair's surface", gap, t["max_hair_gap"]))
    # the hair's side-to-side half-width where the head is (within one radius of the centre's height):
    # hanging hair and buns cannot hide a sphere fitted to a hat
    near = pts[np.abs((pts - s.sphere.center) @ s.frame.up) <= s.sphere.radius]
    if len(near) >= 4:
        lateral = 0.5 * float(np.ptp(near @ s.frame.side))
        lateral_ratio = s.sphere.radius / lateral if lateral > 0 else float("inf")
        if lateral_ratio > t["max_lateral_ratio"]:
            out.append((f"sphere radius {s.sphere.radius:.4g} is {lateral_ratio:.2f} x the hair's half-width at the "
                        "head: a sphere far larger than the hair (fitted to headwear?) puts the band above or "
                        "around it", lateral_ratio, t["max_lateral_ratio"]))
    joint = _skeleton_head_joint(character)
    what = f"the head joint '{character.head_hint.joint_name}'"
    if joint is None and character.head_hint.joint_position is None:  # no joint: the body's neck, if any
        from .fit import head_base

        joint, base = head_base(character, [character.part(h.part) for h in s.hair], s.frame)
        what = f"{base} (where the body narrows below the head)"
    if joint is not None:
        rel = (joint - s.sphere.center) / s.sphere.radius
        distance, above = float(np.linalg.norm(rel)), float(rel @ s.frame.up)
        if distance > t["max_joint_distance"] or above > t["max_joint_above"]:
            out.append((f"{what} lies {distance:.2f} radii from the sphere's centre ({above:+.2f} along A); the "
                        "head sits on it, about one radius below a sphere on the head", distance,
                        t["max_joint_distance"]))
    return out


class SetupSane(Rule):
    id = "setup-sane"
    description = ("the setup itself is sane: sphere inside the head and hair, on the head joint or the neck (the "
                   "skull base lies below its centre), not far wider than the hair at the head, a head frame the "
                   "geometry agrees with (the body below the head, the face at the front), masks present and not "
                   "empty, schema attributes present and in range")
    retired_thresholds = {"min_radius_ratio": "the radius against the whole hair's bounds, which twin tails "
                                              "widen; replaced by max_hair_gap"}
    thresholds = {"max_hair_gap": 1.5, "max_radius_ratio": 2.5, "min_mask_fraction": MIN_LIT_SHARE,
                  "max_lateral_ratio": 1.4, "max_joint_distance": 1.6, "max_joint_above": 0.25}

    def check(self, ctx, t):
        prim = ctx.raw_attributes.get("_prim", "")
        out = [self.finding(message, prim=prim, value=value, threshold=threshold)
               for message, value, threshold in sphere_problems(ctx.character, ctx.setup, t)]
        s = ctx.setup
        from .fit import NameDetector, frame_against_geometry, head_skin

        # the head's own skin as the fit read it (the name detector's head meshes where a layer stores none)
        candidates = NameDetector().classify(ctx.character)
        own_skin = head_skin(s.head_parts, candidates)
        _, why = frame_against_geometry(ctx.character, s.frame, s.sphere, {h.part for h in s.hair}, own_skin,
                                        candidates=candidates)
        if why:
            out.append(self.finding(f"the head frame (up {np.round(s.frame.up, 3).tolist()}, front "
                                    f"{np.round(s.frame.forward, 3).tolist()}) contradicts the geometry: {why}; every "
                                    "view is then seen from the wrong side and the band evaluated in the wrong frame "
                                    "(kirikomi process takes the frame from the geometry in such a case)", prim=prim))
        for h in s.hair:
            fraction = float(np.mean(h.mask > 0))
            if fraction < t["min_mask_fraction"]:
                lit = int(np.count_nonzero(h.mask > 0))
                what = ("is empty (no texel lets the band show)" if lit == 0 else
                        f"lets the band show on {lit} texels, {fraction:.3%} of it (at least "
                        f"{t['min_mask_fraction']:.1%}): the hair's UVs use a sliver of the texture, so the mask is "
                        "that coarse on the hair; give the hair UVs that fill more of it, or --unwrap always")
                out.append(self.finding(f"mask '{h.mask_file}' of {h.usd_path or h.part} {what}", prim=h.usd_path,
                                        value=fraction, threshold=t["min_mask_fraction"]))
        if ctx.is_layer:
            from .parameters import PARAMETERS, HighlightParams

            raw = ctx.raw_attributes
            geometry = ["sphere:center", "sphere:radius", "head:up", "head:forward", "world_up"]
            missing = [a for a in geometry + [p.name for p in PARAMETERS] if raw.get(a) is None]
            if missing:
                out.append(self.finding(f"missing kirikomi attributes: {', '.join(missing)}", prim=prim))
            values = {p.name: raw[p.name] for p in PARAMETERS if raw.get(p.name) is not None}
            try:
                HighlightParams.from_dict(values)
            except ParameterError as exc:
                out.append(self.finding(f"stored value out of range: {exc}", prim=prim))
        return out
