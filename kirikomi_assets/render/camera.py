"""Perspective look-at cameras and the named views of the thesis.

Views are defined in the character's head frame: ``yaw`` turns from the face (B) towards the
character's left (G = A x B), ``pitch`` raises the camera along A. The five thesis views
(figures 3.1-3.5) are ``front``, ``face_up`` (camera below, looking up at the face), ``face_down``,
``side`` and ``diagonal``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..errors import CameraError, ParameterError
from ..setup import HeadFrame, Sphere

#: name -> (yaw, pitch) in degrees, in the head frame.
THESIS_VIEWS: dict[str, tuple[float, float]] = {
    "front": (0.0, 0.0),
    "face_up": (0.0, -30.0),
    "face_down": (0.0, 30.0),
    "side": (90.0, 0.0),
    "diagonal": (45.0, 0.0),
}
#: Views accepted by name besides the thesis's five.
EXTRA_VIEWS: dict[str, tuple[float, float]] = {"back": (180.0, 0.0), "top": (0.0, 89.0)}


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
        eye: O, shape (3,), world space.
        target: the point looked at, shape (3,), world space.
        up: requested up vector, shape (3,), world space (any length; orthonormalised).
        fov_y: vertical field of view in degrees.
        name: label for files and contact sheets.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov_y: float = 30.0
    name: str = "camera"

    def __post_init__(self) -> None:
        for attr in ("eye", "target", "up"):
            # an own read-only copy: the axes below are computed from these once, so they must not change
            v = np.array(getattr(self, attr), dtype=np.float64).reshape(-1)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise CameraError(f"camera '{self.name}': {attr} must be three finite numbers, got {v.tolist()}")
            object.__setattr__(self, attr, _frozen(v))
        if not 1.0 <= self.fov_y <= 170.0:
            raise CameraError(f"camera '{self.name}': fov_y must lie in [1, 170] degrees, got {self.fov_y}")
        view = self.target - self.eye
        scale = max(float(np.abs(self.eye).max()), float(np.abs(self.target).max()), 1e-300)
        if np.linalg.norm(view) <= 1e-12 * scale:
            raise CameraError(f"camera '{self.name}': eye and target are the same point {self.eye.tolist()}")
        if np.linalg.norm(self.up) == 0.0:
            raise CameraError(f"camera '{self.name}': up vector is zero")
        f = view / np.linalg.norm(view)
        u = self.up / np.linalg.norm(self.up)
        if np.linalg.norm(np.cross(f, u)) < 1e-9:
            raise CameraError(f"camera '{self.name}': up vector {self.up.tolist()} is parallel to the view direction")

    # The axes are computed once per camera (every view asks for them several times: rays, light, band terms,
    # measures) and are read-only, since every caller shares them.
    @cached_property
    def forward(self) -> np.ndarray:
        """H, unit, world space, shape (3,), float64 (read-only)."""
        v = self.target - self.eye
        return _frozen(v / np.linalg.norm(v))

    @cached_property
    def right(self) -> np.ndarray:
        """The image's right, unit, world space, shape (3,), float64 (read-only)."""
        r = np.cross(self.forward, self.up)
        return _frozen(r / np.linalg.norm(r))

    @cached_property
    def true_up(self) -> np.ndarray:
        """C: the camera's up, orthogonal to ``forward``, unit, world space, shape (3,), float64 (read-only)."""
        return _frozen(np.cross(self.right, self.forward))

    def check_outside(self, sphere: Sphere) -> None:
        """Refuse a camera at or inside the highlight sphere (the method needs to see it from outside)."""
        d = float(np.linalg.norm(self.eye - sphere.center))
        if d <= sphere.radius * (1 + 1e-9):
            where = "at the head's centre" if d <= 1e-9 * sphere.radius else "inside the highlight sphere"
            raise CameraError(f"camera '{self.name}' is {where} (eye {self.eye.tolist()}, distance {d:g} "
                              f"<= radius {sphere.radius:g}); move it out of the head")

    def to_dict(self) -> dict:
        return {"name": self.name, "eye": self.eye.tolist(), "target": self.target.tolist(),
                "up": self.up.tolist(), "fov_y": self.fov_y}


def framing_distance(sphere: Sphere, fov_y: float, margin: float = 1.75) -> float:
    """Camera distance at which ``margin`` sphere radii fill half the frame height."""
    return margin * sphere.radius / math.sin(math.radians(fov_y) / 2)


def orbit_camera(frame: HeadFrame, sphere: Sphere, yaw: float, pitch: float, *, fov_y: float = 30.0,
                 distance: float | None = None, name: str | None = None) -> Camera:
    """A camera on a sphere around the head centre, looking at it with up = A.

    Args:
        yaw, pitch: degrees in the head frame (see module doc).
        distance: from the sphere centre, world units; default frames the head.
    """
    if not (math.isfinite(yaw) and math.isfinite(pitch)) or abs(pitch) > 90:
        raise ParameterError(f"view yaw/pitch must be finite with |pitch| <= 90, got yaw={yaw} pitch={pitch}")
    dist = framing_distance(sphere, fov_y) if distance is None else distance
    y, p = math.radians(yaw), math.radians(pitch)
    horizontal = math.cos(y) * frame.forward + math.sin(y) * frame.side
    direction = math.cos(p) * horizontal + math.sin(p) * frame.up
    eye = sphere.center + dist * direction
    # the orbit's own "up" (the derivative of the direction by pitch): orthogonal to the view at every
    # pitch and continuous through the poles, where a fixed up = A would become parallel to the view
    up = -math.sin(p) * horizontal + math.cos(p) * frame.up
    return Camera(eye=eye, target=sphere.center.copy(), up=up, fov_y=fov_y,
                  name=name or f"yaw{yaw:+.0f}_pitch{pitch:+.0f}")


def view_angles(view: str) -> tuple[float, float]:
    """(yaw, pitch) in degrees of a named view (:data:`THESIS_VIEWS`, :data:`EXTRA_VIEWS`); an unknown name is
    refused, listing the known ones."""
    table = {**THESIS_VIEWS, **EXTRA_VIEWS}
    if view not in table:
        raise ParameterError(f"unknown view '{view}'; known: {', '.join(table)}")
    return table[view]


def named_camera(view: str, frame: HeadFrame, sphere: Sphere, fov_y: float = 30.0) -> Camera:
    yaw, pitch = view_angles(view)
    return orbit_camera(frame, sphere, yaw, pitch, fov_y=fov_y, name=view)


def parse_range(text: str, what: str) -> list[float]:
    """``A:B:S`` (inclusive of B when it lies on the grid) or a single number -> list of degrees."""
    try:
        parts = [float(x) for x in text.split(":")]
    except ValueError as exc:
        raise ParameterError(f"{what} range '{text}' is not A:B:S in degrees") from exc
    if not all(math.isfinite(p) for p in parts):
        raise ParameterError(f"{what} range '{text}' must hold finite numbers of degrees")
    if len(parts) == 1:
        return parts
    if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
        raise ParameterError(f"{what} range '{text}' must be A:B:S with A <= B and step S > 0")
    a, b, s = parts
    steps = (b - a) / s
    if not steps <= 10000:
        raise ParameterError(f"{what} range '{text}' has {steps:.3g} steps; at most 10000")
    count = int(math.floor(steps + 1e-9)) + 1
    return [a + k * s for k in range(count)]


def parse_sweep(spec) -> tuple[list[float], list[float]]:
    """``["yaw=A:B:S", "pitch=A:B:S"]`` -> (yaws, pitches) in degrees; an omitted axis is [0]."""
    yaws, pitches = [0.0], [0.0]
    for item in spec:
        key, _, value = item.partition("=")
        if key == "yaw":
            yaws = parse_range(value, "yaw")
        elif key == "pitch":
            pitches = parse_range(value, "pitch")
        else:
            raise ParameterError(f"a sweep takes yaw=A:B:S and pitch=A:B:S, got '{item}'")
    return yaws, pitches


def sweep_angles(spec) -> list[tuple[float, float]]:
    """The distinct views of ``["yaw=A:B:S", "pitch=A:B:S"]`` as (yaw, pitch) in degrees, pitch by pitch.

    Yaw is periodic: -180 and 180 (or 0 and 360) are one view, kept once. At the poles every yaw looks from
    the same direction (the views differ only by roll): one is kept.
    """
    yaws, pitches = parse_sweep(spec)
    seen: set[float] = set()
    unique = []
    for y in yaws:
        key = round(((y + 180.0) % 360.0) - 180.0, 9)
        key = 180.0 if key == -180.0 else key
        if key not in seen:
            seen.add(key)
            unique.append(y)
    return [(y, p) for p in pitches for y in (unique[:1] if abs(abs(p) - 90.0) < 1e-9 else unique)]


def sweep_cameras(frame: HeadFrame, sphere: Sphere, spec: list[str], fov_y: float = 30.0) -> list[Camera]:
    """Cameras for ``["yaw=A:B:S", "pitch=A:B:S"]`` (either may be omitted: yaw 0 / pitch 0), each distinct
    view once (:func:`sweep_angles`)."""
    return [orbit_camera(frame, sphere, y, p, fov_y=fov_y) for y, p in sweep_angles(spec)]


def parse_camera(spec: list[str], fov_y: float = 30.0, name: str = "custom",
                 default_up=(0.0, 1.0, 0.0)) -> Camera:
    """A camera from ``["eye=x,y,z", "target=x,y,z", "up=x,y,z", "fov=deg"]`` (world coordinates).

    ``up`` defaults to ``default_up`` (pass the asset's world up).
    """
    values: dict[str, object] = {}
    for item in spec:
        key, _, value = item.partition("=")
        if key in ("eye", "target", "up"):
            try:
                vec = [float(x) for x in value.split(",")]
            except ValueError as exc:
                raise CameraError(f"--camera {key}='{value}' is not x,y,z") from exc
            if len(vec) != 3 or not all(math.isfinite(x) for x in vec):
                raise CameraError(f"--camera {key}='{value}' needs three finite numbers x,y,z")
            values[key] = vec
        elif key == "fov":
            try:
                values["fov_y"] = float(value)
            except ValueError as exc:
                raise CameraError(f"--camera fov='{value}' is not a number") from exc
        elif key == "name":
            values["name"] = value
        else:
            raise CameraError(f"--camera takes eye=, target=, up=, fov=, name=; got '{item}'")
    for key in ("eye", "target"):
        if key not in values:
            raise CameraError(f"--camera needs {key}=x,y,z")
    values.setdefault("up", list(default_up))
    values.setdefault("fov_y", fov_y)
    values.setdefault("name", name)
    return Camera(**values)  # type: ignore[arg-type]
