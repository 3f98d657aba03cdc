"""Finding the head and the hair, and fitting the highlight sphere to the head.

Detection is pluggable (entry-point group ``kirikomi_assets.detectors``): a detector looks at a
character and returns one :class:`Candidate` per mesh with a role and a reason. The built-in
``names`` detector matches mesh and material names by whole words, so ``HairBack`` and ``kami`` are
hair while ``Eyebrow_hair`` and ``HairHat`` are not.

Names propose, geometry checks (:func:`detect_and_fit`; thresholds in "Geometry" below, all in radii of
the sphere or shares of the hair's area, so they hold at any scale): head-named parts that lie over the
hair are headwear, left out of the fit and reported as occluders (:func:`find_headwear`); pieces of
hair-named meshes that are eyebrows or lashes by their size and place are split off
(:func:`facial_pieces`, which the validator also uses); where hair was split out of a shared mesh by skin
weights, strands that grow from the scalp and lie over the skin join it (:func:`scalp_strands`).

Fit (the thesis lets the user place the sphere by hand; we fit it, and ``--set`` can override):
the head's vertices are taken in the head frame (G, A, B); strays farther than
``STRAY_FACTOR`` x the median distance from the median point are dropped; the radius is the larger
horizontal half-extent (along B and G), which a neck or long hair below the head cannot change; the
centre is horizontally mid-box and one radius below the top of the head along A.

Frame: the format's convention (glTF +Z front, VRM 0.x -Z, USD's up axis) unless the geometry clearly says
otherwise (:mod:`.orientation`: the body below the head, the face where no hair covers the head).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import plugins
from .character import Character, MeshPart
from .errors import DetectionError, NoHairError, ParameterError
from .geometry import distinct_indices, median, sample_nearest, triangle_areas
from .naming import (
    FACE_WORDS,
    HAIR_WORDS,
    HEAD_OR_HAIR_WORDS,
    HEAD_WORDS,
    ORNAMENT_WORDS,
    SKIN_WORDS,
    name_words,
    not_hair_words,
)
from .setup import HeadFrame, Sphere

STRAY_FACTOR = 3.0
#: the crown lies within this many radii of the head's vertical axis; a top higher than the crown by more than
#: PROTRUSION radii off the axis is a horn or an ear, not the head's top
AXIS_REACH = 0.4
PROTRUSION = 0.1
#: protrusions (see :func:`protrusions`): directions round the head's axis, how far from the
#: side axis (degrees) a direction counts as sideways, how much farther than the usual reach such a direction
#: must reach to hold an ear or horn, and how far out the skull ends there (both in units of the usual reach)
SECTORS = 24
SIDEWAYS = 50.0
LATERAL = 1.3
SKULL_REACH = 1.08
#: an ear or side horn spans at most this fraction of the head's height
EAR_SPAN = 0.5
#: scalp hair (rigged to the head) reaching this many times farther than most of it round the skull's axis sticks
#: out (tails, a ponytail); a thick head of hair over a face-shell's skull reaches up to 1.4x at the back
HAIR_LATERAL = 1.5
#: hair grows from the scalp: a hair-named part with no vertex within this many head radii of the sphere's
#: centre is something else (a skirt's fringe, a spare wig on a stand)
HAIR_REACH = 3.0
#: ... and a hair-named part spanning more head radii than this from side to side (arms out: 10-14; the widest
#: twin tails: 4-5) and holding this share of the character's surface is the whole character
HAIR_SPAN = 8.0
#: meshes named face stand for the skull when at least this wide against the hair's own sphere (a face shell:
#: 0.85 on the shared VRM; eyes and mouth alone: ~0.45)
FACE_AS_SKULL = 0.6
#: a part lying over the hair (headwear by find_headwear) that stands taller than this many hair widths is the
#: body with raised arms or a weapon held overhead, whose skin still outlines the head (hats: 1 at most)
BODY_HEIGHT = 2.0
HAIR_SHARE = 0.8
#: the neck, where no joint marks the head's base: the narrowest of NECK_SLICES horizontal cuts of the body
#: that has a cut at least NECK_RATIO times as wide above it (the head) and below it (the shoulders)
NECK_SLICES = 150
NECK_RATIO = 1.5
#: cuts at most this much wider than the narrowest are the neck too: of a straight (cylinder) neck, whose cuts
#: are all as narrow, the top one is where the head sits (not whichever rounding makes the narrowest)
NECK_TIE = 0.05
NECK_TRIANGLES = 200_000
NECK_REACH = 3.0


@dataclass
class Candidate:
    """One mesh as a detector saw it."""

    part: str
    role: str  # "head", "hair", "face" or "other"
    taken: bool
    reason: str


class NameDetector:
    """Roles from whole words in the mesh name (a glTF node's and its mesh's) and its material's name."""

    name = "names"

    def classify(self, character: Character) -> list[Candidate]:
        out, words_of = [], []
        for part in character.parts:
            material = character.material_name(part)
            names = [set(name_words(part.name)), set(name_words(part.mesh_name)), set(name_words(material))]
            words = set().union(*names)
            words_of.append(words)
            if part.split_reason:
                out.append(Candidate(part.name, "hair", True, part.split_reason))
                continue
            label = (f"mesh '{part.name}'" + (f" (glTF mesh '{part.mesh_name}')" if part.mesh_name else "")
                     + (f" / material '{material}'" if material else ""))
            hair = words & HAIR_WORDS
            blocked = not_hair_words(*names)
            if hair and blocked:
                out.append(Candidate(part.name, "other", False,
                                     f"{label}: has hair word '{sorted(hair)[0]}' but also '{sorted(blocked)[0]}' "
                                     "(facial hair, a head covering, something worn in the hair or clothing), "
                                     "not hair"))
            elif hair:
                out.append(Candidate(part.name, "hair", True, f"{label}: whole word '{sorted(hair)[0]}'"))
            elif words & (HEAD_WORDS | FACE_WORDS) and words & ORNAMENT_WORDS:
                out.append(Candidate(part.name, "other", False, f"{label}: worn on the head or face "
                                     f"('{sorted(words & ORNAMENT_WORDS)[0]}'), not the head"))
            elif words & (HEAD_WORDS | HEAD_OR_HAIR_WORDS):
                out.append(Candidate(part.name, "head", True,
                                     f"{label}: whole word '{sorted(words & (HEAD_WORDS | HEAD_OR_HAIR_WORDS))[0]}'"))
            elif words & FACE_WORDS:
                out.append(Candidate(part.name, "face", True, f"{label}: whole word '{sorted(words & FACE_WORDS)[0]}'"))
            else:
                out.append(Candidate(part.name, "other", False, f"{label}: no head or hair word"))
        if not any(c.role == "hair" and c.taken for c in out):  # 머리 is the hair where nothing else is
            for c, words in zip(out, words_of, strict=True):
                if c.role == "head" and words & HEAD_OR_HAIR_WORDS and not words & (HEAD_WORDS | SKIN_WORDS):
                    c.role = "hair"
                    c.reason += " (head or hair: hair, since no other mesh is named hair)"
        return out


def hair_joints(character: Character) -> dict[int, str]:
    """Joints that move hair: joint index -> why (its name, or its VRM spring-bone group's name)."""
    out: dict[int, str] = {}
    for k, j in enumerate(character.joints):
        words = set(name_words(j.name))
        group_words = set(name_words(j.spring_group))
        if words & HAIR_WORDS and not not_hair_words(words):
            out[k] = f"joint '{j.name}'"
        elif group_words & HAIR_WORDS and not not_hair_words(group_words):
            out[k] = f"spring-bone group '{j.spring_group}'"
    # children of hair joints are hair too (bone chains: HairBall_L -> HairBall_L_End)
    changed = True
    while changed:
        changed = False
        for k, j in enumerate(character.joints):
            if k not in out and j.parent in out:
                out[k] = out[j.parent]
                changed = True
    return out


def split_hair_by_skin_weights(character: Character, threshold: float = 0.5) -> list[Candidate]:
    """Split triangles weighted to hair joints out of shared meshes (hair inside the face material).

    A vertex is hair when its weights on hair joints sum to at least ``threshold``.

    1. *core*: triangles whose three vertices are hair;
    2. *edges*: triangles with one or two hair vertices (a bang's tip moves with its hair joint while its
       root follows the head) join when their texture colour matches the core's, so the skin at a
       bang's root stays out;
    3. *scalp*: triangles that follow the head joint and have the core's texture colour (low-poly rigs
       skin the scalp to the head; clothes of the hair's colour follow other joints).

    With no core anywhere the edge triangles are the core. The triangles become a new part
    ``<mesh>_hair`` (same material and vertex data); the rest stays in the original part.
    """
    joints = hair_joints(character)
    if not joints:
        return []
    is_hair_joint = np.zeros(len(character.joints) + 1, dtype=bool)
    is_hair_joint[list(joints)] = True
    per_part = {}
    for k, part in enumerate(character.parts):
        if part.skin_joints is None or part.skin_weights is None:
            continue
        w = (part.skin_weights * is_hair_joint[part.skin_joints]).sum(axis=1)
        hair_vertex = (w >= threshold)[part.faces]
        per_part[k] = (hair_vertex.all(axis=1), hair_vertex.any(axis=1) & ~hair_vertex.all(axis=1))
    if not per_part:
        return []
    if not any(core.any() for core, _ in per_part.values()):
        per_part = {k: (edge, np.zeros_like(edge)) for k, (_, edge) in per_part.items()}
    colours = {k: _triangle_colours(character, character.parts[k]) for k in per_part}
    seed_list = [colours[k][core] for k, (core, _) in per_part.items() if colours[k] is not None and core.any()]
    # the distinct rows; asked with their indices, np.unique skips the check whose first use imports numpy.ma
    seeds = np.unique(np.round(np.concatenate(seed_list), 3), axis=0, return_index=True)[0] if seed_list else None
    under_head = _joints_following_head(character)

    out, new_parts = [], []
    for k, part in enumerate(character.parts):
        if k not in per_part:
            new_parts.append(part)
            continue
        core, edge = per_part[k]
        matches = (_colour_matches(colours[k], seeds) if colours[k] is not None and seeds is not None
                   else np.ones(len(part.faces), dtype=bool))
        edge_in = edge & matches
        dominant_joint = part.skin_joints[np.arange(len(part.skin_joints)), part.skin_weights.argmax(axis=1)]
        scalp = np.zeros(len(part.faces), dtype=bool)
        if colours[k] is not None and seeds is not None and under_head is not None:
            scalp = under_head[dominant_joint[part.faces]].all(axis=1) & matches & ~core & ~edge
        tri = core | edge_in | scalp
        if not tri.any():
            new_parts.append(part)
            continue
        dominant = dominant_joint[part.faces[core | edge_in].ravel()]
        names = sorted({character.joints[j].name for j in dominant if j in joints})[:4]
        why = sorted({joints[j] for j in dominant if j in joints})[:2]
        reason = (f"{int((core | edge_in).sum())} triangles of mesh '{part.name}' skinned to hair joints "
                  f"({', '.join(names)}; hair by {', '.join(why)})")
        if scalp.any():
            reason += f", plus {int(scalp.sum())} following the head with the hair's texture colour (the scalp)"
        if tri.all():  # the whole mesh is hair: no split, just the reason
            part.split_reason = reason
            new_parts.append(part)
            out.append(Candidate(part.name, "hair", True, reason))
            continue
        hair = part.subset(tri, f"{part.name}_hair", f"{part.path}#hair")
        rest = part.subset(~tri, part.name, part.path)
        hair.split_reason = reason
        new_parts.extend([rest, hair])
        out.append(Candidate(hair.name, "hair", True, hair.split_reason))
    character.parts = new_parts
    return out


#: largest linear-RGB distance of a triangle's texel colour to a hair-core colour for it to join the hair
COLOUR_MATCH = 0.03


def _triangle_colours(character: Character, part: MeshPart) -> np.ndarray | None:
    """Base colour texel at each triangle's UV centroid, shape (F, 3) linear RGB, or None (no texture)."""
    material = character.materials[part.material] if 0 <= part.material < len(character.materials) else None
    if material is None or material.texture is None or part.uvs is None:
        return None
    return sample_nearest(material.texture, part.uvs[part.faces].mean(axis=1).T) * np.asarray(
        material.base_color, dtype=np.float32)


def _colour_matches(colours: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(F,) bool: colours (F, 3) within ``COLOUR_MATCH`` of any seed colour (S, 3)."""
    dist = np.full(len(colours), np.inf)
    for chunk in np.array_split(seeds, max(1, len(seeds) // 256)):
        dist = np.minimum(dist, np.linalg.norm(colours[:, None, :] - chunk[None, :, :], axis=2).min(axis=1))
    return dist <= COLOUR_MATCH


def _joints_following_head(character: Character) -> np.ndarray | None:
    """(J + 1,) bool: the head joint and the joints below it, except facial hair and accessories."""
    head = next((k for k, j in enumerate(character.joints) if j.name == character.head_hint.joint_name), None)
    if head is None:
        return None
    out = np.zeros(len(character.joints) + 1, dtype=bool)
    for k, j in enumerate(character.joints):
        up = k
        while up != -1 and up != head:
            up = character.joints[up].parent
        out[k] = up == head and not not_hair_words(set(name_words(j.name)))
    return out


@dataclass
class FitResult:
    """What ``fit`` chose and why.

    Attributes:
        head_parts: meshes whose vertices the sphere was fitted to (may be empty: hair-based fit).
        hair_parts: meshes the band may appear on.
        sphere: the fitted sphere (world space, source units).
        frame: the head frame.
        method: how the sphere was fitted (one line).
        candidates: every mesh with its role and reason.
        dropped_vertices: how many stray vertices the robust fit ignored.
        occluders: parts that cover the hair (headwear), each ``{"part", "reason"}``; head-named ones are
            left out of the fit.
        band_color: how the band colour was chosen (set by ``pipeline.build_setup``; see ``band_color``).
        placement: where the band shows in the front view and a proposed offset and limits when it hides
            (set by ``pipeline.build_setup``; see ``placement``).
        warnings: what the user should know of the fit that did not stop it (two characters in one file).
        frame_note: "" when the head frame is the file's convention; else what the geometry changed and why
            (:mod:`~kirikomi_assets.orientation`: a body that is not below the head, a face on the other side).
    """

    head_parts: list[str]
    hair_parts: list[str]
    sphere: Sphere
    frame: HeadFrame
    method: str
    candidates: list[Candidate] = field(default_factory=list)
    dropped_vertices: int = 0
    occluders: list[dict] = field(default_factory=list)
    band_color: dict = field(default_factory=dict)
    placement: dict = field(default_factory=dict)
    frame_note: str = ""
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        out = {
            "head_parts": self.head_parts,
            "hair_parts": self.hair_parts,
            "sphere": {"center": self.sphere.center.tolist(), "radius": self.sphere.radius},
            "head_frame": {"up": self.frame.up.tolist(), "forward": self.frame.forward.tolist()},
            "method": self.method,
            "dropped_vertices": self.dropped_vertices,
            "occluders": self.occluders,
            "candidates": [c.__dict__ for c in self.candidates],
        }
        if self.frame_note:
            out["frame_from_geometry"] = self.frame_note
        if self.warnings:
            out["warnings"] = list(self.warnings)
        if self.placement:
            out["placement"] = self.placement
        return out


def fit_sphere_to_head(points: np.ndarray, frame: HeadFrame) -> tuple[Sphere, int]:
    """Fit the highlight sphere to head vertices.

    Args:
        points: shape (N, 3), float64, world space: the head's vertices.
        frame: head frame (A up, B forward).
    Returns:
        (sphere, number of stray vertices ignored).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < 4:
        raise DetectionError(f"the head has {len(points)} usable vertices; at least 4 are needed to fit a sphere")
    centre = median(points, axis=0)
    dist = np.linalg.norm(points - centre, axis=1)
    keep = dist <= STRAY_FACTOR * max(float(median(dist)), 1e-300)
    kept = points[keep]
    basis = np.stack([frame.side, frame.up, frame.forward])  # rows: G, A, B
    q = (kept - centre) @ basis.T
    lo, hi = q.min(axis=0), q.max(axis=0)
    # ears (elf ears above all) modelled into the head mesh stick out sideways and would widen the sphere: they
    # are left out of the horizontal extents
    skull = ~protrusions(q)
    if skull.sum() >= 4 and not skull.all():
        lo[[0, 2]], hi[[0, 2]] = q[skull][:, [0, 2]].min(axis=0), q[skull][:, [0, 2]].max(axis=0)
    radius = 0.5 * max(hi[0] - lo[0], hi[2] - lo[2])
    if not radius > 0:
        raise DetectionError("the head vertices have no horizontal extent; cannot fit a sphere")
    mid = (lo + hi) / 2
    top = hi[1]
    # the crown is on the head's axis: horns or ears modelled into the head mesh rise off it, and would lift the
    # sphere (by 0.35 radii before this): the top near the axis is taken when it is clearly lower
    # ... but only a crown counts: on a face without the back of the head the axis runs behind the face, where
    # the only points may be the chin's or the neck's underside (which put the sphere on the chest): a crown lies in
    # the upper half of the head
    axial = (q[:, 0] - mid[0]) ** 2 + (q[:, 2] - mid[2]) ** 2 <= (AXIS_REACH * radius) ** 2
    if axial.sum() >= 3 and hi[1] - q[axial, 1].max() > PROTRUSION * radius and \
            q[axial, 1].max() >= mid[1]:
        top = float(q[axial, 1].max())
    local = np.array([mid[0], top - radius, mid[2]])
    center = centre + local @ basis
    center[np.abs(center) < 1e-12 * radius] = 0.0  # symmetric heads: print 0, not -4e-34
    return Sphere(center=center, radius=float(radius)), int((~keep).sum())


#: head geometry at most this deep (front to back, along B) for its width is a shell open at the back: a face
#: modelled without the back of the skull, which the hair covers (whole heads measured 0.84-1.1 deep for their
#: width, ears left out; face shells 0.45-0.6)
SHELL_DEPTH = 0.7
#: ... whose skull the hair's sphere stands for when its radius is within these multiples of the shell's half-width
#: (the trial's face shells: 1.15-1.3; twin tails beside the hair make it 2-3)
SHELL_WIDTH = (0.8, 1.6)


def shell_depth(points: np.ndarray, frame: HeadFrame) -> float | None:
    """How deep head ``points`` (N, 3) world space are for their width (along B over along G), when that makes
    them a shell open at the back (:data:`SHELL_DEPTH`); None for a whole head (or too few points to say)."""
    if len(points) < 4:
        return None
    q = np.asarray(points, dtype=np.float64) @ np.stack([frame.side, frame.forward]).T
    width, depth = float(np.ptp(q[:, 0])), float(np.ptp(q[:, 1]))
    return depth / width if width > 0 and depth < SHELL_DEPTH * width else None


def without_protrusions(points: np.ndarray, frame: HeadFrame) -> np.ndarray:
    """``points`` (N, 3) world space, less what sticks out sideways (:func:`protrusions`): the skull of a head
    mesh, which is what the refit with the scalp hair starts from."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) < 4:
        return points
    q = (points - median(points, axis=0)) @ np.stack([frame.side, frame.up, frame.forward]).T
    return points[~protrusions(q)]


def _sticking_out(horizontal: np.ndarray, ratio: float, sideways_only: bool) -> np.ndarray:
    """(N,) bool: the points in directions round an axis that reach ``ratio`` times farther than most.

    ``horizontal``: shape (N, 2), (side, forward) offsets from the axis. The greatest reach in each of
    :data:`SECTORS` directions is compared with the median of those reaches; a direction (only within
    :data:`SIDEWAYS` degrees of the side axis with ``sideways_only``) reaching ``ratio`` times that, and the
    directions beside it (a protrusion seldom keeps to one), hold a protrusion: its points beyond
    :data:`SKULL_REACH` times the median reach.
    """
    finite = np.all(np.isfinite(horizontal), axis=1)  # a NaN point has no direction: it sticks out nowhere
    horizontal = np.where(finite[:, None], horizontal, 0.0)
    reach = np.hypot(horizontal[:, 0], horizontal[:, 1])
    angle = np.arctan2(horizontal[:, 1], horizontal[:, 0])  # 0 along +side
    sector = np.minimum(((angle + np.pi) / (2 * np.pi) * SECTORS).astype(np.intp), SECTORS - 1)
    farthest = np.zeros(SECTORS)
    np.maximum.at(farthest, sector, reach)
    if (farthest > 0).sum() < SECTORS // 2:  # too few directions to tell a usual reach (a flat face shell)
        return np.zeros(len(horizontal), dtype=bool)
    usual = float(median(farthest[farthest > 0]))
    middle = -np.pi + (np.arange(SECTORS) + 0.5) * (2 * np.pi / SECTORS)
    allowed = np.abs(np.cos(middle)) >= np.cos(np.radians(SIDEWAYS)) if sideways_only else np.ones(SECTORS, bool)
    sticking_out = allowed & (farthest > ratio * usual)
    sticking_out = sticking_out | np.roll(sticking_out, 1) | np.roll(sticking_out, -1)
    return sticking_out[sector] & (reach > SKULL_REACH * usual)


def protrusions(q: np.ndarray) -> np.ndarray:
    """Which head vertices belong to something sticking out sideways (an elf ear, a side horn): shape (N,), bool.

    Round the head's vertical axis the head reaches about as far in every direction (:func:`_sticking_out`
    with :data:`LATERAL`, sideways directions only), except what on one side spans more than :data:`EAR_SPAN`
    of the head's height (a face wider than deep). Human ears, noses and the usual head shapes stay well
    within it.

    Args:
        q: shape (N, 3), float64: head vertices in the head frame (side, up, forward).
    """
    if len(q) < 4:
        return np.zeros(len(q), dtype=bool)
    # the axis: side to side, the vertices' median (heads are symmetric, so are their vertices; an ear on one
    # side would shift the bounds' middle towards it); front to back, the bounds' middle (a face shell's
    # vertices crowd its front)
    horizontal = q[:, [0, 2]] - np.array([median(q[:, 0]), 0.5 * (q[:, 2].min() + q[:, 2].max())])
    out = _sticking_out(horizontal, LATERAL, sideways_only=True)
    height = float(np.ptp(q[:, 1]))
    for side in (horizontal[:, 0] < 0, horizontal[:, 0] >= 0):
        # an ear is short: what reaches out over most of the head's height is the head's own width (a wide face)
        if out[side].any() and np.ptp(q[out & side, 1]) > EAR_SPAN * height:
            out[side] = False
    return out


def hair_protrusions(points: np.ndarray, skull: Sphere, frame: HeadFrame) -> np.ndarray:
    """Which scalp-hair vertices (N, 3) world space stick out from the head: shape (N,), bool. Hair rigged to
    the head joint follows it wherever it hangs: twin tails or a ponytail on that joint reach
    :data:`HAIR_LATERAL` times farther round the skull's axis than the hair does in most directions
    (:func:`_sticking_out`); a thick head of hair reaches about as far all round."""
    with np.errstate(invalid="ignore"):  # a non-finite point has no direction (_sticking_out leaves it out)
        rel = points - skull.center
        horizontal = np.stack([rel @ frame.side, rel @ frame.forward], axis=1)
    return _sticking_out(horizontal, HAIR_LATERAL, sideways_only=False)


#: scalp hair lies within this many skull radii of the skull's centre
SCALP_REACH = 1.3
#: hair with no scalp (standing off the skull all round: an afro) is fitted by its volume when that sphere's
#: centre lies within this share of its radius from the skull's
VOLUME_OFFSET = 0.5
#: ... its centre no more than this many skull radii below the skull's, and the hair's top at least this many
#: skull radii over the skull's centre (it covers the crown: twin tails beside a bald head do not)
VOLUME_BELOW = 0.25
VOLUME_OVER = 1.3
#: a welded piece of hair with more than this share of its area beyond SCALP_REACH, most of that above the skull's
#: top, stands up off the head: an ahoge, a topknot, a bun, ears made of hair (their roots on the crown: 10-20 % of
#: their area). Its root within the scalp's reach is not the scalp: an ahoge's lifted the sphere 0.23 radii and put
#: the band on the crown. A lock of hair with a spike welded to it keeps half its area on the scalp: it stays
UPRIGHT_SHARE = 0.75


def _upright_pieces(part: MeshPart, skull: Sphere, frame: HeadFrame, pieces: dict | None = None) -> np.ndarray | None:
    """(V,) bool: the vertices of ``part`` in welded pieces that stand up off the head (:data:`UPRIGHT_SHARE`),
    or None when there are none. Hair hanging down (long hair, tails) is not upright. ``pieces``: see
    :func:`headwear_pieces`."""
    if len(part.faces) == 0:
        return None
    tri = part.rest[part.faces]
    rel = tri.mean(axis=1) - skull.center
    area = triangle_areas(tri)
    outside = np.linalg.norm(rel, axis=1) > SCALP_REACH * skull.radius
    above = outside & (rel @ frame.up > skull.radius)
    if not above.any():
        return None
    labels = _pieces_of(part, pieces)
    count = int(labels.max()) + 1
    total = np.bincount(labels, weights=area, minlength=count)
    beyond = np.bincount(labels, weights=area * outside, minlength=count)
    high = np.bincount(labels, weights=area * above, minlength=count)
    upright = (beyond > UPRIGHT_SHARE * total) & (high > 0.5 * beyond)
    if not upright.any():
        return None
    out = np.zeros(len(part.rest), dtype=bool)
    out[part.faces[upright[labels]].reshape(-1)] = True
    return out


def scalp_points(character: Character, hair_parts: list[MeshPart], skull: Sphere, frame: HeadFrame,
                 pieces: dict | None = None) -> np.ndarray:
    """Hair vertices that lie on the skull (the scalp), shape (N, 3), world space, rest pose.

    The vertices not more than half a radius below the skull's centre that lie within 1.3 skull radii of it
    or, for skinned hair, whose dominant joint is the head joint or one below it that is not a hair joint
    (buns, tails and bangs on their own joints hang off the head; what hangs below the head, on whatever
    joint, is not scalp).
    """
    under_head = _joints_following_head(character)
    hair_joint = np.zeros(len(character.joints) + 1, dtype=bool)
    hair_joint[list(hair_joints(character))] = True
    out = []
    for part in hair_parts:
        used = distinct_indices(part.faces, len(part.rest))
        pts = part.rest[used]
        rel = pts - skull.center
        near = np.linalg.norm(rel, axis=1) <= SCALP_REACH * skull.radius
        upright = _upright_pieces(part, skull, frame, pieces)
        if upright is not None:  # their roots on the crown are not the scalp's surface
            near &= ~upright[used]
        if part.skin_joints is not None and under_head is not None:
            dom = part.skin_joints[used, part.skin_weights[used].argmax(axis=1)]
            near |= under_head[dom] & ~hair_joint[dom]
        out.append(pts[near & (rel @ frame.up >= -0.5 * skull.radius)])
    return np.concatenate(out) if out else np.zeros((0, 3))


def refine_with_hair(character: Character, skull: Sphere, head_points: np.ndarray, hair_parts: list[MeshPart],
                     frame: HeadFrame, pieces: dict | None = None) -> tuple[Sphere, str]:
    """Refit the sphere to the head together with the scalp hair it wears, so the band reaches the hair's
    silhouette (the thesis sizes the sphere like the head as drawn, hair included).

    The union of the head vertices and :func:`scalp_points` goes through :func:`fit_sphere_to_head`;
    the result is taken when it is at least the skull's size and at most 2.5 times it. ``pieces``: see
    :func:`headwear_pieces` (a fit refines up to three times over mostly the same hair parts).
    """
    scalp = scalp_points(character, hair_parts, skull, frame, pieces)
    if len(scalp) < 4:
        volume = _hair_volume(character, skull, hair_parts, frame)
        return volume if volume is not None else (skull, "no scalp hair to refine with")
    scalp = scalp[~hair_protrusions(scalp, skull, frame)]
    sphere, _ = fit_sphere_to_head(np.concatenate([head_points, scalp]), frame)
    ratio = sphere.radius / skull.radius
    if not 1.0 <= ratio <= 2.5:
        return skull, f"kept the head's sphere (with the scalp hair it would be x{ratio:.2f})"
    return sphere, f"grown to head + scalp hair ({len(scalp)} hair vertices; radius x{ratio:.2f} of the head's)"


def _hair_volume(character: Character, skull: Sphere, hair_parts: list[MeshPart],
                 frame: HeadFrame) -> tuple[Sphere, str] | None:
    """Hair that stands off the skull all round it (an afro, a big volume: no vertex near enough to be scalp)
    is the head as drawn: the sphere of the hair above the head's base (:func:`_fit_to_hair`, tails left out)
    when it holds the skull: centred within :data:`VOLUME_OFFSET` of its radius from the skull's centre and no
    more than :data:`VOLUME_BELOW` below it, the skull's top inside it, the hair reaching :data:`VOLUME_OVER`
    over the skull's centre, 1-2.5 times the skull's radius. None otherwise (a bald head's ponytail, twin tails)."""
    try:
        sphere, _, _ = _fit_to_hair(character, hair_parts, frame, without_tails=True)
    except (DetectionError, ParameterError):
        return None
    ratio = sphere.radius / skull.radius
    offset = float(np.linalg.norm(sphere.center - skull.center))
    below = float((skull.center - sphere.center) @ frame.up)  # > 0: the volume's centre lies below the skull's
    hair_top = float(((_points(hair_parts) - skull.center) @ frame.up).max())
    # it holds the skull's top, goes over the head (twin tails beside it reach no higher than the crown) and
    # is centred on it
    if not (1.0 <= ratio <= 2.5 and offset <= VOLUME_OFFSET * sphere.radius and below + skull.radius <= sphere.radius
            and below <= VOLUME_BELOW * skull.radius and hair_top >= skull.radius * VOLUME_OVER):
        return None
    return sphere, (f"no scalp hair on the skull: the hair stands off it all round, so fitted to the hair's volume "
                    f"(radius x{ratio:.2f} of the skull's fitted first)")


def _points(parts: list[MeshPart]) -> np.ndarray:
    return np.concatenate([p.used_vertices for p in parts]) if parts else np.zeros((0, 3))


# ---------------------------------------------------------------------------------------------------
# Geometry: what names cannot tell (headwear in the head mesh, eyebrows called hair, strands in the face)
# ---------------------------------------------------------------------------------------------------
#: headwear: a head-named part is left out of the fit when this fraction of it (by area) looks down on hair
#: (a segment from the part to the hair's centre crosses hair) ...
COVERS_HAIR = 0.5
#: ... or when it covers some hair (this fraction) and rises above the hair's top by ``RISE`` x the hair's
#: horizontal half-size, or reaches ``STICK_OUT`` x that half-size horizontally (a crown, a brim)
COVERS_SOME = 0.15
RISE = 0.15
STICK_OUT = 1.3
#: facial hair: a piece of a hair-named mesh (a connected surface) is not hair when it is small (at most
#: ``FACIAL_AREA`` of the hair's area), stays below ``FACIAL_TOP`` (height over the sphere's centre, in radii
#: of the sphere fitted to head and scalp hair), faces forward (its mean direction from the centre has
#: B-component ``FACIAL_FORWARD`` or more) and keeps to the face's surface (within ``FACIAL_INSIDE`` radii of
#: the centre): eyebrows, lashes, a moustache. Bangs reach the scalp (their tops above 0.8 on the demo, 0.9 on
#: the shared VRM; brows below 0.25 on both); side locks face sideways; a braid over the chest lies farther out.
FACIAL_AREA = 0.10
FACIAL_TOP = 0.4
FACIAL_FORWARD = 0.4
FACIAL_INSIDE = 1.15
#: scalp strands: a piece of a mesh that hair was split out of joins the hair when it is at most
#: ``STRAND_AREA`` of the hair's area, reaches the scalp (its top at ``STRAND_TOP`` radii or higher), is not
#: buried under the hair (at most ``STRAND_COVERED`` of it has hair farther out along the ray from the centre:
#: the scalp's own skin is all under it) and lies over another surface (at least ``STRAND_OVER`` of it has a
#: non-hair surface within ``STRAND_GAP`` radii beneath: skin has nothing beneath it, a strand has the skin)
STRAND_AREA = 0.5
STRAND_TOP = 0.5
STRAND_COVERED = 0.6
STRAND_OVER = 0.5
STRAND_GAP = 0.35
#: triangles sampled per part or piece for the ray tests
SAMPLES = 48


def face_components(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """Connected pieces of a triangle list: shape (F,), int64 labels 0..K-1 (triangles sharing a vertex connect).

    Args:
        faces: shape (F, 3), int, indices into ``vertex_count`` vertices.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    parent = np.arange(vertex_count)
    while True:
        root = parent[faces]
        low = root.min(axis=1)
        for k in range(3):  # hook every corner's root under the triangle's smallest root
            np.minimum.at(parent, root[:, k], low)
        while True:  # pointer jumping: every vertex points at its root
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped
        root = parent[faces]
        if np.all(root == root[:, :1]):
            break
    return np.unique(root[:, 0], return_inverse=True)[1].reshape(-1)


def welded_components(part: MeshPart, faces: np.ndarray | None = None) -> np.ndarray:
    """:func:`face_components` of ``faces`` (default: the part's) with vertices at the same rest position
    welded first (UV seams and hard edges split vertices, not surfaces). Shape (F,), int64."""
    faces = part.faces if faces is None else faces
    if len(faces) == 0:
        return np.zeros(0, dtype=np.int64)
    used = distinct_indices(faces, len(part.rest))
    pts = part.rest[used]
    scale = float(np.ptp(pts, axis=0).max()) or 1.0
    grid = np.round((pts - pts.min(axis=0)) / (scale * 1e-6)).astype(np.int64)  # each axis in 0..1e6
    key = (grid[:, 0] * 1_000_003 + grid[:, 1]) * 1_000_003 + grid[:, 2]  # one int64 per position: a 1-D unique
    weld = np.full(len(part.rest), -1, dtype=np.int64)
    weld[used] = np.unique(key, return_inverse=True)[1].reshape(-1)
    return face_components(weld[faces], int(weld.max()) + 1)


def segments_cross(starts: np.ndarray, ends: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Whether each segment crosses any triangle (Moller-Trumbore), ends excluded.

    Each segment is tested only against the triangles whose bounding boxes overlap its own, so a few dozen
    segments against a 60k-triangle hair take milliseconds, not seconds.

    Args:
        starts, ends: shape (R, 3), float64, world space.
        triangles: shape (T, 3, 3), float64, world space corners.
    Returns:
        shape (R,), bool.
    """
    starts = np.asarray(starts, dtype=np.float64)
    ends = np.asarray(ends, dtype=np.float64)
    hit = np.zeros(len(starts), dtype=bool)
    if len(starts) == 0 or len(triangles) == 0:
        return hit
    tri = np.asarray(triangles, dtype=np.float64)
    seg_lo, seg_hi = np.minimum(starts, ends), np.maximum(starts, ends)
    tri = tri[np.all(tri.max(axis=1) >= seg_lo.min(axis=0), axis=1) & np.all(tri.min(axis=1) <= seg_hi.max(axis=0),
                                                                              axis=1)]
    lo = [np.ascontiguousarray(c) for c in tri.min(axis=1).T]  # per-axis columns: 6 flat comparisons per
    hi = [np.ascontiguousarray(c) for c in tri.max(axis=1).T]  # segment beat an (T, 3) all() reduction 5x
    for r in range(len(starts)):
        overlap = (hi[0] >= seg_lo[r, 0]) & (lo[0] <= seg_hi[r, 0])
        for axis in (1, 2):
            overlap &= (hi[axis] >= seg_lo[r, axis]) & (lo[axis] <= seg_hi[r, axis])
        near = np.flatnonzero(overlap)
        if len(near) == 0:
            continue
        t3 = tri[near]
        d = ends[r] - starts[r]
        v0, e1, e2 = t3[:, 0], t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 0]
        p = np.cross(d, e2)
        det = np.einsum("tk,tk->t", p, e1)
        ok = np.abs(det) > 1e-18
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        sv = starts[r] - v0
        u = np.einsum("tk,tk->t", sv, p) * inv
        q = np.cross(sv, e1)
        v = (q @ d) * inv
        t = np.einsum("tk,tk->t", q, e2) * inv
        hit[r] = bool(np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-4) & (t < 1 - 1e-4)))
    return hit


def _samples(part: MeshPart, faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Up to :data:`SAMPLES` triangle centroids (K, 3) of ``faces`` (rest pose, world space), and the area
    each stands for (K,), spread evenly over the triangle list (deterministic)."""
    faces = part.faces if faces is None else faces
    tri = part.rest[faces]
    area = triangle_areas(tri)
    pick = distinct_indices(np.linspace(0, len(faces) - 1, min(SAMPLES, len(faces))).astype(np.int64))
    # each sample stands for the triangles between it and the next
    bounds = np.append(pick, len(faces))
    weight = np.array([area[a:b].sum() for a, b in zip(bounds[:-1], bounds[1:], strict=True)])
    return tri[pick].mean(axis=1), weight


#: the open face looking more than this many degrees (and less than 90: front or back is the frame check's call,
#: and a bowing head's nape reads as a face at the back) away from the head frame's front is warned about: a head
#: turned in its rest pose. Faces read 0-10 degrees off on 300 fixture and trial characters, bowing ones up to
#: 31, a side-swept fringe over one eye and cheek 32-38; a head turned 45 degrees 43
FACE_TURN = 40.0
#: parts touch (:func:`attached_parts`) within this share of the hair's width: a chibi's head floating over its
#: body (a tenth of the hair's width apart), shoes on legs; another character stands farther off
TOUCH_MARGIN = 0.5
#: more parts than this are all taken as attached (the pairwise test would cost more than it decides)
ATTACH_MAX_PARTS = 4000
#: a mesh named head this many radii or more from the sphere's centre is another character's
#: (:func:`other_heads`): a head is about 2 radii across, and characters side by side stand farther apart
OTHER_HEAD_APART = 3.0
#: ... and is at most this many radii across (a head is about 2; a head mesh holding its neck and shoulders
#: is more, and is this character's body)
OTHER_HEAD_SIZE = 3.5


def attached_parts(parts: list[MeshPart], lo: np.ndarray, hi: np.ndarray, margin: float) -> list[MeshPart]:
    """The parts whose bounds touch the box ``lo``..``hi`` (shape (3,), world space), or touch a part that does,
    and so on, to within ``margin`` (world units): one character's own body where a file holds several side by
    side, whose other bodies would pull "down" sideways and widen every cut through its neck. Parts are taken
    by their bounds (a floor under everyone joins them all again; a part with a vertex flung off to infinity
    touches everything, one without triangles nothing); all of them past :data:`ATTACH_MAX_PARTS`."""
    if len(parts) > ATTACH_MAX_PARTS or not parts:
        return list(parts)
    kept = [p for p in parts if len(p.faces)]
    boxes = np.array([[p.used_vertices.min(axis=0), p.used_vertices.max(axis=0)] for p in kept]
                     + [[np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)]])  # (P + 1, 2, 3)
    with np.errstate(invalid="ignore"):
        flung = ~np.isfinite(boxes).all(axis=(1, 2))
    boxes[flung] = [np.full(3, -np.inf), np.full(3, np.inf)]  # a NaN compares false: anywhere, not nowhere
    label = touching_groups(boxes[:, 0], boxes[:, 1], lambda r0, r1: np.full((r1 - r0, len(boxes)), margin))
    return [p for p, group in zip(kept, label[:-1], strict=True) if group == label[-1]]


def touching_groups(lo: np.ndarray, hi: np.ndarray, grow) -> np.ndarray:
    """Group labels (N,) of boxes ``lo``..``hi`` (N, 3) that touch, directly or through others, when the pair of
    box i and j is grown by ``grow(r0, r1)[i - r0, j]`` (a (r1 - r0, N) margin for the rows r0..r1).

    All pairs at once, in row blocks, and the groups by propagating the smallest index over touching pairs
    (with pointer jumping): thousands of parts (a layer referencing one mesh 2,000 times) took minutes pair by
    pair in Python."""
    n = len(lo)
    label = np.arange(n)
    block = max(1, 4_000_000 // max(n, 1))
    while True:
        smallest = label.copy()
        for r0 in range(0, n, block):
            r1 = min(n, r0 + block)
            margin = grow(r0, r1)  # (b, n)
            touch = np.all((lo[r0:r1, None, :] - margin[..., None] <= hi[None, :, :])
                           & (lo[None, :, :] - margin[..., None] <= hi[r0:r1, None, :]), axis=2)
            smallest[r0:r1] = np.where(touch, label[None, :], n).min(axis=1)
        smallest = np.minimum(smallest, label)
        np.minimum.at(smallest, label, smallest)  # a group's root takes its members' smallest
        smallest = smallest[smallest]  # pointer jumping
        if np.array_equal(smallest, label):
            return label
        label = smallest


def _triangles(parts: list[MeshPart]) -> np.ndarray:
    """Rest-pose triangles of ``parts``, shape (T, 3, 3), world space."""
    return np.concatenate([p.rest[p.faces] for p in parts]) if parts else np.zeros((0, 3, 3))


def _area(part: MeshPart, faces: np.ndarray | None = None) -> float:
    tri = part.rest[part.faces if faces is None else faces]
    return float(triangle_areas(tri).sum())


def neck_point(triangles: np.ndarray, frame: HeadFrame, lowest: float = -np.inf,
               highest: float = np.inf) -> np.ndarray | None:
    """Where the head meets the body, found from the body's shape alone (for a file without a head joint).

    The body's surface is cut by :data:`NECK_SLICES` horizontal planes; each cut's width along the side axis
    comes from where the triangles' edges cross the plane (exact whatever the tessellation: sparse rings of
    vertices do not leave a slice looking narrow). The neck is the narrowest cut with a cut
    :data:`NECK_RATIO` times wider above it (the head) and one below it (the shoulders), moved up the unbroken
    run of cuts above it that are as narrow (within :data:`NECK_TIE`): the top of a straight neck. The cut above
    a neck's is not empty (the neck goes on into the head).

    Args:
        triangles: shape (T, 3, 3), float64, world space: what is not hair (the body with its head).
        frame: the head frame; cuts are horizontal in it, widths measured along its side axis.
        lowest: the lowest height (along ``frame.up``) the neck may lie at: a narrow waist or a crotch cut
            between legs seen end-on lie farther below the head than any neck.
        highest: cuts above this height (the hair's top) are not the body's: a halo, hands on the head or a sword
            held overhead would make the crown look like a neck between them and the head.
    Returns:
        shape (3,), world space: the middle of the neck's cut, or None where the body shows no such narrowing
        (no body below the head, a collar as wide as the head, nothing to cut).
    """
    triangles = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    # a dense body is cut as well through an even share of its triangles, at a bounded cost (six arrays of
    # its edges): every cut still crosses hundreds of them
    triangles = triangles[::max(1, -(-len(triangles) // NECK_TRIANGLES))]
    triangles = triangles[np.all(np.isfinite(triangles), axis=(1, 2))]  # a vertex flung to inf cuts nothing
    if len(triangles) < 8:
        return None
    ends = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])  # (E, 2, 3) edges
    height = ends @ frame.up
    order = np.argsort(height, axis=1)  # each edge from its lower end to its upper end
    ends = np.take_along_axis(ends, order[:, :, None], axis=1)
    height = np.take_along_axis(height, order, axis=1)
    lo, hi = float(height.min()), float(height.max())
    if not hi > lo:
        return None
    step = (hi - lo) / NECK_SLICES
    # the cuts at the slices' middles that each edge crosses: first..last, none where it lies between two
    first = np.ceil((height[:, 0] - lo) / step - 0.5).astype(np.intp)
    last = np.minimum(np.floor((height[:, 1] - lo) / step - 0.5).astype(np.intp), NECK_SLICES - 1)
    crossings = np.maximum(last - first + 1, 0) * (height[:, 1] > height[:, 0])
    edge = np.repeat(np.arange(len(ends)), crossings)
    cut = first[edge] + np.arange(len(edge)) - np.repeat(np.cumsum(crossings) - crossings, crossings)
    t = (lo + (cut + 0.5) * step - height[edge, 0]) / (height[edge, 1] - height[edge, 0])
    at = ends[edge, 0] + t[:, None] * (ends[edge, 1] - ends[edge, 0])  # (C, 3) where edges meet the cuts
    side = at @ frame.side
    count = np.bincount(cut, minlength=NECK_SLICES)
    left, right = np.full(NECK_SLICES, np.inf), np.full(NECK_SLICES, -np.inf)
    np.minimum.at(left, cut, side)
    np.maximum.at(right, cut, side)
    # each triangle a plane cuts gives two crossings (its edges are its own): two triangles at least
    width = np.where(count >= 4, right - left, 0.0)
    width[lo + (np.arange(NECK_SLICES) + 0.5) * step > highest] = 0.0  # what is held above the head is no head
    wider_above = np.append(np.maximum.accumulate(width[::-1])[::-1][1:], 0.0)  # cuts are numbered upwards
    wider_below = np.insert(np.maximum.accumulate(width)[:-1], 0, 0.0)
    # a neck goes on up into the head: the top of a piece modelled apart (a torso's domed top below a gap, where
    # the head is modelled into the hair) narrows too, with nothing on it
    goes_on = np.append(width[1:] > 0, False)
    neck = (width > 0) & goes_on & (wider_above >= NECK_RATIO * width) & (wider_below >= NECK_RATIO * width)
    neck &= lo + (np.arange(NECK_SLICES) + 0.5) * step >= lowest
    if not neck.any():
        return None
    k = int(np.flatnonzero(neck)[np.argmin(width[neck])])
    # up the run of cuts as narrow as it (to NECK_TIE): the head sits on the top of the neck, and a straight
    # neck's cuts differ by rounding only (its narrowest would be anywhere between the shoulders and the chin)
    narrow = neck & (width <= (1.0 + NECK_TIE) * width[k])
    while k + 1 < NECK_SLICES and narrow[k + 1]:
        k += 1
    return at[cut == k].mean(axis=0)


def head_base(character: Character, hair_parts: list[MeshPart], frame: HeadFrame,
              exclude: set[str] = frozenset()) -> tuple[np.ndarray | None, str]:
    """Where the head sits on the body: (point (3,) world space or None, what it is). The head joint where the
    file has one, else the neck of the body (:func:`neck_point` of the parts that are not hair, nor ``exclude``
    unless they stand as tall as a body, see :func:`_body_parts`), under the hair's top, within
    :data:`NECK_REACH` hair widths of it and with body below it."""
    if character.head_hint.joint_position is not None:
        return np.asarray(character.head_hint.joint_position, dtype=np.float64), "the head joint"
    hair = _points(hair_parts)
    if not len(hair):
        return None, ""
    # the head is about as tall as it is wide, and no wider than the hair on it: the neck lies within
    # NECK_REACH hair widths below the hair's top
    top, width = float((hair @ frame.up).max()), float(np.ptp(hair @ frame.side))
    # the neck lies below the head: a part wholly in the head's upper half is not the body, and a hat or a bun's
    # ornament narrowing over the crown (split off the hair, or not named) read as a neck a radius above the head
    body = [p for p in _body_parts(character, hair_parts, frame, exclude, width)
            if float((p.used_vertices @ frame.up).min()) < top - 0.5 * width]
    if not body:
        return None, ""
    triangles = _triangles(body)
    point = neck_point(triangles, frame, lowest=top - NECK_REACH * width, highest=top)
    if point is None or top <= point @ frame.up or float(np.nanmin(triangles.reshape(-1, 3) @ frame.up)) > (
            point @ frame.up - 0.5 * width):
        return None, ""  # no neck, no hair above it, or no body below it: nothing tells where the head starts
    return point, "the neck"


def _body_parts(character: Character, hair_parts: list[MeshPart], frame: HeadFrame, exclude: set[str],
                hair_width: float) -> list[MeshPart]:
    """The parts that are not hair and not ``exclude`` (headwear), but for an excluded part that stands taller
    than BODY_HEIGHT hair widths: that is the body (raised arms lie over the hair like a hat), not a hat."""
    hair_names = {p.name for p in hair_parts}
    parts = [p for p in character.parts if p.name not in hair_names and len(p.faces) and (
        p.name not in exclude or float(np.ptp(p.used_vertices @ frame.up)) > BODY_HEIGHT * hair_width)]
    hair = _points(hair_parts)
    hair = hair[np.all(np.isfinite(hair), axis=1)]
    if not len(hair) or not np.isfinite(hair_width):
        return parts
    return attached_parts(parts, hair.min(axis=0), hair.max(axis=0), TOUCH_MARGIN * hair_width)


def _too_small_for_a_skull(character: Character, face_parts: list[MeshPart], hair_parts: list[MeshPart],
                           frame: HeadFrame) -> str:
    """Why meshes named face cannot stand for the skull ("" when they can): the eyes and mouth alone (the skin
    modelled into the body) are far narrower than the hair on the head (:data:`FACE_AS_SKULL`)."""
    pts = _points(face_parts)
    if len(pts) < 4 or not hair_parts:
        return ""
    half = 0.5 * max(float(np.ptp(pts @ frame.side)), float(np.ptp(pts @ frame.forward)))
    hair = _fit_to_hair(character, hair_parts, frame)[0].radius
    if half >= FACE_AS_SKULL * hair:
        return ""
    return (f"its geometry is {half / hair:.2f}x as wide as the hair on the head (a skull is at least "
            f"{FACE_AS_SKULL:g}x): the eyes and mouth, not the head")


def _skin_above_joint(character: Character, hair_parts: list[MeshPart], frame: HeadFrame,
                      exclude: set[str]) -> tuple[np.ndarray, list[str], str]:
    """Where no mesh is named head or face: the vertices of the other parts (not hair, not ``exclude``: headwear)
    that lie above the head's base (:func:`head_base`: its joint or the neck) and inside the hair's horizontal
    bounds there (shape (N, 3), world space), the parts they come from and what the base is. The skull sits on
    its base, and twin tails or buns rising beside the head are hair, so this outlines the head where the hair
    above the base would not. Empty without a base or with fewer than 32 such vertices."""
    ref, base = head_base(character, hair_parts, frame, exclude)
    if ref is None:  # no height to start from (the hair's median cuts the skull high)
        return np.zeros((0, 3)), [], ""
    axes = np.stack([frame.side, frame.up, frame.forward])
    hair = (_points(hair_parts) - ref) @ axes.T
    width = float(np.ptp(hair[:, 0]))
    hair = hair[hair[:, 1] >= 0]
    if len(hair) < 4:
        return np.zeros((0, 3)), [], ""
    lo, hi = hair.min(axis=0), hair.max(axis=0)
    points, names = [], []
    for part in _body_parts(character, hair_parts, frame, exclude, width):
        pts = part.used_vertices
        q = (pts - ref) @ axes.T
        # the skull lies under the hair: between its base and the hair's top, inside the hair's horizontal bounds
        keep = ((q[:, 1] >= 0) & (q[:, 1] <= hi[1]) & (q[:, 0] >= lo[0]) & (q[:, 0] <= hi[0]) & (q[:, 2] >= lo[2])
                & (q[:, 2] <= hi[2]))
        if keep.sum() >= 4:
            points.append(pts[keep])
            names.append(part.name)
    if sum(len(p) for p in points) < 32:
        return np.zeros((0, 3)), [], ""
    return np.concatenate(points), names, base


#: how many times :func:`_fit_to_hair` leaves out hair sticking out round its sphere's axis and fits again
TAIL_PASSES = 3


def _fit_to_hair(character: Character, hair_parts: list[MeshPart], frame: HeadFrame,
                 without_tails: bool = False) -> tuple[Sphere, int, str]:
    """The sphere of the hair above the head's base (:func:`head_base`; else the upper half of the hair): the
    skull's place. ``without_tails`` fits it again (up to :data:`TAIL_PASSES` times) without the hair sticking out
    round the last sphere's axis (:func:`hair_protrusions`: twin tails beside the head)."""
    pts = _points(hair_parts)
    ref, base = head_base(character, hair_parts, frame)
    height = (pts - (ref if ref is not None else median(pts, axis=0))) @ frame.up
    above = pts[height >= 0]
    above = above if len(above) >= 4 else pts
    sphere, dropped = fit_sphere_to_head(above, frame)
    for _ in range(TAIL_PASSES if without_tails else 0):  # a tail pulls the first sphere towards it: look again
        out = hair_protrusions(above, sphere, frame)
        if not out.any() or (~out).sum() < 4:
            break
        above = above[~out]
        sphere, dropped = fit_sphere_to_head(above, frame)
    how = (f"no head mesh; fitted to the hair above {base}" if ref is not None
           else "no head mesh, joint or neck; fitted to the upper half of the hair")
    return sphere, dropped, how


def find_headwear(character: Character, parts: list[MeshPart], hair_parts: list[MeshPart],
                  frame: HeadFrame) -> dict[str, str]:
    """Parts that cover the hair like a hat: name -> why (see :data:`COVERS_HAIR` and the thresholds after it).

    A segment from each sampled triangle of a part to the centre of the hair's sphere (:func:`_fit_to_hair`)
    crosses hair when the part lies over the hair; the skull and the face lie under or beside it. Only samples
    above that centre count (headwear sits on the head). Heights and half-sizes are measured in the head frame
    from that centre.
    """
    if not hair_parts or not parts:
        return {}
    hair_sphere = _fit_to_hair(character, hair_parts, frame)[0]
    centre, radius = hair_sphere.center, hair_sphere.radius
    hair_tri = _triangles(hair_parts)
    hair_pts = _points(hair_parts) - centre
    head_region = hair_pts[hair_pts @ frame.up >= -radius]  # hair hanging below the head does not count
    if len(head_region) < 4:
        head_region = hair_pts
    hair_top = float((head_region @ frame.up).max())
    half = max(float(np.abs(head_region @ frame.side).max()), float(np.abs(head_region @ frame.forward).max()))
    out = {}
    for part in parts:
        if len(part.faces) == 0:
            continue
        points, weight = _samples(part)
        # headwear sits on the head: what lies below the hair's centre (a backpack, raised arms behind long
        # hair) does not count as lying over the hair even where the segment crosses hanging strands (and
        # its segments are not traced: a body's samples mostly lie there)
        crosses = (points - centre) @ frame.up > 0
        crosses[crosses] = segments_cross(points[crosses], np.broadcast_to(centre, (int(crosses.sum()), 3)),
                                          hair_tri)
        covers = float(weight[crosses].sum() / max(weight.sum(), 1e-300))
        rel = part.used_vertices - centre
        rise = (float((rel @ frame.up).max()) - hair_top) / half
        reach = max(float(np.abs(rel @ frame.side).max()), float(np.abs(rel @ frame.forward).max())) / half
        if covers >= COVERS_HAIR:
            out[part.name] = f"{covers:.0%} of it lies over the hair (headwear)"
        elif covers >= COVERS_SOME and rise > RISE:
            out[part.name] = (f"it rises {rise:.2f} hair half-sizes above the hair's top and lies over {covers:.0%} of "
                              "it (headwear)")
        elif covers >= COVERS_SOME and reach > STICK_OUT:
            out[part.name] = (f"it reaches {reach:.2f}x the hair's half-size sideways and lies over {covers:.0%} "
                              "of it (headwear)")
    return out


def _pieces_of(part: MeshPart, pieces: dict | None) -> np.ndarray:
    """:func:`welded_components` of ``part``, from ``pieces`` (by ``id(part)``) when known there for its present
    faces, kept there. The part is kept too (its id stays its own while kept), and its faces array: strands moved
    into a hair part (:func:`_move_faces`) give it a new one, whose pieces are found again."""
    if pieces is None:
        return welded_components(part)
    entry = pieces.get(id(part))
    if entry is None or entry[1] is not part.faces:
        entry = pieces[id(part)] = (part, part.faces, welded_components(part))
    return entry[2]


def facial_pieces(hair_parts: list[MeshPart], sphere: Sphere, frame: HeadFrame,
                  pieces: dict | None = None) -> dict[str, tuple[np.ndarray, str]]:
    """Pieces of hair meshes that are eyebrows, lashes or the like by their geometry (:data:`FACIAL_AREA` ...):
    part name -> ((F,) bool, the triangles of those pieces; why).

    Args:
        sphere: the sphere fitted to head and scalp hair (world space).
        pieces: :func:`welded_components` of parts already known, by ``id(part)`` (filled in here).
    """
    total = sum(_area(p) for p in hair_parts)
    out = {}
    for part in hair_parts:
        if len(part.faces) == 0:
            continue
        labels = _pieces_of(part, pieces)
        k = int(labels.max()) + 1
        tri = (part.rest[part.faces] - sphere.center) / sphere.radius  # (F, 3, 3), sphere-relative, radii
        area = triangle_areas(tri)
        piece_area = np.bincount(labels, weights=area, minlength=k)
        order = np.argsort(labels, kind="stable")
        starts = np.searchsorted(labels[order], np.arange(k))  # every label 0..k-1 has a triangle
        top = np.maximum.reduceat((tri @ frame.up).max(axis=1)[order], starts)
        reach = np.maximum.reduceat(np.linalg.norm(tri, axis=2).max(axis=1)[order], starts)
        mid = tri.mean(axis=1)
        centroid = np.stack([np.bincount(labels, weights=mid[:, i], minlength=k) for i in range(3)], axis=1)
        forward = (centroid @ frame.forward) / np.maximum(np.linalg.norm(centroid, axis=1), 1e-300)
        scale2 = sphere.radius**2  # piece_area is in radii^2; total in world units^2
        facial = ((piece_area * scale2 <= FACIAL_AREA * total) & (top < FACIAL_TOP) & (forward >= FACIAL_FORWARD)
                  & (reach <= FACIAL_INSIDE))
        if not facial.any():
            continue
        drop = facial[labels]
        biggest = int(np.flatnonzero(facial)[np.argmax(piece_area[facial])])
        count = int(facial.sum())
        what = f"{count} small piece{'s' if count > 1 else ''}"
        share = piece_area[biggest] * scale2 / total
        out[part.name] = (drop, f"{what} ({share:.1%} of the hair's area) on the face: "
                                f"top {top[biggest]:.2f} radii over the sphere's centre (below the scalp, "
                                f"{FACIAL_TOP}), facing forward {forward[biggest]:.2f}, on the face's surface "
                                f"({reach[biggest]:.2f} radii out): eyebrows or lashes, not hair")
    return out


#: a hair-named part, or a piece of one, is headwear (a hat or a halo that shares the hair's material, or is
#: modelled into its mesh) when its top rises HAT_RISE head radii above the head's top, its area higher than
#: HAT_HIGH radii over the head's top is at least HAT_AREA of the rest of the hair's area (an ahoge, a single
#: upright strand, is far smaller, also welded into the scalp shell), it spans HAT_SPAN head radii across both
#: horizontal axes (a hat goes over the head, as wide as the hair: 2 radii and more; a halo 2.2; a bun or a
#: topknot is narrower: a bun of 0.8 head radii spans 1.8, spikes and animal ears made of hair ~1) and COVERS_HAIR
#: of it lies over the rest (segments to the head's centre cross that hair): hair tops out 0.1-0.5 radii over the
#: skull, cat ears ~0.7, a bun as big as the head's radius on top 1.1; a witch's hat's brim ~1.8 and its crown
#: ~2.3, a halo ~1.7. A low hat (a cap, a beret) is left to its name (hat, boushi ...)
HAT_RISE = 1.4
HAT_AREA = 0.08
HAT_HIGH = 0.5
HAT_SPAN = 1.9
#: ... or, narrower (a small top hat perched on the head), has HAT_BOXY of its area facing within HAT_FACE_ANGLE
#: degrees of up or of level: a crown's sides and lid (~1.0), where a bun's round surface has ~0.2 and spikes or
#: strands slant
HAT_BOXY = 0.7
HAT_FACE_ANGLE = 15.0


def headwear_pieces(hair_parts: list[MeshPart], sphere: Sphere, frame: HeadFrame,
                    pieces: dict | None = None) -> dict[str, tuple[np.ndarray, str]]:
    """Hair-named parts, and pieces of them (welded components), that are headwear by their geometry
    (:data:`HAT_RISE`, :data:`HAT_AREA`, :data:`COVERS_HAIR`): part name -> ((F,) bool, the triangles of those
    pieces; why). A whole part may be all headwear (a hat with the hair's material).

    Args:
        sphere: the head's sphere (world space), before it is grown to the hair: the unit and the centre that
            the "lies over the hair" segments run to.
        pieces: :func:`welded_components` of parts already known, by ``id(part)`` (filled in here).
    """
    parts = [p for p in hair_parts if len(p.faces)]
    if not parts:
        return {}
    labels = [_pieces_of(p, pieces) for p in parts]
    head_top = float(sphere.center @ frame.up) + sphere.radius
    across = np.stack([frame.forward, np.cross(frame.up, frame.forward)])  # the two horizontal axes
    tops, areas, high_areas, spans, boxy_areas, owner, all_tri = [], [], [], [], [], [], []
    for k, (part, lab) in enumerate(zip(parts, labels, strict=True)):
        count = int(lab.max()) + 1
        tri = part.rest[part.faces]
        all_tri.append(tri)  # again below: the rest of the hair a candidate piece lies over
        order = np.argsort(lab, kind="stable")
        starts = np.searchsorted(lab[order], np.arange(count))
        height = tri @ frame.up  # (F, 3)
        tops.append(np.maximum.reduceat(height.max(axis=1)[order], starts))
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3), twice the area long
        length = np.linalg.norm(normal, axis=1)
        tri_area = 0.5 * length  # = triangle_areas(tri)
        areas.append(np.bincount(lab, weights=tri_area, minlength=count))
        high = height.mean(axis=1) >= head_top + HAT_HIGH * sphere.radius
        high_areas.append(np.bincount(lab, weights=tri_area * high, minlength=count))
        # faces level or upright (a top hat's crown and lid, a brim), which a bun's or a strand's round or slanted
        # surface mostly is not
        with np.errstate(invalid="ignore", divide="ignore"):
            lean = np.abs(normal @ frame.up) / length
        boxy = (lean >= np.cos(np.radians(HAT_FACE_ANGLE))) | (lean <= np.sin(np.radians(HAT_FACE_ANGLE)))
        boxy_areas.append(np.bincount(lab, weights=tri_area * boxy, minlength=count))
        flat = (tri.reshape(-1, 3) @ across.T).reshape(len(tri), 3, 2)[order]
        spans.append((np.maximum.reduceat(flat.max(axis=1), starts) - np.minimum.reduceat(flat.min(axis=1), starts))
                     .min(axis=1))
        owner.append(np.full(count, k))
    top, area, owner = np.concatenate(tops), np.concatenate(areas), np.concatenate(owner)
    high_area, span = np.concatenate(high_areas), np.concatenate(spans) / sphere.radius
    boxy = np.concatenate(boxy_areas) / np.maximum(area, 1e-300)
    if len(top) < 2:
        return {}
    # over the head's top, not the other pieces': a hat's brim and crown are pieces of their own
    rise = (top - head_top) / sphere.radius
    share = high_area / np.maximum(area.sum() - area, 1e-300)
    candidates = np.flatnonzero((rise >= HAT_RISE) & (share >= HAT_AREA) & ((span >= HAT_SPAN) | (boxy >= HAT_BOXY)))
    out: dict[str, tuple[np.ndarray, str]] = {}
    found: dict[str, list[tuple[float, float]]] = {}  # part -> (rise, cover) of each headwear piece in it
    offsets = np.cumsum([0] + [int(lab.max()) + 1 for lab in labels])
    for g in candidates:
        k = int(owner[g])
        part, piece = parts[k], labels[k] == g - offsets[k]
        rest_tri = np.concatenate([all_tri[j] for j in range(len(parts)) if j != k] + [all_tri[k][~piece]])
        points, weight = _samples(part, part.faces[piece])
        above = (points - sphere.center) @ frame.up > 0  # headwear sits on the head
        crosses = np.zeros(len(points), dtype=bool)
        crosses[above] = segments_cross(points[above], np.broadcast_to(sphere.center, (int(above.sum()), 3)),
                                        rest_tri)
        covers = float(weight[crosses].sum() / max(weight.sum(), 1e-300))
        if covers < COVERS_HAIR:
            continue
        drop = out.get(part.name, (np.zeros(len(part.faces), dtype=bool), ""))[0] | piece
        found.setdefault(part.name, []).append((float(rise[g]), covers))
        pieces_found = found[part.name]
        what = ("it" if drop.all() else f"a piece of it ({int(drop.sum())} triangles)" if len(pieces_found) == 1
                else f"{len(pieces_found)} pieces of it ({int(drop.sum())} triangles)")
        out[part.name] = (drop, f"{what} rise{'s' if len(pieces_found) == 1 else ''} up to "
                                f"{max(r for r, _ in pieces_found):.2f} head radii above the head and lie"
                                f"{'s' if len(pieces_found) == 1 else ''} over at least "
                                f"{min(c for _, c in pieces_found):.0%} of the rest of the hair: headwear (a hat, "
                                "a halo), not hair")
    return out


def scalp_strands(character: Character, hair: MeshPart, rest: MeshPart, sphere: Sphere, frame: HeadFrame,
                  hair_parts: list[MeshPart]) -> tuple[np.ndarray, str]:
    """Triangles of ``rest`` (the mesh hair was split out of) that are strands of hair by their geometry
    (:data:`STRAND_AREA` ...): a forelock in another colour, skinned to the head. Returns ((F,) bool; why)."""
    take = np.zeros(len(rest.faces), dtype=bool)
    if len(rest.faces) == 0:
        return take, ""
    total = sum(_area(p) for p in hair_parts)
    hair_tri = _triangles(hair_parts)
    others = [p for p in character.parts if p not in hair_parts]
    labels = welded_components(rest)
    taken = []
    for k in range(int(labels.max()) + 1):
        sel = labels == k
        faces = rest.faces[sel]
        if _area(rest, faces) > STRAND_AREA * total:
            continue
        rel = (rest.rest[distinct_indices(faces, len(rest.rest))] - sphere.center) / sphere.radius
        if float((rel @ frame.up).max()) < STRAND_TOP or float(np.linalg.norm(rel, axis=1).min()) > 2.0:
            continue
        points, weight = _samples(rest, faces)
        outward = points - sphere.center
        length = np.maximum(np.linalg.norm(outward, axis=1, keepdims=True), 1e-300)
        unit = outward / length
        covered = segments_cross(points, points + unit * 2.0 * sphere.radius, hair_tri)
        if weight[covered].sum() > STRAND_COVERED * weight.sum():
            continue  # under the hair: the scalp's skin
        # what lies beneath: the rest of the character except this piece
        beneath = [_triangles([p for p in others if p is not rest]), rest.rest[rest.faces[~sel]]]
        over = segments_cross(points, points - unit * np.minimum(STRAND_GAP * sphere.radius, length),
                              np.concatenate(beneath))
        if weight[over].sum() < STRAND_OVER * weight.sum():
            continue  # nothing beneath: skin, not a strand on it
        take |= sel
        taken.append(int(sel.sum()))
    if not take.any():
        return take, ""
    return take, (f"plus {int(take.sum())} triangles of {len(taken)} strand{'s' if len(taken) > 1 else ''} of mesh "
                  f"'{rest.name}' that grow from the scalp and lie over the skin, not under the hair")


def _move_faces(src: MeshPart, dst: MeshPart, take: np.ndarray) -> MeshPart:
    """``dst`` grown by the faces of ``src`` where ``take`` (F,) is true (both subsets of one mesh); returns the
    rest of ``src`` as a new part."""
    dst.faces = np.concatenate([dst.faces, src.faces[take]])
    dst.source_faces = np.concatenate([dst.triangle_ids(), src.triangle_ids()[take]])
    if dst.corner_index is not None and src.corner_index is not None:
        dst.corner_index = np.concatenate([dst.corner_index, src.corner_index[take]])
    if dst.polygons is not None and src.polygons is not None:
        dst.polygons = np.concatenate([dst.polygons, src.polygons[take]])
    rest = src.subset(~take, src.name, src.path)
    rest.usd_path, rest.usd_mesh_path, rest.split_reason = src.usd_path, src.usd_mesh_path, src.split_reason
    return rest


def _split_off(character: Character, candidates: list[Candidate], hair_parts: list[MeshPart], name: str,
               drop: np.ndarray, why: str, role: str) -> tuple[list[MeshPart], str]:
    """Take the triangles ``drop`` (F,) of hair part ``name`` out of the hair (the whole part, or a new part
    ``<name>_headwear`` or ``<name>_not_hair`` split off it, by ``role``, which its candidate gets); returns the
    new hair parts and the name of what is no longer hair."""
    part = next(p for p in hair_parts if p.name == name)
    c = next(c for c in candidates if c.part == name)
    if drop.all():
        c.role, c.taken, c.reason = role, False, f"{c.reason}; but its geometry says {why}"
        return [p for p in hair_parts if p is not part], name
    kept = part.subset(~drop, part.name, part.path)
    kept.usd_path, kept.usd_mesh_path, kept.split_reason = part.usd_path, part.usd_mesh_path, part.split_reason
    tag = "headwear" if role == "headwear" else "not_hair"
    off_name = f"{part.name}_{tag}"
    while any(p.name == off_name for p in character.parts):
        off_name += "_"
    off = part.subset(drop, off_name, f"{part.path}#{tag}")
    _replace_part(character, part, [kept, off])
    c.reason = f"{c.reason}; without {int(drop.sum())} triangles split off as '{off.name}': {why}"
    candidates.append(Candidate(off.name, role, False, f"split off '{name}': {why}"))
    return [kept if p is part else p for p in hair_parts], off.name


def _replace_part(character: Character, old: MeshPart, new: list[MeshPart]) -> None:
    k = next(i for i, p in enumerate(character.parts) if p is old)
    character.parts[k:k + 1] = new


def detect_and_fit(character: Character, *, head: str | None = None, hair: list[str] | None = None,
                   exclude: list[str] | None = None, detector: str = "names", head_frame: str = "auto") -> FitResult:
    """Find head and hair on ``character`` and fit the sphere.

    Names propose, geometry checks (without overrides): head-named parts lying over the hair are headwear
    (:func:`find_headwear`), left out of the fit and reported as occluders; pieces of hair-named meshes that
    are eyebrows or lashes by their size and place are split off (:func:`facial_pieces`); where hair was split
    out of a shared mesh, strands growing from the scalp join it (:func:`scalp_strands`). Every choice is in
    ``candidates`` with its reason.

    Args:
        head: force the mesh to fit the sphere to (name or path).
        hair: force the hair meshes (names or paths).
        exclude: meshes never to treat as hair.
        head_frame: ``auto`` (the convention unless the geometry clearly contradicts it) or ``convention``.
    Raises:
        DetectionError: no hair, or nothing to fit the sphere to.
    """
    from .limits import check_part_count

    check_part_count(len(character.parts), character.source)
    candidates = plugins.load("detectors", detector)().classify(character)
    known = {n for p in character.parts for n in (p.name, p.path, p.usd_path, p.mesh_name) if n}
    asks_for_split = bool(hair) and any(h not in known for h in hair)  # e.g. --hair Face_hair from inspect
    split_from: dict[str, str] = {}  # hair part -> the mesh it was split out of
    if asks_for_split or (not hair and not any(c.role == "hair" and c.taken for c in candidates)):
        # no hair by name: hair may live inside another mesh, known only by its skin weights
        if split_hair_by_skin_weights(character):
            candidates = plugins.load("detectors", detector)().classify(character)
            split_from = {p.name: p.path.rsplit("#", 1)[0] for p in character.parts if p.path.endswith("#hair")}
    exclude = set(exclude or [])
    by_name = {p.name: p for p in character.parts}
    for c in candidates:
        part = by_name[c.part]
        if exclude & {part.name, part.path, part.usd_path}:
            c.taken, c.role, c.reason = False, "other", f"excluded by --exclude ({c.reason})"
        elif c.role == "hair" and len(part.faces) == 0:
            c.taken, c.reason = False, f"{c.reason}; but it has no triangles"

    if hair:
        hair_parts = list({id(p): p for h in hair for p in character.parts_named(h)}.values())
        for c in candidates:
            if c.part in {p.name for p in hair_parts}:
                c.role, c.taken, c.reason = "hair", True, "chosen with --hair"
            elif c.role == "hair":
                c.taken, c.reason = False, f"{c.reason}; not among --hair"
    else:
        hair_parts = [by_name[c.part] for c in candidates if c.role == "hair" and c.taken]
    if not candidates:  # nothing to name with --hair either
        raise DetectionError(f"{character.source}: the file holds no meshes (no triangles to find hair on)")
    if not hair_parts:
        named = [c.reason for c in candidates if "has hair word" in c.reason or c.reason.endswith("no triangles")]
        raise NoHairError(f"{character.source}: found no hair (meshes: " + ", ".join(c.part for c in candidates)
                             + ")" + ("; named like hair but not taken: " + "; ".join(named) if named else ""),
                             cli_hint=("--hair", "name the hair meshes with --hair NAME"))

    frame = HeadFrame(up=character.head_hint.up, forward=character.head_hint.forward)
    occluders: list[dict] = []
    named_face = ""  # why a mesh named face was not taken for the skull
    if head:
        head_parts = [character.part(head)]
        method = f"fitted to mesh '{head_parts[0].name}' chosen with --head"
    else:
        head_parts = [by_name[c.part] for c in candidates if c.role == "head" and c.taken]
        method = "fitted to the head mesh" + ("es " if len(head_parts) > 1 else " ") + ", ".join(
            f"'{p.name}'" for p in head_parts)
        if not head_parts:
            head_parts = [by_name[c.part] for c in candidates if c.role == "face" and c.taken]
            method = "no mesh named head; fitted to the face mesh " + ", ".join(f"'{p.name}'" for p in head_parts)
            small = _too_small_for_a_skull(character, head_parts, hair_parts, frame)
            if small:  # eyes and mouth called Face, the skin in the body: the skin above the base is the head
                for c in candidates:
                    if c.role == "face":
                        c.taken, c.reason = False, f"{c.reason}; but {small}"
                head_parts, named_face = [], small
        # the skull, not what it wears: head-named parts lying over the hair are headwear (one ray test for
        # them and for the other parts near the hair, which are reported when they cover it)
        hair_names = {p.name for p in hair_parts}
        hair_tri = _triangles(hair_parts).reshape(-1, 3)
        bounds = (hair_tri.min(axis=0), hair_tri.max(axis=0))
        near = [by_name[c.part] for c in candidates if c.part not in hair_names
                and c.part not in {p.name for p in head_parts} and _near_head(by_name[c.part], bounds)]
        over = find_headwear(character, head_parts + near, hair_parts, frame)
        worn = {n: why for n, why in over.items() if n in {p.name for p in head_parts}}
        if worn and len(worn) < len(head_parts):
            head_parts = [p for p in head_parts if p.name not in worn]
            method = (method.split(" mesh", 1)[0] + " mesh" + ("es " if len(head_parts) > 1 else " ")
                      + ", ".join(f"'{p.name}'" for p in head_parts)
                      + f" (not {', '.join(repr(n) for n in worn)}: headwear over the hair)")
            for c in candidates:
                if c.part in worn:
                    c.role, c.taken, c.reason = "headwear", False, f"{c.reason}; but {worn[c.part]}"
                    occluders.append({"part": c.part, "reason": worn[c.part]})
        for name, why in over.items():
            if name in worn:
                continue
            occluders.append({"part": name, "reason": why})
            c = next(c for c in candidates if c.part == name)
            c.reason = f"{c.reason}; {why}"
    for c in candidates:
        if c.role in ("head", "face") and c.part not in {p.name for p in head_parts}:
            c.taken = False
    named_head = method

    def skull_in(frame: HeadFrame) -> tuple[Sphere, int, str, np.ndarray]:
        """The skull's sphere in ``frame``: (sphere, strays dropped, how, the head points it was fitted to)."""
        points, skin_names, base = _points(head_parts), [], ""
        if not head_parts:  # no mesh named head or face: the skin above the head's base (joint or neck) is the head's
            points, skin_names, base = _skin_above_joint(character, hair_parts, frame,
                                                         {o["part"] for o in occluders})
        if not len(points):  # nor skin above a base: the hair above it (or the hair's median) outlines it
            return (*_fit_to_hair(character, hair_parts, frame), points)
        how = named_head if not skin_names else (
            ("no mesh named head, and " + named_face if named_face else "no mesh named head or face")
            + ("" if base == "the head joint" else " and no head joint")
            + f"; fitted to the skin above {base} (of " + ", ".join(f"'{n}'" for n in skin_names) + ")")
        if head_parts:  # a head mesh exported with its neck and shoulders (a bust) is cut at its neck
            tops = _points(hair_parts) @ frame.up
            neck = neck_point(_triangles(head_parts), frame, highest=float(tops.max()) if len(tops) else np.inf)
            if neck is not None and ((points - neck) @ frame.up >= 0).sum() >= 4:
                points = points[(points - neck) @ frame.up >= 0]
                how += " above its neck (it holds shoulders too)"
        skull_points = without_protrusions(points, frame)
        depth = shell_depth(skull_points, frame) if hair_parts else None
        if depth is not None:  # a face without the back of its skull: the hair that covers the skull outlines it
            try:
                hair_sphere, dropped, hair_how = _fit_to_hair(character, hair_parts, frame, without_tails=True)
            except (DetectionError, ParameterError):  # hair with no extent to fit (a mesh asked for as hair)
                hair_sphere = None
            half_width = 0.5 * float(np.ptp(skull_points @ frame.side))
            # ... where the hair's sphere is the face's size (tails or a bun beside it make the hair's larger, eyes
            # and a mouth called the face are far smaller): then it is the skull's; else the face's bounds are kept
            low, high = SHELL_WIDTH[0] * half_width, SHELL_WIDTH[1] * half_width
            if hair_sphere is not None and low <= hair_sphere.radius <= high:
                return hair_sphere, dropped, (
                    f"{how}, which is {depth:.2f} as deep as it is wide (a face without the back of the head): "
                    f"{hair_how.split('; ', 1)[-1]}"), skull_points
        how += " (horizontal half-extent as radius, top of the head minus one radius as centre)"
        return (*fit_sphere_to_head(points, frame), how, skull_points)

    sphere, dropped, method, head_points = skull_in(frame)
    # the convention's frame, unless the body below the head and the open face say otherwise
    own_skin = head_skin([p.name for p in head_parts], candidates)
    facing: dict = {}
    checked, frame_note = (frame_against_geometry(character, frame, sphere, {p.name for p in hair_parts}, own_skin,
                                                  facing, candidates) if head_frame == "auto" else (frame, ""))
    if frame_note:
        frame = checked
        sphere, dropped, method, head_points = skull_in(frame)  # the skin above the joint picked along the new up
        if np.allclose(character.world_up, character.head_hint.up):
            character.world_up = frame.up.copy()
        character.head_hint.up, character.head_hint.forward = frame.up.copy(), frame.forward.copy()
        method += f"; head frame from the geometry, not the file's convention ({frame_note})"
    if dropped:
        method += f"; ignored {dropped} stray vertices"
    skull = sphere
    pieces: dict = {}  # welded pieces of each hair part, found once for every refinement and geometric check
    fitted_to_head = method  # the refinement's own text holds "; ", so it is replaced whole, not split off
    if len(head_points):
        sphere, how = refine_with_hair(character, skull, head_points, hair_parts, frame, pieces)
        method = f"{fitted_to_head}; {how}"

    if not hair:  # geometry checks what the names (and skin weights) proposed
        changed = False
        if head_parts:  # hair grows on this head: a hair-named part far from it is a fringe on clothes, a wig
            for part in list(hair_parts):
                gap = float(np.min(np.linalg.norm(part.used_vertices - sphere.center, axis=1))) / sphere.radius
                if gap > HAIR_REACH:
                    c = next(c for c in candidates if c.part == part.name)
                    c.role, c.taken = "other", False
                    c.reason = (f"{c.reason}; but its geometry says it lies {gap:.1f} head radii from the head at "
                                f"its nearest (hair reaches within {HAIR_REACH:g}): not hair on this head")
                    hair_parts = [p for p in hair_parts if p is not part]
                    changed = True
        for part in list(hair_parts):  # a texture atlas named for the hair can hold the whole character
            span = float(np.ptp(part.used_vertices @ frame.side)) / sphere.radius
            # the span alone would also refuse wide twin tails measured by a sphere fitted too small (to the
            # eyes): the whole character is also nearly all of the surface (summed only for a part that wide)
            if span > HAIR_SPAN and _area(part) >= HAIR_SHARE * sum(_area(p) for p in character.parts):
                c = next(c for c in candidates if c.part == part.name)
                c.role, c.taken = "other", False
                c.reason = (f"{c.reason}; but its geometry spans {span:.1f} head radii from side to side (hair spans "
                            f"at most {HAIR_SPAN:g}): the whole character or its body, not its hair; split the hair "
                            "into a mesh or material of its own")
                hair_parts = [p for p in hair_parts if p is not part]
                changed = True
        # a hat or halo with the hair's material, or modelled into its mesh, over the head's own sphere; then
        # eyebrows and lashes on the sphere of head and hair (without the hat)
        for role in ("headwear", "other"):  # each on the hair the step before left
            found = (headwear_pieces(hair_parts, skull, frame, pieces) if role == "headwear"
                     else facial_pieces(hair_parts, sphere, frame, pieces))
            for name, (drop, why) in found.items():
                hair_parts, off = _split_off(character, candidates, hair_parts, name, drop, why, role)
                if role == "headwear":
                    occluders.append({"part": off, "reason": why})
                changed = True
            if role == "headwear" and found and len(head_points):  # the brows' sphere without the hat's brim
                sphere, how = refine_with_hair(character, skull, head_points, hair_parts, frame, pieces)
                method = f"{fitted_to_head}; {how}"
        for name, mesh in split_from.items():
            hair_part = next((p for p in hair_parts if p.name == name), None)
            rest = next((p for p in character.parts if p.path == mesh and p is not hair_part), None)
            if hair_part is None or rest is None:
                continue
            take, why = scalp_strands(character, hair_part, rest, sphere, frame, hair_parts)
            if take.any():
                _replace_part(character, rest, [_move_faces(rest, hair_part, take)])
                c = next(c for c in candidates if c.part == name)
                c.reason = f"{c.reason}, {why}"
                changed = True
        if not hair_parts:
            raise NoHairError(f"{character.source}: found no hair: the meshes named like hair are "
                                 + "; ".join(f"'{c.part}' ({c.reason})" for c in candidates if "geometry" in c.reason),
                                 cli_hint=("--hair", "name the hair meshes with --hair NAME"))
        if changed and len(head_points):
            sphere, how = refine_with_hair(character, skull, head_points, hair_parts, frame, pieces)
            method = f"{fitted_to_head}; {how}"
    warnings = []
    if FACE_TURN < facing.get("face_turn", 0.0) < 90.0:
        warnings.append(f"the face looks {facing['face_turn']:.0f} degrees away from the head frame's front "
                        f"{np.round(frame.forward, 3).tolist()} (its skin not covered by hair, on average): a head "
                        "turned in the file's rest pose (the frame keeps to the world's axes), so the thesis views do "
                        "not see it from the front, or hair over one side of the face; if the previews show the head "
                        "turned, give the views with --camera or turn the head in the file")
    scale = scale_problem(sphere.radius, character.meters_per_unit, character.format)
    if scale:
        warnings.append(scale)
    # head and hair together: front and back hair that touch only through the head are one character's
    groups = apart(list({id(p): p for p in head_parts + hair_parts}.values()))
    if len(groups) > 1:
        warnings.append("the head and hair meshes lie in " + str(len(groups))
                        + " places apart (" + "; ".join(", ".join(f"'{n}'" for n in g) for g in groups)
                        + "): two characters in one file? kirikomi fits one head per file, here over all of them; "
                        "process each character on its own, or pick one with --head and --hair")
    return FitResult(head_parts=[p.name for p in head_parts], hair_parts=[p.name for p in hair_parts],
                     sphere=sphere, frame=frame, method=method, candidates=candidates, dropped_vertices=dropped,
                     occluders=occluders, frame_note=frame_note, warnings=warnings)


#: a head's sphere is about 0.1 m in radius (a person's, an anime character's, a chibi's a little more); outside
#: these radii in metres the file's scale is most likely wrong: a glTF exported in centimetres or millimetres (glTF
#: is in metres), a USD layer whose metersPerUnit does not say its unit. A giant or a figurine can be meant
HEAD_RADIUS_M = 0.1
PLAUSIBLE_HEAD_RADIUS_M = (0.015, 1.5)
_UNITS = {0.01: "centimetres", 0.001: "millimetres", 1.0: "metres"}


def scale_problem(radius: float, meters_per_unit: float, file_format: str = "") -> str:
    """Why the head's sphere (``radius`` in the file's units, ``meters_per_unit`` of them) looks the wrong size
    for a character's head, naming the likely scale factor and its cause for the format; "" when it looks right
    (see :data:`PLAUSIBLE_HEAD_RADIUS_M`). The setup works at any scale: this is for the engines and DCCs
    downstream."""
    metres = radius * meters_per_unit
    low, high = PLAUSIBLE_HEAD_RADIUS_M
    if not np.isfinite(metres) or metres <= 0 or low <= metres <= high:
        return ""
    factor = 10.0 ** round(float(np.log10(metres / HEAD_RADIUS_M)))
    looks_in = _UNITS.get(round(meters_per_unit / factor, 6))  # the unit the geometry's numbers look like
    if file_format in ("gltf", "vrm0", "vrm1") and looks_in in ("centimetres", "millimetres"):
        how = f"exported in {looks_in} while glTF is in metres?"
    elif file_format == "usd" and looks_in:
        how = (f"the geometry looks like {looks_in}: metersPerUnit should be {meters_per_unit / factor:g}"
               + (", and 0.01 is USD's value when the layer does not set it" if meters_per_unit == 0.01 else "")
               + "?")
    else:
        how = "a scale applied at export?"
    size = f"{factor:g}x too large" if factor > 1 else f"{1 / factor:g}x too small"
    return (f"the head's sphere has a radius of {metres:.3g} m ({radius:.4g} units of {meters_per_unit:g} m), "
            f"where a character's head has a radius of about {HEAD_RADIUS_M:g} m: the file looks {size} ({how}); "
            "kirikomi's setup works at any scale, but engines and DCCs will show the character at this size")


def apart(parts: list[MeshPart]) -> list[list[str]]:
    """The names of ``parts`` in groups that lie apart: parts whose bounds, each grown by a quarter of the
    larger one's diagonal, do not touch are in different groups (one group for the pieces of one head or one
    head of hair; two for two characters side by side).

    The pairs are tested at once (:func:`touching_groups`).
    """
    kept = [p for p in parts if len(p.faces)]
    names = [p.name for p in kept]
    if not kept:
        return []
    lo = np.array([p.used_vertices.min(axis=0) for p in kept])
    hi = np.array([p.used_vertices.max(axis=0) for p in kept])
    diagonal = np.linalg.norm(hi - lo, axis=1)
    label = touching_groups(lo, hi, lambda r0, r1: 0.25 * np.maximum(diagonal[r0:r1, None], diagonal[None, :]))
    out: dict[int, list[str]] = {}
    for k, name in enumerate(names):
        out.setdefault(int(label[k]), []).append(name)
    return list(out.values())


def surface_points(part: MeshPart) -> np.ndarray:
    """A part's used vertices and triangle centroids, shape (N, 3), float64, world space, rest pose: its
    surface sampled well enough for coarse direction tests even where the mesh is low-poly."""
    if len(part.faces) == 0:
        return np.zeros((0, 3))
    return np.concatenate([part.used_vertices, part.rest[part.faces].mean(axis=1)])


def head_skin(head_names: list[str], candidates: list[Candidate]) -> set[str]:
    """The meshes whose skin is the head's own, which shows where the face looks (:func:`frame_against_geometry`):
    ``head_names``, or where none are given (a layer stores none) the meshes the candidates call head, and the
    meshes they call face."""
    return (set(head_names) or {c.part for c in candidates if c.role == "head"}) | {
        c.part for c in candidates if c.role == "face"}


def other_heads(character: Character, candidates: list[Candidate] | None, own: set[str], sphere: Sphere) -> np.ndarray:
    """Centres (K, 3), world space, of the meshes the candidates call head that are not ``own`` and look like
    another character's head: a head's size (at most :data:`OTHER_HEAD_SIZE` radii across: a head exported
    with its neck and shoulders is this body), centred more than :data:`OTHER_HEAD_APART` radii from
    ``sphere``'s centre and with no vertex within 2 radii of it (a second mesh of this head)."""
    names = {c.part for c in candidates or () if c.role == "head"} - own
    centres = []
    for part in character.parts:
        if part.name in names and len(part.faces):
            pts = part.used_vertices
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            centre = 0.5 * (lo + hi)
            if not (np.all(np.isfinite(centre)) and float(np.max(hi - lo)) <= OTHER_HEAD_SIZE * sphere.radius):
                continue
            nearest = float(np.linalg.norm(pts - sphere.center, axis=1).min())
            if np.linalg.norm(centre - sphere.center) > OTHER_HEAD_APART * sphere.radius and \
                    nearest > 2.0 * sphere.radius:
                centres.append(centre)
    return np.array(centres).reshape(-1, 3)


def nearer_this_head(points: np.ndarray, centre: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(N,) bool: ``points`` (N, 3) no farther from ``centre`` (3,) than from every one of ``others`` (K, 3)."""
    if not len(others) or not len(points):
        return np.ones(len(points), dtype=bool)
    own = np.linalg.norm(points - centre, axis=1)
    nearest_other = np.min(np.linalg.norm(points[:, None, :] - others[None, :, :], axis=2), axis=1)
    return own <= nearest_other


def frame_against_geometry(character: Character, frame: HeadFrame, sphere: Sphere, hair_names: set[str],
                           skin_names: set[str] | None = None, report: dict | None = None,
                           candidates: list[Candidate] | None = None) -> tuple[HeadFrame, str]:
    """:func:`~kirikomi_assets.orientation.checked_frame` for ``character`` with the parts ``hair_names`` as
    its hair: the head frame the geometry supports, and why it differs from ``frame`` ("" when it does not).

    ``skin_names``: the head's own parts (head and face meshes), whose skin shows where the face is; None or
    none of them present: every part that is not hair (a bowing body's nape and neck then show skin at the
    back of the head as well). ``candidates``: the detector's view of the meshes; where it names other heads
    (other characters), surfaces nearer one of them than this head are theirs, not this body."""
    from .orientation import BODY_DISTANCE, checked_frame

    hair = [surface_points(p) for p in character.parts if p.name in hair_names]
    hair_pts = np.concatenate(hair) if hair else np.zeros((0, 3))
    # this head's own body: another character beside it is no body below it, nor skin round it
    reach = np.stack([sphere.center - sphere.radius, sphere.center + sphere.radius])
    if len(hair_pts) and np.isfinite(hair_pts).all():
        reach = np.stack([np.minimum(reach[0], hair_pts.min(axis=0)), np.maximum(reach[1], hair_pts.max(axis=0))])
    others = attached_parts([p for p in character.parts if p.name not in hair_names and len(p.faces)],
                            reach[0], reach[1], TOUCH_MARGIN * 2.0 * sphere.radius)
    # every other part's triangles, gathered once: their centroids sample the skin and weigh the body
    tri = np.concatenate([p.rest[p.faces] for p in others]) if others else np.zeros((0, 3, 3))
    heads = other_heads(character, candidates, skin_names or set(), sphere)
    if len(heads):  # characters hand in hand touch: their bodies join this one's, and "down" turns sideways
        with np.errstate(invalid="ignore", over="ignore"):
            tri = tri[nearer_this_head(tri.mean(axis=1), sphere.center, heads)]
    centroids = tri.mean(axis=1)
    head = [p for p in others if p.name in (skin_names or ())]
    skin = (np.concatenate([surface_points(p) for p in head]) if head
            else np.concatenate([*(p.used_vertices for p in others), centroids]))
    if not head and len(heads):
        with np.errstate(invalid="ignore", over="ignore"):
            skin = skin[nearer_this_head(skin, sphere.center, heads)]
    skin = skin[np.all(np.isfinite(skin), axis=1)]
    hair_pts = hair_pts[np.all(np.isfinite(hair_pts), axis=1)]
    # the body by its surface: triangle centroids weighted by area (a densely meshed accessory counts its size)
    with np.errstate(invalid="ignore", over="ignore"):
        areas = triangle_areas(tri)
        far = np.all(np.isfinite(centroids), axis=1) & np.isfinite(areas)
        far &= np.linalg.norm(centroids - sphere.center, axis=1) > BODY_DISTANCE * sphere.radius
    centroids, areas = centroids[far], areas[far]
    if len(areas):
        # a stray giant triangle (a vertex flung far off) would outweigh the body: strays as the fit drops them
        # (beyond 3x the median distance) are left out, and a triangle counts at most 5 typical ones
        distance = np.linalg.norm(centroids - sphere.center, axis=1)
        kept = distance <= STRAY_FACTOR * median(distance)
        centroids, areas = centroids[kept], np.minimum(areas[kept], 5.0 * median(areas[kept]))
    return checked_frame(frame, sphere.center, sphere.radius, hair_pts, skin, centroids, areas, report)



def _near_head(part: MeshPart, hair_bounds: tuple[np.ndarray, np.ndarray]) -> bool:
    """Whether a part's bounds overlap the hair's (``(lo, hi)``, world space): only those can cover it."""
    if len(part.faces) == 0:
        return False
    pts = part.rest[part.faces].reshape(-1, 3)
    return bool(np.all(pts.min(axis=0) <= hair_bounds[1]) and np.all(pts.max(axis=0) >= hair_bounds[0]))
