"""``color=auto``: the band colour derived from the hair's own colour.

The thesis (§2.3) notes that in current anime the highlight "is not coloured white but a semi-transparent
colour similar to the hair's colour", and lets the user pick it on a colour circle. ``auto`` (the default)
picks it from the hair:

1. **hair colour** ``c``: the hair's base colour texture (times the material's base colour factor), or the
   base colour alone where there is no texture, sampled at seven points of every hair triangle (centroid,
   three points towards the corners, three edge midpoints) and averaged in linear RGB, weighted by the
   triangle's rest-pose area times the hair mask at that point, so texels the mask paints black (no band)
   do not colour the band;
2. **band colour**: ``c`` in sRGB, as hue / saturation / value (HSV), made lighter and slightly less
   saturated, ``v' = v + LIGHTEN (1 - v)``, ``s' = DESATURATE s``, hue kept, back to linear RGB; light hair
   (``v`` over ``LIGHT_FROM``) loses saturation faster (``s'`` down to ``(1 - LIGHT_FADE) DESATURATE s`` at white),
   since its value has little left to gain.

With ``LIGHTEN = 0.65`` and ``DESATURATE = 0.75`` dark-blue hair (sRGB 89, 111, 173) gets a light blue
band (144, 165, 226), brown hair (97, 63, 39) a tan one (200, 147, 110), black hair (25, 25, 29) a light
grey one (158, 158, 176); HSV keeps the hue readable where lightening in HLS washes it out to grey
(compared on the demo and the shared VRM at 0.5/0.8, 0.65/0.75 and 0.75/0.6: the first hardly shows on
mid-blue hair, the last is nearly white). Near-white hair
gets a near-white band that hardly shows: where the band differs from the hair by less than
``MIN_AUTO_CONTRAST`` the pipeline warns (``problem`` in the note); set a colour by hand there. An explicit colour
(``--set color=#ffeedd``) always wins; the resolved value is what the USD layer and the glTF extension store
(both keep plain RGB).
"""

from __future__ import annotations

import colorsys
import dataclasses

import numpy as np

from .geometry import sample_nearest, triangle_areas
from .parameters import AUTO, AUTO_DESATURATE, AUTO_LIGHTEN, HighlightParams
from .srgb import linear_to_srgb, srgb_to_linear

#: v' = v + LIGHTEN * (1 - v), in sRGB HSV (the parameter table's constant, named here as the module doc does)
LIGHTEN = AUTO_LIGHTEN
#: s' = DESATURATE * s, in sRGB HSV
DESATURATE = AUTO_DESATURATE

#: hair lighter than this sRGB HSV value (blond, pink, light blue) loses saturation faster, down to
#: (1 - LIGHT_FADE) of DESATURATE at white: blond hair (225, 194, 108) got a band (244, 219, 149) that hardly
#: showed, 9 L* lighter; now a pale cream (244, 227, 179)
LIGHT_FROM = 0.75
LIGHT_FADE = 0.6

#: barycentric sample points per triangle (centroid, towards each corner, each edge midpoint)
_SAMPLES = np.array([[1 / 3, 1 / 3, 1 / 3], [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3],
                     [0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5]])


def _hsv(linear) -> tuple[float, float, float]:
    """A colour (shape (3,), linear RGB) as sRGB hue, saturation, value, each in 0..1."""
    r, g, b = linear_to_srgb(np.asarray(linear, dtype=np.float64).reshape(3))
    return colorsys.rgb_to_hsv(float(r), float(g), float(b))


def saturation_factor(value: float) -> float:
    """``s' / s`` of the band for hair of sRGB HSV value ``value``: ``DESATURATE``, less for light hair, whose
    value has little left to gain, so its band shows by being paler (towards white)."""
    return DESATURATE * (1.0 - LIGHT_FADE * max(0.0, value - LIGHT_FROM) / (1.0 - LIGHT_FROM))


def band_color_from_hair(hair_linear) -> tuple[float, float, float]:
    """The band colour for a hair colour (module doc, step 2).

    Args:
        hair_linear: shape (3,), linear RGB in [0, 1].
    Returns:
        linear RGB in [0, 1].
    """
    h, s, v = _hsv(hair_linear)
    out = colorsys.hsv_to_rgb(h, saturation_factor(v) * s, v + LIGHTEN * (1.0 - v))
    return tuple(float(c) for c in np.clip(srgb_to_linear(np.array(out)), 0.0, 1.0))  # type: ignore[return-value]


#: the least difference (sRGB, any channel, in 0..1) between an auto band colour and its hair colour below which
#: the band hardly shows and the pipeline says so: near-white and very light hair, where v' = v + LIGHTEN (1 - v)
#: has nowhere to go
MIN_AUTO_CONTRAST = 24 / 255
#: the most triangles of one hair part the colour is sampled on (evenly spread over the rest beyond this)
COLOR_FACES = 1 << 16


def srgb_difference(a_linear, b_linear) -> float:
    """The largest difference of two colours (shape (3,), linear RGB in [0, 1]) in any sRGB channel, in 0..1."""
    a = linear_to_srgb(np.asarray(a_linear, dtype=np.float64).reshape(3))
    b = linear_to_srgb(np.asarray(b_linear, dtype=np.float64).reshape(3))
    return float(np.abs(a - b).max())


def srgb8(linear) -> str:
    """A colour (shape (3,), linear RGB) as ``r,g,b`` 8-bit sRGB, for messages."""
    srgb = linear_to_srgb(np.clip(np.asarray(linear, dtype=np.float64).reshape(3), 0.0, 1.0))
    return ",".join(str(int(round(float(c) * 255))) for c in srgb)


def contrast_problem(hair_linear, band_linear) -> str:
    """Why an auto band colour will hardly show on its hair ("" when it shows).

    Args:
        hair_linear, band_linear: shape (3,), linear RGB in [0, 1].
    """
    difference = srgb_difference(band_linear, hair_linear)
    if difference >= MIN_AUTO_CONTRAST:
        return ""
    return (f"the automatic band colour (sRGB {srgb8(band_linear)}) differs from the hair's ({srgb8(hair_linear)}) by "
            f"{difference * 255:.0f}/255 at most: on hair this light the band hardly shows; set a colour by hand "
            f"(--set color=#RRGGBB)")


def hair_color(character, hair_targets) -> tuple[np.ndarray, str]:
    """The hair's colour under its masks (module doc, step 1).

    Args:
        character: the loaded :class:`~kirikomi_assets.character.Character` (materials, textures, source UVs).
        hair_targets: the setup's :class:`~kirikomi_assets.setup.HairTarget` list (mask UVs and masks).
    Returns:
        (linear RGB shape (3,), float64; one line saying where it came from).
    """
    total = np.zeros(3)
    weight_sum = 0.0
    fallback = np.zeros(3)
    fallback_sum = 0.0
    sources: list[str] = []
    for target in hair_targets:
        part = character.part(target.part)
        if len(part.faces) == 0:
            continue
        material = character.materials[part.material] if 0 <= part.material < len(character.materials) else None
        base = np.asarray(material.base_color if material else (0.8, 0.8, 0.8), dtype=np.float64)
        faces = part.faces
        area = triangle_areas(part.rest[faces])
        if len(faces) > COLOR_FACES:
            # a dense hair (600k triangles: ~0.9 s) is sampled on evenly spread triangles, which keep its area
            pick = np.linspace(0, len(faces) - 1, COLOR_FACES).astype(np.int64)
            whole_area = area.sum()
            faces, area = faces[pick], area[pick]
            area = area * (whole_area / max(area.sum(), 1e-300))
        textured = material is not None and material.texture is not None and part.uvs is not None
        mask_uv = np.einsum("sk,fkc->fsc", _SAMPLES, target.uvs[faces]).reshape(-1, 2)
        allowed = np.clip(sample_nearest(target.mask, mask_uv.T).astype(np.float64), 0.0, 1.0)
        w = np.repeat(area / len(_SAMPLES), len(_SAMPLES))
        weight = float((w * allowed).sum())
        if textured:
            uv = np.einsum("sk,fkc->fsc", _SAMPLES, part.uvs[faces]).reshape(-1, 2)  # (F*7, 2) image UV
            colour = sample_nearest(material.texture, uv.T).astype(np.float64) * base
            total += (colour * (w * allowed)[:, None]).sum(axis=0)
            fallback += (colour * w[:, None]).sum(axis=0)
        else:  # one colour: its weighted sums are the colour times the weights' (no (F*7, 3) products)
            total += base * weight
            fallback += base * float(w.sum())
        weight_sum += weight
        fallback_sum += float(w.sum())
        name = material.name if material else "(none)"
        sources.append(f"{'texture of' if textured else 'base colour of'} material '{name}'")
    if weight_sum > 0:
        rgb, how = total / weight_sum, "under the mask"
    elif fallback_sum > 0:  # every mask black: the band cannot show anyway, but keep the colour meaningful
        rgb, how = fallback / fallback_sum, "over the whole hair (its masks are black)"
    else:
        return np.asarray([0.8, 0.8, 0.8]), "no hair triangles: a neutral grey"
    unique = list(dict.fromkeys(sources))
    return np.clip(rgb, 0.0, 1.0), f"{', '.join(unique[:3])}{' ...' if len(unique) > 3 else ''} {how}"


def auto_band_color(character, hair_targets) -> tuple[tuple[float, float, float], dict]:
    """What ``color=auto`` gives for this hair: (linear RGB, a JSON-able note with the ``hair_color`` it came
    from and ``how``)."""
    hair, how = hair_color(character, hair_targets)
    color = band_color_from_hair(hair)
    factor = saturation_factor(_hsv(hair)[2])
    return color, {"auto": True, "color": list(color), "hair_color": [float(c) for c in hair],
                   "how": f"hair colour from the {how}; band: sRGB HSV value v + {LIGHTEN:g} (1 - v), "
                          f"saturation x {factor:.3g}" + (" (light hair: paler)" if factor < DESATURATE else ""),
                   "problem": contrast_problem(hair, color)}


def resolve_band_color(params: HighlightParams, character, hair_targets) -> tuple[HighlightParams, dict]:
    """``params`` with an ``auto`` colour replaced by :func:`auto_band_color`; an explicit colour stays.

    Returns:
        (params, a JSON-able note: ``auto`` (bool), ``color`` (linear RGB), and for ``auto`` the ``hair_color``
        it came from and ``how``).
    """
    if params.color != AUTO:
        return params, {"auto": False, "color": list(params.color)}
    color, note = auto_band_color(character, hair_targets)
    return dataclasses.replace(params, color=color), note
