"""The in-memory character every loader produces and every step consumes.

Coordinates: all positions are in the **source asset's own world space and units** at rest pose
(node / xform transforms applied). Nothing is rescaled or re-oriented, so what we report (sphere
centre, radius) can be used directly in the source file. The asset's up axis is carried as
``Character.world_up`` and plays the thesis's ``Y``.

UVs: stored in **image convention** — u to the right, v downwards, (0, 0) the top-left texel of the
texture (glTF's convention). USD ``st`` (v up) is converted on load and back on write.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError
from .geometry import area_weighted_mean, distinct_indices


@dataclass
class Material:
    """A surface material as far as the preview needs it.

    Attributes:
        name: material name in the source (glTF material name or USD prim path).
        base_color: linear RGB, shape (3,), float.
        texture: base colour texture, shape (H, W, 3), float32, linear RGB, row 0 = v 0, or None.
    """

    name: str
    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    texture: np.ndarray | None = None


#: a vertex colour within this of white (every channel, linear) changes nothing; one whose colours spread
#: farther than this from their mean over a mesh previews visibly flat as that mean (worth a word)
TINT_TOLERANCE = 0.02


def mean_tint(vertices: np.ndarray, faces: np.ndarray, per_triangle: np.ndarray,
              spread: np.ndarray | None = None) -> tuple[np.ndarray, bool] | None:
    """A mesh's vertex colour as the previews take it: (its area-weighted mean, shape (3,), linear RGB clipped to
    0..1; whether the colours vary over the mesh), or None when it is white (or the mesh has no area).

    Args:
        vertices: shape (V, 3), any one space; faces: shape (F, 3); per_triangle: shape (F, 3), each triangle's
            colour; spread: the colours whose distance from the mean says whether they vary (default
            ``per_triangle``; glTF's per-vertex ones).
    """
    per_triangle = np.clip(per_triangle, 0.0, 1.0)  # a colour is 0..1: HDR or un-normalized values tint past white
    mean = area_weighted_mean(vertices, faces, per_triangle)
    if mean is None or float(np.abs(mean - 1.0).max()) <= TINT_TOLERANCE:
        return None
    samples = per_triangle if spread is None else np.clip(spread, 0.0, 1.0)
    return mean, float(np.abs(samples - mean).max()) > TINT_TOLERANCE


def tint_summary(tints: list[tuple[str, np.ndarray]]) -> str:
    """``where sRGB r,g,b; ...`` of the first three (where, mean colour) pairs, and how many more, for a warning."""
    from .band_color import srgb8

    more = f" and {len(tints) - 3} more" if len(tints) > 3 else ""
    return "; ".join(f"{where} sRGB {srgb8(colour)}" for where, colour in tints[:3]) + more


def tinted(materials: list[Material], index: int | None, tint, unbound_name: str = "vertex colours") -> int:
    """The index in ``materials`` of material ``index`` with its base colour multiplied by ``tint`` (shape (3,),
    linear RGB: a mesh's mean vertex colour), appended once per material and tint. The name stays the
    material's, which detection reads. Without a material (None or -1) the colour is ``tint`` itself (glTF's
    default material is white; USD's displayColor is the colour), named ``unbound_name``."""
    base = materials[index] if index is not None and 0 <= index < len(materials) else None
    colour = tuple(float(c) * float(t) for c, t in
                   zip(base.base_color if base else (1.0, 1.0, 1.0), np.asarray(tint).reshape(3), strict=True))
    wanted = Material(base.name if base else unbound_name, colour, base.texture if base else None)
    for k, m in enumerate(materials):
        if m.name == wanted.name and m.texture is wanted.texture and np.allclose(m.base_color, colour, atol=1e-6):
            return k
    materials.append(wanted)
    return len(materials) - 1


@dataclass
class Joint:
    """A skeleton joint (glTF skin joint / node, VRM bone).

    Attributes:
        name: node name.
        node: glTF node index (or -1).
        parent: index into ``Character.joints`` or -1.
        spring_group: name of the VRM spring-bone group the joint (or an ancestor) belongs to, or "".
        rest: shape (4, 4), float64, world matrix at rest (column vectors).
        posed: shape (4, 4), float64, world matrix at the evaluated time (== rest when static).
    """

    name: str
    node: int = -1
    parent: int = -1
    spring_group: str = ""
    rest: np.ndarray = field(default_factory=lambda: np.eye(4))
    posed: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass
class MeshPart:
    """One triangle mesh of the character (a glTF primitive or a USD Mesh prim).

    Attributes:
        name: readable name (glTF node/mesh name or USD prim name), used for detection.
        mesh_name: the glTF mesh's own name where it differs from ``name`` (a node called ``Object_3`` drawing
            a mesh called ``Hair``), else "": detection reads its words too, and ``--hair``/``--head`` take it.
        path: where it lives in the source: a USD prim path, or ``/node/.../mesh[prim]`` for glTF.
        vertices: shape (V, 3), float64, world space of the source asset.
        faces: shape (F, 3), int32 or int64, indices into ``vertices``, counter-clockwise.
        uvs: shape (V, 2), float64, image-convention UV, or None when the source has none.
        normals: shape (V, 3), float64, world space, unit, or None (then computed from faces).
        material: index into ``Character.materials`` or -1.
        usd_path: prim path of this part in USD (the source's, or the converted geometry's).
        corner_index: shape (F, 3), int64, index of each triangle corner into the source's
            face-varying corner list (USD faceVertexIndices order), or None when the source's
            corners are the triangles themselves (glTF). Lets us write a face-varying primvar back.
        corner_count: number of corners in the source mesh (len of faceVertexIndices), or 0.
        extra_uvs: other UV sets by primvar name (e.g. ``kirikomi:st``), each (V, 2), image convention.
        rest_vertices: shape (V, 3), float64, world space at rest pose; the fit and the unwrap use
            these, so a posed frame gets the same sphere (moved with the head) and the same UVs.
            None means the same as ``vertices`` (a static scene).
        skin_joints: shape (V, K), int64, indices into ``Character.joints``, or None.
        skin_weights: shape (V, K), float64, or None.
        gltf_primitive: (mesh index, primitive index) in the glTF source, or None.
        split_reason: why this part was split out of another (hair found by skin weights), or "".
        source_faces: shape (F,), int64, index of each triangle in the source primitive's triangle list
            (kept through splits, unwraps and dropped degenerate triangles), or None for "0..F-1".
        unwrap_vmapping: after an xatlas unwrap, shape (V',), int64: the source vertex of each vertex.
        usd_mesh_path: the USD Mesh prim holding this part's points and primvars when ``usd_path`` is a
            GeomSubset of it, or when the part was split out of it; "" when they are the same prim.
        polygons: shape (F,), int64, the source polygon (USD face index) each triangle came from, or None
            where the triangles are the source's own faces (glTF). A part split out of a USD mesh is written
            back as a GeomSubset of these polygons.
    """

    name: str
    path: str
    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None = None
    normals: np.ndarray | None = None
    material: int = -1
    mesh_name: str = ""
    usd_path: str = ""
    corner_index: np.ndarray | None = None
    corner_count: int = 0
    extra_uvs: dict[str, np.ndarray] = field(default_factory=dict)
    rest_vertices: np.ndarray | None = None
    skin_joints: np.ndarray | None = None
    skin_weights: np.ndarray | None = None
    gltf_primitive: tuple[int, int] | None = None
    split_reason: str = ""
    source_faces: np.ndarray | None = None
    unwrap_vmapping: np.ndarray | None = None
    usd_mesh_path: str = ""
    polygons: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.uvs is not None:
            self.uvs = np.asarray(self.uvs, dtype=np.float64).reshape(-1, 2)
            if len(self.uvs) != len(self.vertices):
                raise ParameterError(f"mesh '{self.path}': {len(self.uvs)} UVs for {len(self.vertices)} vertices")
        if self.normals is not None:
            self.normals = np.asarray(self.normals, dtype=np.float64).reshape(-1, 3)
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ParameterError(f"mesh '{self.path}': face index out of range [0, {len(self.vertices)})")

    @property
    def rest(self) -> np.ndarray:
        """Rest-pose vertices, shape (V, 3), float64, world space."""
        return self.vertices if self.rest_vertices is None else self.rest_vertices

    @property
    def used_vertices(self) -> np.ndarray:
        """Rest vertices referenced by faces, shape (U, 3): a shared vertex buffer must not inflate bounds."""
        if len(self.faces) == 0:
            return self.vertices[:0]
        return self.rest[distinct_indices(self.faces, len(self.rest))]

    def triangle_ids(self) -> np.ndarray:
        """``source_faces`` or 0..F-1, shape (F,), int64."""
        return self.source_faces if self.source_faces is not None else np.arange(len(self.faces))

    def subset(self, face_mask: np.ndarray, name: str, path: str) -> MeshPart:
        """A new part with the faces where ``face_mask`` (F,) is true, sharing this part's vertex data."""
        return MeshPart(source_faces=self.triangle_ids()[face_mask], name=name, path=path, vertices=self.vertices,
                        faces=self.faces[face_mask], uvs=self.uvs,
                        normals=self.normals, material=self.material, mesh_name=self.mesh_name, usd_path="",
                        corner_index=None if self.corner_index is None else self.corner_index[face_mask],
                        corner_count=self.corner_count, extra_uvs=dict(self.extra_uvs),
                        rest_vertices=self.rest_vertices, skin_joints=self.skin_joints,
                        skin_weights=self.skin_weights, gltf_primitive=self.gltf_primitive,
                        usd_mesh_path=self.usd_mesh_path or self.usd_path,
                        polygons=None if self.polygons is None else self.polygons[face_mask])

    def vertex_normals(self) -> np.ndarray:
        """Unit vertex normals, shape (V, 3), float64, world space (area-weighted when not given); read-only.

        Kept with the part for the arrays it was computed from (``process`` asks for them three times: the
        placement's scene, the previews' scene and the USD writer); new vertices, faces or normals compute anew.
        Give a part new arrays rather than changing its arrays in place, which the kept normals would not see.
        """
        key = (self.vertices, self.faces, self.normals)
        kept = self.__dict__.get("_vertex_normals")
        if kept is not None and all(a is b for a, b in zip(kept[0], key, strict=True)):
            return kept[1]
        normals = self._computed_normals()
        normals.flags.writeable = False
        self.__dict__["_vertex_normals"] = (key, normals)
        return normals

    def __getstate__(self) -> dict:
        """Pickles and copies leave the kept normals out (a copy computes its own, read-only again)."""
        state = dict(self.__dict__)
        state.pop("_vertex_normals", None)
        return state

    def _computed_normals(self) -> np.ndarray:
        if self.normals is not None and len(self.normals) == len(self.vertices):
            n = self.normals.copy()
        else:
            tri = self.vertices[self.faces]
            face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            # each vertex sums the face normals of its corners: bincount is ~7x faster than np.add.at, and over
            # the corners column by column it adds in np.add.at's order (corner 0 of every face, then 1, then 2)
            corners = self.faces.T.reshape(-1)
            count = len(self.vertices)
            n = np.stack([np.bincount(corners, weights=np.tile(face_n[:, c], 3), minlength=count)
                          for c in range(3)], axis=1) if len(corners) else np.zeros_like(self.vertices)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


@dataclass
class HeadHint:
    """What the source says about the head, before any fitting.

    Attributes:
        joint_position: the head joint / bone position at rest, shape (3,), world space, or None.
        joint_name: its node or prim name.
        joint_reason: how the joint was found (VRM humanoid bone, rig name ...).
        joint_node: its glTF node index, or -1.
        motion: shape (4, 4), float64: the head joint's posed world matrix times its rest inverse,
            which carries the rest-pose sphere and head frame to the evaluated time (identity if static).
        up: head-up A from the source conventions, shape (3,), world space.
        forward: facing B from the source conventions, shape (3,), world space.
    """

    joint_position: np.ndarray | None = None
    joint_name: str = ""
    joint_reason: str = ""
    joint_node: int = -1
    motion: np.ndarray = field(default_factory=lambda: np.eye(4))
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    forward: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))


@dataclass
class Character:
    """A loaded character asset.

    Attributes:
        source: path of the file it came from.
        format: loader name (``gltf``, ``usd``).
        parts: the triangle meshes.
        materials: materials referenced by ``MeshPart.material``.
        world_up: the asset's up axis, shape (3,), world space (the thesis's Y).
        meters_per_unit: length of one world unit in metres (1 for glTF).
        head_hint: head joint and facing from the source conventions.
        joints: skeleton joints (glTF skins / VRM bones), for detection and posing.
        time: the time (seconds) the geometry was evaluated at, or None for the rest pose.
        usd_root: the prim path a USD layer should reference (USD sources), or "".
        warnings: things a user should know that did not stop the load (the CLI prints them).
        stored_sphere: the sphere a kirikomi layer stores, as (centre, shape (3,), float64, world space; radius),
            read with its stage (authored, well-formed values only); None for any other asset.
        usd_instances: USD prim paths of the instanceable prims whose meshes were read (through their instance
            proxies): a layer applying kirikomi's schema to hair under one de-instances it (``instanceable =
            false``), as opinions under an instance are not composed.
    """

    source: str
    format: str
    parts: list[MeshPart]
    materials: list[Material]
    world_up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    meters_per_unit: float = 1.0
    head_hint: HeadHint = field(default_factory=HeadHint)
    usd_root: str = ""
    warnings: list[str] = field(default_factory=list)
    joints: list[Joint] = field(default_factory=list)
    time: float | None = None
    stored_sphere: tuple[np.ndarray, float] | None = None
    usd_instances: list[str] = field(default_factory=list)

    def material_name(self, part: MeshPart) -> str:
        return self.materials[part.material].name if 0 <= part.material < len(self.materials) else ""

    def part(self, name_or_path: str) -> MeshPart:
        return self.parts_named(name_or_path)[0]

    def parts_named(self, name_or_path: str) -> list[MeshPart]:
        """The part of that name, path or USD path; else every part drawing a glTF mesh of that name (a mesh
        of several primitives, or one several nodes draw). Raises ParameterError naming the meshes when none."""
        for p in self.parts:
            if name_or_path in (p.name, p.path, p.usd_path):
                return [p]
        drawn = [p for p in self.parts if p.mesh_name and name_or_path == p.mesh_name]
        if drawn:
            return drawn
        raise ParameterError(f"{self.source}: no mesh named '{name_or_path}'; meshes: "
                             + ", ".join(p.name for p in self.parts))

    @property
    def face_count(self) -> int:
        return int(sum(len(p.faces) for p in self.parts))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of every used rest vertex, two arrays of shape (3,), world space."""
        pts = [p.used_vertices for p in self.parts if len(p.faces)]
        if not pts:
            raise ParameterError(f"{self.source}: the character has no triangles")
        allv = np.concatenate(pts)
        return allv.min(axis=0), allv.max(axis=0)


#: positions farther from the origin than this are refused: products of such coordinates (areas, distances
#: squared) overflow float64, and nothing real is modelled there
MAX_COORDINATE = 1e30


def _cleared(rows: np.ndarray | None, broken: np.ndarray) -> np.ndarray | None:
    """Per-vertex ``rows`` (V, C) with the ``broken`` (V,) rows set to 0, as a new array (None stays None)."""
    return rows if rows is None or len(rows) != len(broken) else np.where(broken[:, None], 0.0, rows)


def _drop_faces(part: MeshPart, drop: np.ndarray) -> None:
    """Remove the triangles where ``drop`` (F,) bool is true, with what is kept per triangle."""
    part.source_faces = part.triangle_ids()[~drop]
    part.faces = part.faces[~drop]
    if part.corner_index is not None:
        part.corner_index = part.corner_index[~drop]
    if part.polygons is not None:
        part.polygons = part.polygons[~drop]


def check_geometry(character: Character) -> Character:
    """Drop triangles with non-finite corners, degenerate triangles and empty meshes, each with a warning; refuse
    coordinates too far out to measure.

    A vertex with a NaN or infinite position takes its triangles with it (an exporter's few broken vertices should
    not cost the whole character; a trial's one stray NaN vertex, used by no triangle, had fit and process refuse
    the file while inspect read it); the vertices no triangle uses then are set to 0, so that every later sum,
    bound and vertex buffer stays finite.

    Raises:
        InputError: a mesh has vertices beyond :data:`MAX_COORDINATE` (named in the message).
    """
    from .errors import InputError

    kept = []
    seen: dict[str, int] = {}
    renamed: list[str] = []
    for part in character.parts:
        if part.name in seen:  # glTF node names may repeat; detection and overrides go by name
            seen[part.name] += 1
            new = f"{part.name}_{seen[part.name]}"
            renamed.append(f"'{new}' ({part.path})")
            part.name = new
        seen.setdefault(part.name, 1)
        broken = ~np.isfinite(part.vertices).all(axis=1)
        if part.rest_vertices is not None:
            broken |= ~np.isfinite(part.rest_vertices).all(axis=1)
        if broken.any():
            touching = broken[part.faces].any(axis=1)  # (F,): no faces give an empty one
            if touching.any():
                character.warnings.append(f"mesh '{part.path}': skipped {int(touching.sum())} triangles with NaN or "
                                          f"infinite corner positions ({int(broken.sum())} such vertices)")
                _drop_faces(part, touching)
            # new arrays (parts may share them), and the broken rows' UVs and normals with them: a broken vertex's
            # NaN UV would otherwise cost the mesh all of its UVs below
            part.vertices, part.rest_vertices = _cleared(part.vertices, broken), _cleared(part.rest_vertices, broken)
            part.uvs, part.normals = _cleared(part.uvs, broken), _cleared(part.normals, broken)
            part.extra_uvs = {name: _cleared(rows, broken) for name, rows in part.extra_uvs.items()}
        used = part.used_vertices
        if len(used) and float(np.abs(used).max()) > MAX_COORDINATE:
            raise InputError(f"{character.source}: mesh '{part.path}' has vertices {float(np.abs(used).max()):.3g} "
                             f"units from the origin, beyond the {MAX_COORDINATE:g} kirikomi can measure (a broken "
                             "node scale or translation?)")
        if part.uvs is not None and not np.all(np.isfinite(part.uvs)):
            character.warnings.append(f"mesh '{part.path}': non-finite UVs ignored")
            part.uvs = None
        if len(part.faces):
            tri = part.vertices[part.faces]
            area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
            scale = float(np.ptp(used, axis=0).max()) if len(used) else 0.0
            degenerate = area2 <= (1e-12 * scale) ** 2
            if degenerate.any():
                character.warnings.append(f"mesh '{part.path}': skipped {int(degenerate.sum())} zero-area triangles")
                _drop_faces(part, degenerate)
        if len(part.faces) == 0:
            character.warnings.append(f"mesh '{part.path}': no triangles, skipped")
            continue
        kept.append(part)
    if renamed:  # one line for all (two characters of one rig repeat every name)
        more = f" and {len(renamed) - 4} more" if len(renamed) > 4 else ""
        character.warnings.append(f"{len(renamed)} mesh name{'s are' if len(renamed) > 1 else ' is'} used again, "
                                  f"renamed with a number: {', '.join(renamed[:4])}{more} (a mesh asked for by name "
                                  "goes by these)")
    character.parts = kept
    return character
