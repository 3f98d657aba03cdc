"""Hard cases: degenerate views, odd rigs, far and tiny/huge heads, grazing rays, extreme parameters,
bad geometry. Each gets a finite, defined result or a clear refusal (see README, Stability contract)."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.character import check_geometry
from kirikomi_assets.demo import DemoOptions, generate_demo
from kirikomi_assets.errors import CameraError, InputError, ParameterError
from kirikomi_assets.highlight import HighlightParams, band_signed_distance, view_terms
from kirikomi_assets.masks import MaskOptions
from kirikomi_assets.pipeline import build_setup
from kirikomi_assets.render.buffers import intersect_sphere
from kirikomi_assets.render.camera import Camera, orbit_camera
from kirikomi_assets.render.renderer import RenderOptions, render_view
from kirikomi_assets.render.scene import RenderScene
from kirikomi_assets.setup import HeadFrame, HighlightSetup, Sphere

SIZE = 72
PROBE = HighlightParams(color=(0.0, 1.0, 0.0), opacity=1.0, effects=("highlight", "mask"))


@pytest.fixture(scope="module")
def base():
    character = generate_demo(DemoOptions(seed=2, faces=4000))
    _, setup = build_setup(character, PROBE, mask_options=MaskOptions(size=128))
    return character, setup, RenderScene(character, setup)


def rotation(angles):
    a, b, g = angles
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(g), -math.sin(g), 0], [math.sin(g), math.cos(g), 0], [0, 0, 1]])
    return rz @ ry @ rx


def transformed(character, setup, M, shift, scale):
    """The same scene under x -> scale * M x + shift (M orthogonal, possibly a reflection)."""
    c = copy.deepcopy(character)
    for p in c.parts:
        p.vertices = scale * p.vertices @ M.T + shift
        p.normals = None
        if np.linalg.det(M) < 0:
            p.faces = p.faces[:, ::-1].copy()
    sphere = Sphere(center=scale * M @ setup.sphere.center + shift, radius=scale * setup.sphere.radius)
    s = HighlightSetup(sphere=sphere,
                       frame=HeadFrame(up=M @ setup.frame.up, forward=M @ setup.frame.forward),
                       params=setup.params, world_up=M @ setup.world_up, hair=setup.hair)
    return c, s


def transformed_camera(cam, M, shift, scale):
    return Camera(eye=scale * M @ cam.eye + shift, target=scale * M @ cam.target + shift, up=M @ cam.up,
                  fov_y=cam.fov_y, name=cam.name)


def band(result):
    return result.highlight > 0.5


def render(scene, setup, cam, **opts):
    return render_view(scene, setup, cam, RenderOptions(width=SIZE, height=SIZE, band_edge="hard", **opts))


@settings(max_examples=12, deadline=None, derandomize=True)
@given(angles=st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
       shift=st.lists(st.sampled_from([0.0, 1e4, -3e5, 1e6]), min_size=3, max_size=3),
       scale=st.sampled_from([1e-3, 0.1, 1.0, 30.0, 1e5]), yaw=st.floats(-180, 180), pitch=st.floats(-80, 80))
def test_band_lands_on_the_same_pixels_when_the_whole_scene_moves(base, angles, shift, scale, yaw, pitch):
    """Heads 1e4-1e6 units away, radius 1e-4 ... 1e4, any rotation: the same picture."""
    character, setup, scene = base
    cam = orbit_camera(setup.frame, setup.sphere, yaw, pitch)
    ref = render(scene, setup, cam)
    M, t = rotation(angles), np.asarray(shift)
    c2, s2 = transformed(character, setup, M, t, scale)
    moved = render(RenderScene(c2, s2), s2, transformed_camera(cam, M, t, scale))
    assert np.isfinite(moved.color).all()
    differ = band(ref) != band(moved)
    # pixels whose ray passes within rounding of a band or triangle edge may flip; nothing more
    assert differ.sum() <= max(2, 0.01 * band(ref).sum()), f"{differ.sum()} band pixels moved"
    assert np.mean(np.abs(ref.hair - moved.hair)) < 0.005


def test_mirrored_rig_with_cut_side_left_is_the_mirror_image(base):
    character, setup, scene = base
    cam = orbit_camera(setup.frame, setup.sphere, 30, 10)
    ref = render(scene, setup, cam)
    M = np.diag([-1.0, 1.0, 1.0])
    c2, s2 = transformed(character, setup, M, np.zeros(3), 1.0)
    s2.params = dataclasses.replace(setup.params, cut_side="left")
    mirrored = render(RenderScene(c2, s2), s2, transformed_camera(cam, M, np.zeros(3), 1.0))
    differ = band(ref) != band(mirrored)[:, ::-1]
    assert band(ref).sum() > 20 and differ.sum() <= max(2, 0.01 * band(ref).sum())


@pytest.mark.parametrize("sign", [1, -1])
def test_views_converge_to_the_view_along_the_head_axis(base, sign):
    """Looking straight down (or up) A: E x A = 0 and K = 0; nearby pictures converge to the limit."""
    character, setup, scene = base
    params = dataclasses.replace(setup.params, profile_length=1.0, cut=-0.2)  # keep a band at the pole
    s = dataclasses.replace(setup, params=params)
    limit = render(scene, s, orbit_camera(setup.frame, setup.sphere, 20, sign * 90.0))
    assert np.isfinite(limit.highlight).all()
    errors = []
    for eps in (1e-1, 1e-2, 1e-3, 1e-6, 1e-9, 1e-12):
        near = render(scene, s, orbit_camera(setup.frame, setup.sphere, 20, sign * (90.0 - math.degrees(eps))))
        assert np.isfinite(near.highlight).all()
        errors.append(float(np.abs(near.highlight - limit.highlight).mean()))
    assert errors[-1] <= errors[0] + 1e-12
    assert errors[-3] < 1e-3 and errors[-1] < 1e-6, errors  # 1e-6 rad away: the same picture


def test_band_is_continuous_in_the_view_terms_near_the_pole():
    """K^.B blends to 0 under |K| < delta: no jump of m however the pole is approached."""
    A, B, Y = np.array([0.0, 1, 0]), np.array([0.0, 0, 1]), np.array([0.0, 1, 0])
    params = HighlightParams()
    ms = []
    for eps in np.geomspace(1e-1, 1e-12, 40):
        for yaw in (0.0, 1.0, 2.0, 3.0):
            direction = np.array([math.sin(eps) * math.sin(yaw), math.cos(eps), math.sin(eps) * math.cos(yaw)])
            eye = 5 * direction
            cam = Camera(eye=eye, target=np.zeros(3), up=[math.sin(yaw), 0, math.cos(yaw)])
            t = view_terms(params, A, B, Y, eye, np.zeros(3), cam.true_up, cam.forward)
            ms.append((eps, t.m))
    near = [m for eps, m in ms if eps < 1e-6]
    assert max(near) - min(near) < 1e-4, "the limit does not depend on the direction of approach"


def test_camera_up_is_normalised_and_roll_is_defined(base):
    character, setup, scene = base
    c = setup.sphere.center
    eye = c + np.array([0.0, 0.0, 8 * setup.sphere.radius])
    unit = render(scene, setup, Camera(eye=eye, target=c, up=[0, 1, 0]))
    long = render(scene, setup, Camera(eye=eye, target=c, up=[0, 1e6, 0]))
    assert np.array_equal(band(unit), band(long))
    rolled = render(scene, setup, Camera(eye=eye, target=c, up=[math.sin(0.4), math.cos(0.4), 0]))
    assert np.isfinite(rolled.highlight).all() and 0 <= rolled.highlight.min() <= rolled.highlight.max() <= 1
    with pytest.raises(CameraError, match="parallel"):
        Camera(eye=eye, target=c, up=[0, 0, -1])


def test_non_orthonormal_head_frames_are_orthonormalised_and_parallel_refused():
    f = HeadFrame(up=[0, 2.0, 0], forward=[0.0, math.sin(math.radians(4)), 3.0])
    assert np.linalg.norm(f.up) == pytest.approx(1) and np.linalg.norm(f.forward) == pytest.approx(1)
    assert abs(f.up @ f.forward) < 1e-12
    assert f.forward == pytest.approx([0, 0, 1])
    with pytest.raises(ParameterError, match="parallel"):
        HeadFrame(up=[0, 1, 0], forward=[0, -3, 0])
    with pytest.raises(ParameterError, match="non-zero"):
        HeadFrame(up=[0, 0, 0], forward=[0, 0, 1])


@pytest.mark.parametrize("extra", [
    {"width": 0.0}, {"upper_limit": 0.4, "lower_limit": 0.4}, {"profile_length": 0.0}, {"profile_length": 1.0},
    {"cut": -1.0}, {"cut": 2.0}, {"width_mode": "mirrored"}, {"width": 5.0},
])
def test_extreme_parameters_render_finite_coverage(base, extra):
    character, setup, scene = base
    s = dataclasses.replace(setup, params=dataclasses.replace(setup.params, **extra))
    for yaw, pitch in ((0, 0), (90, 0), (180, 30), (10, 89.9)):
        for edge in ("hard", "analytic"):
            r = render_view(scene, s, orbit_camera(setup.frame, setup.sphere, yaw, pitch),
                            RenderOptions(width=48, height=48, band_edge=edge))
            assert np.isfinite(r.highlight).all() and np.isfinite(r.color).all()
            assert r.highlight.min() >= 0 and r.highlight.max() <= 1
    if extra == {"width": 0.0}:
        assert r.highlight.max() == 0


def test_grazing_rays_and_far_cameras_stay_finite():
    rng = np.random.default_rng(7)
    for dist in (1.0 + 1e-9, 1.5, 10.0, 1e3, 1e6):
        eye = np.array([0.0, 0.0, dist])
        # rays aimed at the silhouette: tangent directions with tiny perturbations
        angle = math.asin(min(1.0, 1.0 / dist))
        phis = rng.uniform(0, 2 * math.pi, 2000)
        jitter = rng.normal(scale=1e-7, size=2000)
        a = angle + jitter
        d = np.stack([np.sin(a) * np.cos(phis), np.sin(a) * np.sin(phis), -np.cos(a)], axis=1)
        hit, n = intersect_sphere(eye, d, 1.0)
        assert np.isfinite(n).all()
        assert np.allclose(np.linalg.norm(n[:, hit], axis=0), 1.0, atol=1e-3)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(dist=st.floats(1.5, 50.0), x=st.floats(-0.5, 0.5), y=st.floats(-0.5, 0.5))
def test_float32_sphere_hits_agree_with_float64(dist, x, y):
    """Within 64 radii the sphere intersection runs in float32: normals agree with float64 to 2e-5."""
    eye = np.array([0.0, 0.0, dist])
    rng = np.random.default_rng(int(dist * 1000))
    d = np.stack([x + rng.normal(scale=0.05, size=500), y + rng.normal(scale=0.05, size=500),
                  -np.full(500, dist)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hit32, n32 = intersect_sphere(eye, d.astype(np.float32), 1.0)
    o = eye
    b = -(d @ o)
    disc = 1 - np.einsum("ij,ij->i", o + b[:, None] * d, o + b[:, None] * d)
    hit64 = (disc >= 0) & (b > 0)
    t = (o @ o - 1) / (b + np.sqrt(np.maximum(disc, 0)))
    n64 = (o + t[:, None] * d).T
    safe = hit64 & (disc > 1e-4)  # away from grazing, where the hit itself is ill-conditioned
    assert np.array_equal(hit32[safe], hit64[safe])
    assert np.abs(n32[:, safe] - n64[:, safe]).max() < 2e-5


@settings(max_examples=30, deadline=None, derandomize=True)
@given(yaw=st.floats(-180, 180), pitch=st.floats(-89, 89), seed=st.integers(0, 1000))
def test_float32_band_agrees_with_float64(yaw, pitch, seed):
    A, B, Y = np.array([0.0, 1, 0]), np.array([0.0, 0, 1]), np.array([0.0, 1, 0])
    cam = orbit_camera(HeadFrame(up=A, forward=B), Sphere(center=np.zeros(3), radius=1.0), yaw, pitch)
    params = HighlightParams()
    t = view_terms(params, A, B, Y, cam.eye, np.zeros(3), cam.true_up, cam.forward)
    n = np.random.default_rng(seed).normal(size=(3, 1000))
    n /= np.linalg.norm(n, axis=0)
    s64 = band_signed_distance(n, A, t, params)
    s32 = band_signed_distance(n.astype(np.float32), A, t, params)
    assert np.abs(s64 - s32).max() < 1e-6


def test_band_edge_exactly_at_a_pixel_centre_is_outside_for_the_hard_test():
    A = np.array([0.0, 1, 0])
    params = HighlightParams(width=0.2, offset=0.3, cut=-1.0, lower_limit=-1, upper_limit=1)
    t = view_terms(params, A, [0, 0, 1], [0, 1, 0], [0, 0, 5], [0, 0, 0], [0, 1, 0], [0, 0, -1])
    g = min((t.cut_direction @ [0, 0, 1] + 1) / 2 - t.m - params.cut, 1)
    y = t.f + params.width * g / 2  # exactly on the upper edge at the sphere's front point
    n = np.array([[0.0], [y], [math.sqrt(1 - y * y)]])
    s = band_signed_distance(n, A, t, params)
    assert abs(s[0]) < 1e-12 and np.isfinite(s).all()


def test_bad_geometry_is_refused_or_skipped_with_a_warning():
    c = generate_demo(DemoOptions(faces=2000))
    c.part("Body").vertices[0] = np.nan  # its triangles are skipped, not the character
    used = int((c.part("Body").faces == 0).any(axis=1).sum())
    check_geometry(c)
    assert any(f"skipped {used} triangles with NaN or infinite corner positions" in w and "Body" in w
               for w in c.warnings), c.warnings
    assert np.all(np.isfinite(c.part("Body").vertices))
    c = generate_demo(DemoOptions(faces=2000))
    c.part("Body").vertices[0] = 1e31  # too far out to measure: refused, naming the mesh
    with pytest.raises(InputError, match="Body"):
        check_geometry(c)
    c = generate_demo(DemoOptions(faces=2000))
    body = c.part("Body")
    body.faces = np.concatenate([body.faces, [[0, 0, 1], [2, 2, 2]]])
    c.part("Face").faces = c.part("Face").faces[:0]
    check_geometry(c)
    assert any("zero-area" in w and "Body" in w for w in c.warnings)
    assert any("Face" in w and "no triangles" in w for w in c.warnings)
    assert "Face" not in [p.name for p in c.parts]


def test_a_forked_child_renders_after_its_parent_used_the_ray_threads():
    """A fork copies the embree thread pool without its threads: the child makes its own instead of waiting on
    work nobody takes (a process pool that forks after a render hung here)."""
    import subprocess
    import sys

    script = ("import os, sys\n"
              "from kirikomi_assets.demo import DemoOptions, generate_demo\n"
              "from kirikomi_assets.pipeline import build_setup\n"
              "from kirikomi_assets.highlight import HighlightParams\n"
              "from kirikomi_assets.masks import MaskOptions\n"
              "from kirikomi_assets.render.camera import named_camera\n"
              "from kirikomi_assets.render.renderer import RenderOptions, render_view\n"
              "from kirikomi_assets.render.scene import RenderScene\n"
              "ch = generate_demo(DemoOptions(faces=3000))\n"
              "_, setup = build_setup(ch, HighlightParams(), mask_options=MaskOptions(size=64))\n"
              "scene = RenderScene(ch, setup)\n"
              "cam = named_camera('front', setup.frame, setup.sphere)\n"
              "big = RenderOptions(width=256, height=256, fused=False)  # 65k rays: split over the pool\n"
              "render_view(scene, setup, cam, big)\n"
              "pid = os.fork()\n"
              "if pid == 0:\n"
              "    render_view(scene, setup, cam, big)\n"
              "    os._exit(0)\n"
              "_, status = os.waitpid(pid, 0)\n"
              "sys.exit(os.waitstatus_to_exitcode(status))\n")
    ran = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert ran.returncode == 0, ran.stderr
