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

import re
from dataclasses import dataclass, field

import numpy as np

from . import plugins
from .character import Character, MeshPart
from .errors import DetectionError
from .setup import HeadFrame, Sphere

STRAY_FACTOR = 3.0

HAIR_WORDS = {"hair", "hairs", "kami", "髪", "bangs", "fringe", "ponytail", "twintail", "twintails", "ahoge",
              "maegami", "ushirogami", "yokogami", "sidehair", "backhair", "fronthair"}
#: words that make a hair-looking name something else (facial hair, head coverings)
NOT_HAIR_WORDS = {"brow", "brows", "eyebrow", "eyebrows", "mayu", "lash", "lashes", "eyelash", "eyelashes",
                  "beard", "mustache", "moustache", "hat", "cap", "helmet", "hood", "hoodie", "crown", "tiara",
                  "clip", "pin", "hairpin", "hairclip", "ribbon", "bow", "scarf", "veil"}
HEAD_WORDS = {"head", "atama", "頭"}
FACE_WORDS = {"face", "kao", "顔"}


def name_words(name: str) -> list[str]:
    """Whole words of a name: splits camelCase, ``_``, ``-``, ``:``, ``.``, digits and spaces; lower-case."""
    text = re.sub(r"([a-z])([A-Z])", r"\1 \2", name)
    text = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1 \2", text)
    parts = re.split(r"[\s_\-:.|/0-9()\[\]]+", text)
    words = []
    for p in parts:
        if not p:
            continue
        # CJK characters are words of their own
        words.extend(re.findall(r"[\u3040-\u30ff\u4e00-\u9fff]|[^\u3040-\u30ff\u4e00-\u9fff]+", p.lower()))
    return words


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
    """

    head_parts: list[str]
    hair_parts: list[str]
    sphere: Sphere
    frame: HeadFrame
    method: str
    candidates: list[Candidate] = field(default_factory=list)
    dropped_vertices: int = 0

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
        raise DetectionError(f"{character.source}: found no hair (meshes: "
                             + ", ".join(c.part for c in candidates)
                             + "); name the hair meshes with --hair NAME")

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
    if head_parts:
        sphere, dropped = fit_sphere_to_head(_points(head_parts), frame)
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
    return FitResult(head_parts=[p.name for p in head_parts], hair_parts=[p.name for p in hair_parts],
                     sphere=sphere, frame=frame, method=method, candidates=candidates, dropped_vertices=dropped)
