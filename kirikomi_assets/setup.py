"""The highlight setup of one character: sphere, head frame, band parameters and hair targets.

This is what ``fit`` + ``mask`` produce, what the USD layer stores, and what the renderer, the baker
and the validator consume. All vectors are in the source asset's world space and units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import ParameterError
from .highlight import HighlightParams


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not np.isfinite(n) or n == 0.0:
        raise ParameterError(f"{name} must be a finite non-zero vector, got {a.tolist()}")
    return a / n


#: the sizes a sphere's radius and coordinates may take (world units of any asset: micrometres to light years)
SPHERE_LIMITS = (1e-30, 1e30)


@dataclass(frozen=True)
class Sphere:
    """The highlight sphere: centre, shape (3,), world space; radius in world units (> 0)."""

    center: np.ndarray
    radius: float

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(c)):
            raise ParameterError(f"sphere centre must be finite, got {c.tolist()}")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ParameterError(f"sphere radius must be a finite number > 0, got {self.radius}")
        # the views are placed a few radii from the centre and their math squares distances: a radius that
        # vanishes beside the centre's coordinates, or sizes near float64's ends, leave no view to render
        reach = float(np.abs(c).max())
        if not (SPHERE_LIMITS[0] <= self.radius <= SPHERE_LIMITS[1] and reach <= SPHERE_LIMITS[1]
                and self.radius >= 1e-12 * reach):
            raise ParameterError(f"sphere (centre {c.tolist()}, radius {self.radius}) cannot be viewed: its radius "
                                 f"and coordinates must lie within {SPHERE_LIMITS[0]:g}..{SPHERE_LIMITS[1]:g}, and "
                                 "the radius be at least 1e-12 of the centre's largest coordinate")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", float(self.radius))


@dataclass(frozen=True)
class HeadFrame:
    """The character's head frame, orthonormalised.

    ``up`` is A and ``forward`` is B of the thesis, each shape (3,), world space, unit, with B made
    orthogonal to A (Gram-Schmidt: A is kept, B loses its component along A). A parallel to B is
    refused. ``side`` is G = A x B.
    """

    up: np.ndarray
    forward: np.ndarray

    def __post_init__(self) -> None:
        a = _unit(self.up, "head up vector A")
        b = np.asarray(self.forward, dtype=np.float64).reshape(3)
        b = b - (b @ a) * a
        if np.linalg.norm(b) < 1e-6 * max(1.0, float(np.linalg.norm(self.forward))):
            raise ParameterError("head forward vector B is parallel to the up vector A: the frame is undefined")
        object.__setattr__(self, "up", a)
        object.__setattr__(self, "forward", _unit(b, "head forward vector B"))

    @property
    def side(self) -> np.ndarray:
        return np.cross(self.up, self.forward)


@dataclass
class HairTarget:
    """One hair mesh the band may appear on, with the UVs and the mask it is sampled through.

    Attributes:
        part: the mesh's name in the character.
        usd_path: its prim path in the USD layer.
        material: its material name ("" when none).
        uvs: the UV set the mask is laid out in, shape (V, 2), float64, image convention (v down).
        uv_source: ``"source"`` (the mesh's own UVs) or ``"xatlas"`` (generated).
        mask: shape (H, W), float32 in [0, 1], row 0 = v 0 (top); 0 = no highlight.
        mask_file: path of the written mask image relative to the layer, once written.
        uv_reason: why the UVs were used or regenerated.
        baked: a baked band texture, shape (H, W, 4), float32 linear RGBA, straight alpha (for the
            ``baked`` effect: the band by plain texture mapping), or None.
        bake_views: a bake layer's view set for this hair (``kirikomi:bake:*``), one :class:`~kirikomi_assets.bake.
            BakedView` per texture of ``bake_textures`` (each like ``baked``); the ``baked`` effect blends the
            nearest of them for each camera (:func:`~kirikomi_assets.pipeline.render_views`). Empty when none.
    """

    part: str
    usd_path: str
    material: str
    uvs: np.ndarray
    uv_source: str
    mask: np.ndarray
    mask_file: str = ""
    uv_reason: str = ""
    baked: np.ndarray | None = None
    baked_file: str = ""
    bake_views: tuple = ()
    bake_textures: tuple = ()


@dataclass
class HighlightSetup:
    """Everything needed to render the band on one character.

    ``params.color`` is always RGB here. The steps that build a setup from a character resolve ``auto``
    against the hair (:func:`kirikomi_assets.band_color.resolve_band_color`) and keep the result in
    ``auto_color``; parameters assigned later with ``color="auto"`` (``setup.params = HighlightParams()``)
    take ``auto_color``, or :data:`~kirikomi_assets.parameters.AUTO_COLOR_FALLBACK` for a setup made
    without a character (no hair colour to derive from).
    """

    sphere: Sphere
    frame: HeadFrame
    params: HighlightParams
    world_up: np.ndarray
    hair: list[HairTarget] = field(default_factory=list)
    head_parts: list[str] = field(default_factory=list)
    auto_color: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        self.world_up = _unit(self.world_up, "world up vector Y")
        self.params = self.params  # auto_color is known now: resolve an "auto" colour against it

    def __setattr__(self, name, value) -> None:
        if name == "params" and "auto_color" in self.__dict__:  # (during __init__, __post_init__ resolves)
            from .parameters import AUTO, AUTO_COLOR_FALLBACK

            if value.color == AUTO:
                import dataclasses

                value = dataclasses.replace(value, color=self.__dict__.get("auto_color") or AUTO_COLOR_FALLBACK)
        super().__setattr__(name, value)

    def posed(self, motion: np.ndarray) -> HighlightSetup:
        """The setup carried by the head joint's motion (4x4, column vectors: posed @ rest^-1).

        The sphere and the head frame follow the head joint, so the band keeps its shape on the head
        while skinned hair sways under it. Identity motion returns ``self``.
        """
        motion = np.asarray(motion, dtype=np.float64)
        if np.allclose(motion, np.eye(4)):
            return self
        lin = motion[:3, :3]
        scale = float(np.cbrt(abs(np.linalg.det(lin)))) or 1.0
        sphere = Sphere(center=lin @ self.sphere.center + motion[:3, 3], radius=self.sphere.radius * scale)
        frame = HeadFrame(up=lin @ self.frame.up, forward=lin @ self.frame.forward)
        return HighlightSetup(sphere=sphere, frame=frame, params=self.params, world_up=self.world_up,
                              hair=self.hair, head_parts=self.head_parts, auto_color=self.auto_color)
