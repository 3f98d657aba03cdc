"""A procedural toon character: the built-in demo and the source of the test fixtures.

The hair is the thesis's test condition: a cap and many clumps whose surface is deliberately bumpy
(ridges and noise), so that a texture-painted band would turn saw-toothed on it. glTF conventions:
+Y up, the character faces +Z, metres (a 1.6 m tall figure, head radius about 0.1 m).

Meshes (one ``MeshPart`` each, named for the name-based detector):
``Head`` (skin), ``Face`` (eyes and mouth), ``Hair`` (cap + clumps, with UVs), ``Body`` (neck, torso).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .character import Character, HeadHint, Material, MeshPart

#: Head centre and radii (x = side, y = up, z = forward), metres.
HEAD_CENTER = np.array([0.0, 1.52, 0.0])
HEAD_RADII = np.array([0.092, 0.112, 0.100])


@dataclass(frozen=True)
class DemoOptions:
    """Options of :func:`generate_demo`.

    Attributes:
        seed: random seed; the same seed gives the same character, byte for byte.
        faces: approximate total triangle count (tessellation is scaled to reach it).
        long_hair: add clumps hanging well below the head (tests that the fit ignores them).
    """

    seed: int = 0
    faces: int = 20000
    long_hair: bool = True

    def __post_init__(self) -> None:
        import operator

        from .errors import ParameterError

        def whole(value) -> int | None:  # an int or a numpy integer (a seed from np.arange), never a bool
            if isinstance(value, bool | np.bool_):
                return None
            try:
                return operator.index(value)
            except TypeError:
                return None

        seed, faces = whole(self.seed), whole(self.faces)
        if seed is None or seed < 0:  # numpy's seeds
            raise ParameterError(f"demo option 'seed' must be a whole number >= 0, got {self.seed!r}")
        if faces is None or not 500 <= faces <= MAX_DEMO_FACES:
            raise ParameterError(f"demo option 'faces' must be a whole number in [500, {MAX_DEMO_FACES}], "
                                 f"got {self.faces!r}")
        object.__setattr__(self, "seed", seed)  # plain ints from here on (frozen: set through object)
        object.__setattr__(self, "faces", faces)


#: the largest demo character (the benches go to a million triangles)
MAX_DEMO_FACES = 4_000_000


def _grid_faces(rows: int, cols: int, offset: int = 0) -> np.ndarray:
    """Two CCW triangles per cell of a (rows+1) x (cols+1) vertex grid, row-major; shape (2*rows*cols, 3)."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    v00 = r * (cols + 1) + c
    v01 = v00 + 1
    v10 = v00 + cols + 1
    v11 = v10 + 1
    tris = np.stack([np.stack([v00, v10, v11], -1), np.stack([v00, v11, v01], -1)], axis=2)
    return tris.reshape(-1, 3) + offset


def _ellipsoid(center, radii, rows: int, cols: int, squash_chin: float = 0.0):
    """UV-sphere ellipsoid; vertices (rows+1)*(cols+1) x 3, faces CCW seen from outside."""
    lat = np.linspace(math.pi / 2, -math.pi / 2, rows + 1)[:, None]
    lon = np.linspace(0, 2 * math.pi, cols + 1)[None, :]
    x = np.cos(lat) * np.sin(lon)
    y = np.sin(lat) * np.ones_like(lon)
    z = np.cos(lat) * np.cos(lon)
    if squash_chin:
        # a narrower jaw towards the chin: pull the lower front inwards
        below = np.clip(-y, 0, 1)
        front = np.clip(z, 0, 1)
        x = x * (1 - squash_chin * below**1.5)
        z = z * (1 - 0.5 * squash_chin * below**2 * (1 - front))
    v = np.stack([x, y, z], -1).reshape(-1, 3) * radii + center
    f = _grid_faces(rows, cols)
    # rows go from top to bottom, columns around +Y; flip to keep outward CCW winding
    return v, f[:, ::-1].copy()


class _Noise:
    """Smooth periodic noise on (azimuth, latitude): a few random sinusoids, seeded."""

    def __init__(self, rng: np.random.Generator, terms: int = 6):
        self.k_lon = rng.integers(3, 14, terms)
        self.k_lat = rng.uniform(1.0, 6.0, terms)
        self.phase = rng.uniform(0, 2 * math.pi, (terms, 2))
        self.amp = rng.uniform(0.3, 1.0, terms) / terms

    def __call__(self, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
        out = np.zeros(np.broadcast(lon, lat).shape)
        for kl, kt, ph, a in zip(self.k_lon, self.k_lat, self.phase, self.amp, strict=True):
            out += a * np.sin(kl * lon + ph[0]) * np.cos(kt * lat + ph[1])
        return out


def _hair_cap(rng, rows: int, cols: int):
    """A bumpy shell over the head: ridges running from the crown down, plus noise.

    Returns vertices (V,3), faces (F,3), uvs (V,2) in the cap's atlas region u in [0, 0.5].
    """
    noise = _Noise(rng)
    lon = np.linspace(0, 2 * math.pi, cols + 1)[None, :]
    t = np.linspace(0.0, 1.0, rows + 1)[:, None]
    # lower boundary latitude by azimuth: forehead high at the front (lon 0), nape low at the back
    front = 0.5 * (1 + np.cos(lon))
    lat_bottom = np.radians(-28) * (1 - front) + np.radians(22) * front
    lat = math.pi / 2 - t * (math.pi / 2 - lat_bottom)
    ridges = np.abs(np.sin(lon * 9 + 0.35 * np.sin(lat * 3))) ** 0.6
    bump = 0.022 * ridges * (0.3 + 0.7 * t) + 0.012 * noise(lon, lat)
    scale = 1.07 + bump
    x = np.cos(lat) * np.sin(lon)
    y = np.sin(lat) * np.ones_like(lon)
    z = np.cos(lat) * np.cos(lon)
    dirs = np.stack([x, y, z], -1)
    v = (dirs * HEAD_RADII * scale[..., None] + HEAD_CENTER).reshape(-1, 3)
    f = _grid_faces(rows, cols)[:, ::-1].copy()
    u = 0.02 + 0.46 * (lon / (2 * math.pi)) * np.ones_like(t)
    vv = 0.02 + 0.96 * t * np.ones_like(lon)
    uv = np.stack([u, vv], -1).reshape(-1, 2)
    return v, f, uv


def _surface_points(lon: np.ndarray, lat: np.ndarray, lift: np.ndarray) -> np.ndarray:
    """Points at (lon, lat) on the head's ellipsoid scaled by ``lift``: arrays of shape (N,) -> (N, 3)."""
    d = np.stack([np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)], axis=1)
    return HEAD_CENTER + d * HEAD_RADII * lift[:, None]


def _clump(rng, lon0: float, lat0: float, length: float, width: float, hang: float,
           rows: int, cols: int, uv_cell: tuple[float, float, float, float]):
    """One tapered hair clump following the head and hanging down, with a lens cross-section.

    ``length`` is the latitude it sweeps down the head (radians); ``hang`` the extra straight
    drop below the head (metres). Returns vertices, faces, uvs (in ``uv_cell`` = u0, v0, du, dv).
    """
    twist = rng.uniform(-0.25, 0.25)
    t = np.linspace(0, 1, rows + 1)
    lat_end = lat0 - length
    # the path's angles per row in scalar math, the points from them in one numpy pass
    sweep = [min(tt / 0.7, 1.0) if hang > 0 else tt for tt in t.tolist()]
    lat = np.array([lat0 + (lat_end - lat0) * f for f in sweep])
    lon = np.array([lon0 + twist * tt for tt in t.tolist()])
    lift = np.array([1.09 + 0.02 * math.sin(tt * math.pi) for tt in t.tolist()])
    centers = _surface_points(lon, lat, lift)
    if hang > 0:
        below = t > 0.7
        centers[below, 1] -= hang * (t[below] - 0.7) / 0.3
    outward = centers - HEAD_CENTER
    outward[:, 1] *= 0.3
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    tangent = np.gradient(centers, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    side = np.cross(tangent, outward)
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    normal = np.cross(side, tangent)
    taper = (1 - t) ** 0.7 + 0.02
    half_w = width * taper
    thick = 0.35 * width * taper
    theta = np.linspace(0, 2 * math.pi, cols + 1)
    # lens: bulge outwards more than inwards, plus a ridge down the middle (a clump's bump)
    bulge = np.where(np.sin(theta) > 0, 1.0, 0.35) * np.sin(theta)
    ridge = 1 + 0.35 * np.cos(theta * 4) ** 2
    pts = (centers[:, None, :]
           + (half_w[:, None] * np.cos(theta)[None, :])[..., None] * side[:, None, :]
           + (thick[:, None] * bulge[None, :] * ridge[None, :])[..., None] * normal[:, None, :])
    v = pts.reshape(-1, 3)
    f = _grid_faces(rows, cols)
    u0, v0, du, dv = uv_cell
    uu = u0 + du * (theta / (2 * math.pi))[None, :] * np.ones((rows + 1, 1))
    vv = v0 + dv * t[:, None] * np.ones((1, cols + 1))
    uv = np.stack([uu, vv], -1).reshape(-1, 2)
    # orient faces outwards: check one face against the outward direction
    tri = v[f[len(f) // 2]]
    n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    if n @ (tri.mean(0) - centers[rows // 2]) < 0:
        f = f[:, ::-1].copy()
    return v, f, uv


def _drop_degenerate(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """UV-sphere poles make zero-area triangles; real exporters drop them, and so do we."""
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return f[area2 > 1e-14]


def _merge(pieces):
    verts, faces, uvs, offset = [], [], [], 0
    for v, f, *rest in pieces:
        verts.append(v)
        faces.append(_drop_degenerate(v, f) + offset)
        if rest:
            uvs.append(rest[0])
        offset += len(v)
    v = np.concatenate(verts)
    f = np.concatenate(faces)
    uv = np.concatenate(uvs) if uvs else None
    return v, f, uv


def _build(options: DemoOptions, s: float) -> Character:
    rng = np.random.default_rng(options.seed)

    def n(base: int) -> int:
        return max(3, int(round(base * s)))

    head_v, head_f, _ = _merge([_ellipsoid(HEAD_CENTER, HEAD_RADII, n(40), n(64), squash_chin=0.35)])

    # eyes and mouth on the face front
    face_pieces = []
    for side in (-1, 1):
        c = HEAD_CENTER + np.array([0.036 * side, -0.012, 0.090])
        face_pieces.append(_ellipsoid(c, np.array([0.017, 0.024, 0.010]), n(8), n(16)))
    face_pieces.append(_ellipsoid(HEAD_CENTER + np.array([0.0, -0.066, 0.083]),
                                  np.array([0.011, 0.003, 0.004]), n(4), n(10)))
    face_v, face_f, _ = _merge(face_pieces)

    neck_v, neck_f = _ellipsoid(HEAD_CENTER + np.array([0, -0.16, -0.01]), np.array([0.038, 0.08, 0.038]),
                                n(10), n(24))
    torso_v, torso_f = _ellipsoid(np.array([0.0, 1.12, 0.0]), np.array([0.17, 0.28, 0.11]), n(20), n(40))
    body_v, body_f, _ = _merge([(neck_v, neck_f), (torso_v, torso_f)])

    hair_pieces = [_hair_cap(rng, n(36), n(96))]
    clumps = []
    # bangs over the forehead
    for k in range(9):
        lon = math.radians(-58 + k * 14.5 + rng.uniform(-3, 3))
        clumps.append((lon, math.radians(rng.uniform(52, 62)), math.radians(rng.uniform(42, 56)),
                       rng.uniform(0.015, 0.022), 0.0))
    # side locks
    for side in (-1, 1):
        for k in range(2):
            lon = side * math.radians(78 + 14 * k + rng.uniform(-4, 4))
            clumps.append((lon, math.radians(40), math.radians(60), rng.uniform(0.02, 0.026),
                           0.10 + 0.05 * k if options.long_hair else 0.0))
    # back hair
    for k in range(10):
        lon = math.radians(118 + k * 12.4 + rng.uniform(-3, 3))
        width, hang = rng.uniform(0.024, 0.03), rng.uniform(0.16, 0.26)  # drawn either way: same seed, same rest
        clumps.append((lon, math.radians(35), math.radians(55), width, hang if options.long_hair else 0.0))
    cells = int(math.ceil(math.sqrt(len(clumps))))
    cell = 0.48 / cells
    for idx, (lon, lat0, length, width, hang) in enumerate(clumps):
        cu, cv = idx % cells, idx // cells
        uv_cell = (0.51 + cu * cell + 0.004, 0.02 + cv * cell * 2 + 0.004, cell - 0.008, 2 * cell - 0.008)
        hair_pieces.append(_clump(rng, lon, lat0, length, width, hang, n(22), n(16), uv_cell))
    hair_v, hair_f, hair_uv = _merge(hair_pieces)

    materials = [
        Material("Skin", (0.93, 0.72, 0.60)),
        Material("Eyes", (0.10, 0.08, 0.16)),
        Material("Hair", (0.10, 0.16, 0.42)),
        Material("Clothes", (0.62, 0.14, 0.16)),
    ]
    parts = [
        MeshPart("Head", "/Character/Head", head_v, head_f, material=0, usd_path="/Character/Head"),
        MeshPart("Face", "/Character/Face", face_v, face_f, material=1, usd_path="/Character/Face"),
        MeshPart("Hair", "/Character/Hair", hair_v, hair_f, uvs=hair_uv, material=2,
                 usd_path="/Character/Hair"),
        MeshPart("Body", "/Character/Body", body_v, body_f, material=3, usd_path="/Character/Body"),
    ]
    hint = HeadHint(joint_position=HEAD_CENTER + np.array([0.0, -0.09, -0.01]), joint_name="Head",
                    up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    return Character(source="<demo>", format="demo", parts=parts, materials=materials, head_hint=hint,
                     usd_root="/Character")


#: the triangles of the character at tessellation scale 1, whatever the seed or hair length (the random draws
#: move vertices, never the topology; only the poles' zero-area triangles are dropped): the scale for a triangle
#: budget follows from it without building a probe first (a test keeps it equal to a build's count)
FACES_AT_SCALE_1 = 30556


def generate_demo(options: DemoOptions | None = None) -> Character:
    """Build the demo character in memory (deterministic for ``options.seed``)."""
    options = options or DemoOptions()
    scale = math.sqrt(max(options.faces, 500) / FACES_AT_SCALE_1)
    return _build(options, 1.0 if abs(scale - 1.0) < 0.02 else scale)
