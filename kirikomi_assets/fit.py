"""Finding the head and the hair, and fitting the highlight sphere to the head.

Detection is pluggable (entry-point group ``kirikomi_assets.detectors``): a detector looks at a
character and returns one :class:`Candidate` per mesh with a role and a reason. The built-in
``names`` detector matches mesh and material names by whole words, so ``HairBack`` and ``kami`` are
hair while ``Eyebrow_hair`` and ``HairHat`` are not.

Fit (the thesis lets the user place the sphere by hand; we fit it, and ``--set`` can override):
the head's vertices are taken in the head frame (G, A, B); strays farther than
``STRAY_FACTOR`` x the median distance from the median point are dropped; the radius is the larger
horizontal half-extent (along B and G), which a neck or long hair below the head cannot change; the
centre is horizontally mid-box and one radius below the top of the head along A.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import plugins
from .character import Character, MeshPart
from .errors import DetectionError
from .geometry import sample_nearest
from .naming import FACE_WORDS, HAIR_WORDS, HEAD_WORDS, NOT_HAIR_WORDS, name_words
from .setup import HeadFrame, Sphere

STRAY_FACTOR = 3.0

@dataclass
class Candidate:
    """One mesh as a detector saw it."""

    part: str
    role: str  # "head", "hair", "face" or "other"
    taken: bool
    reason: str


class NameDetector:
    """Roles from whole words in the mesh name and its material's name."""

    name = "names"

    def classify(self, character: Character) -> list[Candidate]:
        out = []
        for part in character.parts:
            if part.split_reason:
                out.append(Candidate(part.name, "hair", True, part.split_reason))
                continue
            material = character.material_name(part)
            words = set(name_words(part.name)) | set(name_words(material))
            label = f"mesh '{part.name}'" + (f" / material '{material}'" if material else "")
            hair = words & HAIR_WORDS
            blocked = words & NOT_HAIR_WORDS
            if hair and blocked:
                out.append(Candidate(part.name, "other", False,
                                     f"{label}: has hair word '{sorted(hair)[0]}' but also '{sorted(blocked)[0]}' "
                                     "(facial hair or a head covering), not hair"))
            elif hair:
                out.append(Candidate(part.name, "hair", True, f"{label}: whole word '{sorted(hair)[0]}'"))
            elif words & HEAD_WORDS:
                out.append(Candidate(part.name, "head", True, f"{label}: whole word 'head'"))
            elif words & FACE_WORDS:
                out.append(Candidate(part.name, "face", True, f"{label}: whole word 'face'"))
            else:
                out.append(Candidate(part.name, "other", False, f"{label}: no head or hair word"))
        return out


def hair_joints(character: Character) -> dict[int, str]:
    """Joints that move hair: joint index -> why (its name, or its VRM spring-bone group's name)."""
    out: dict[int, str] = {}
    for k, j in enumerate(character.joints):
        words = set(name_words(j.name))
        group_words = set(name_words(j.spring_group))
        if words & HAIR_WORDS and not words & NOT_HAIR_WORDS:
            out[k] = f"joint '{j.name}'"
        elif group_words & HAIR_WORDS and not group_words & NOT_HAIR_WORDS:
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
    seeds = np.unique(np.round(np.concatenate(seed_list), 3), axis=0) if seed_list else None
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
        out[k] = up == head and not (set(name_words(j.name)) & NOT_HAIR_WORDS)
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
        band_color: how the band colour was chosen (set by ``pipeline.build_setup``; see ``band_color``).
    """

    head_parts: list[str]
    hair_parts: list[str]
    sphere: Sphere
    frame: HeadFrame
    method: str
    candidates: list[Candidate] = field(default_factory=list)
    dropped_vertices: int = 0
    band_color: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "head_parts": self.head_parts,
            "hair_parts": self.hair_parts,
            "sphere": {"center": self.sphere.center.tolist(), "radius": self.sphere.radius},
            "head_frame": {"up": self.frame.up.tolist(), "forward": self.frame.forward.tolist()},
            "method": self.method,
            "dropped_vertices": self.dropped_vertices,
            "candidates": [c.__dict__ for c in self.candidates],
        }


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
    median = np.median(points, axis=0)
    dist = np.linalg.norm(points - median, axis=1)
    keep = dist <= STRAY_FACTOR * max(float(np.median(dist)), 1e-300)
    kept = points[keep]
    basis = np.stack([frame.side, frame.up, frame.forward])  # rows: G, A, B
    q = (kept - median) @ basis.T
    lo, hi = q.min(axis=0), q.max(axis=0)
    radius = 0.5 * max(hi[0] - lo[0], hi[2] - lo[2])
    if not radius > 0:
        raise DetectionError("the head vertices have no horizontal extent; cannot fit a sphere")
    local = np.array([(lo[0] + hi[0]) / 2, hi[1] - radius, (lo[2] + hi[2]) / 2])
    center = median + local @ basis
    center[np.abs(center) < 1e-12 * radius] = 0.0  # symmetric heads: print 0, not -4e-34
    return Sphere(center=center, radius=float(radius)), int((~keep).sum())


def scalp_points(character: Character, hair_parts: list[MeshPart], skull: Sphere, frame: HeadFrame) -> np.ndarray:
    """Hair vertices that lie on the skull (the scalp), shape (N, 3), world space, rest pose.

    The vertices within 1.3 skull radii of the skull's centre and not more than half a radius below it,
    and, for skinned hair, those whose dominant joint is the head joint or one below it that is not a hair
    joint (buns, tails and bangs on their own joints hang off the head).
    """
    under_head = _joints_following_head(character)
    hair_joint = np.zeros(len(character.joints) + 1, dtype=bool)
    hair_joint[list(hair_joints(character))] = True
    out = []
    for part in hair_parts:
        used = np.unique(part.faces)
        pts = part.rest[used]
        rel = pts - skull.center
        near = (np.linalg.norm(rel, axis=1) <= 1.3 * skull.radius) & (rel @ frame.up >= -0.5 * skull.radius)
        if part.skin_joints is not None and under_head is not None:
            dom = part.skin_joints[used, part.skin_weights[used].argmax(axis=1)]
            near |= under_head[dom] & ~hair_joint[dom]
        out.append(pts[near])
    return np.concatenate(out) if out else np.zeros((0, 3))


def refine_with_hair(character: Character, skull: Sphere, head_points: np.ndarray, hair_parts: list[MeshPart],
                     frame: HeadFrame) -> tuple[Sphere, str]:
    """Refit the sphere to the head together with the scalp hair it wears, so the band reaches the hair's
    silhouette (the thesis sizes the sphere like the head as drawn, hair included).

    The union of the head vertices and :func:`scalp_points` goes through :func:`fit_sphere_to_head`;
    the result is taken when it is at least the skull's size and at most 2.5 times it.
    """
    scalp = scalp_points(character, hair_parts, skull, frame)
    if len(scalp) < 4:
        return skull, "no scalp hair to refine with"
    sphere, _ = fit_sphere_to_head(np.concatenate([head_points, scalp]), frame)
    ratio = sphere.radius / skull.radius
    if not 1.0 <= ratio <= 2.5:
        return skull, f"kept the head's sphere (with the scalp hair it would be x{ratio:.2f})"
    return sphere, f"grown to head + scalp hair ({len(scalp)} hair vertices; radius x{ratio:.2f} of the head's)"


def _points(parts: list[MeshPart]) -> np.ndarray:
    return np.concatenate([p.used_vertices for p in parts]) if parts else np.zeros((0, 3))


def detect_and_fit(character: Character, *, head: str | None = None, hair: list[str] | None = None,
                   exclude: list[str] | None = None, detector: str = "names") -> FitResult:
    """Find head and hair on ``character`` and fit the sphere.

    Args:
        head: force the mesh to fit the sphere to (name or path).
        hair: force the hair meshes (names or paths).
        exclude: meshes never to treat as hair.
    Raises:
        DetectionError: no hair, or nothing to fit the sphere to.
    """
    candidates = plugins.load("detectors", detector)().classify(character)
    known = {n for p in character.parts for n in (p.name, p.path, p.usd_path)}
    asks_for_split = bool(hair) and any(h not in known for h in hair)  # e.g. --hair Face_hair from inspect
    if asks_for_split or (not hair and not any(c.role == "hair" and c.taken for c in candidates)):
        # no hair by name: hair may live inside another mesh, known only by its skin weights
        if split_hair_by_skin_weights(character):
            candidates = plugins.load("detectors", detector)().classify(character)
    exclude = set(exclude or [])
    by_name = {p.name: p for p in character.parts}
    for c in candidates:
        part = by_name[c.part]
        if exclude & {part.name, part.path, part.usd_path}:
            c.taken, c.role, c.reason = False, "other", f"excluded by --exclude ({c.reason})"
        elif c.role == "hair" and len(part.faces) == 0:
            c.taken, c.reason = False, f"{c.reason}; but it has no triangles"

    if hair:
        hair_parts = [character.part(h) for h in hair]
        for c in candidates:
            if c.part in {p.name for p in hair_parts}:
                c.role, c.taken, c.reason = "hair", True, "chosen with --hair"
            elif c.role == "hair":
                c.taken, c.reason = False, f"{c.reason}; not among --hair"
    else:
        hair_parts = [by_name[c.part] for c in candidates if c.role == "hair" and c.taken]
    if not hair_parts:
        raise DetectionError(f"{character.source}: found no hair (meshes: " + ", ".join(c.part for c in candidates)
                             + ")", cli_hint=("--hair", "name the hair meshes with --hair NAME"))

    frame = HeadFrame(up=character.head_hint.up, forward=character.head_hint.forward)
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
    for c in candidates:
        if c.role in ("head", "face") and c.part not in {p.name for p in head_parts}:
            c.taken = False
    head_points = _points(head_parts)
    if head_parts:
        sphere, dropped = fit_sphere_to_head(head_points, frame)
        method += " (horizontal half-extent as radius, top of the head minus one radius as centre)"
    else:
        # no head mesh: the hair above the head joint (or above the hair's median) outlines the skull
        pts = _points(hair_parts)
        ref = character.head_hint.joint_position
        height = (pts - (ref if ref is not None else np.median(pts, axis=0))) @ frame.up
        above = pts[height >= 0]
        sphere, dropped = fit_sphere_to_head(above if len(above) >= 4 else pts, frame)
        method = ("no head mesh; fitted to the hair above the head joint"
                  if ref is not None else "no head mesh or joint; fitted to the upper half of the hair")
    if dropped:
        method += f"; ignored {dropped} stray vertices"
    if head_parts:
        sphere, how = refine_with_hair(character, sphere, head_points, hair_parts, frame)
        method += f"; {how}"
    return FitResult(head_parts=[p.name for p in head_parts], hair_parts=[p.name for p in hair_parts],
                     sphere=sphere, frame=frame, method=method, candidates=candidates, dropped_vertices=dropped)
