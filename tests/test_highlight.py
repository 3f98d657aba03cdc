"""The thesis formulas (2.1)-(2.9): known values, the open cases we decided, and invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.errors import ParameterError
from kirikomi_assets.highlight import (
    KB_DEGENERATE_DELTA,
    HighlightParams,
    band_inside,
    band_signed_distance,
    parse_color,
    view_terms,
)

A = np.array([0.0, 1.0, 0.0])
B = np.array([0.0, 0.0, 1.0])
Y = np.array([0.0, 1.0, 0.0])
P = np.zeros(3)


def orbit(yaw_deg: float, pitch_deg: float, dist: float = 5.0):
    """Camera position, up and forward for an orbit around P (yaw from B towards G = A x B)."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    G = np.cross(A, B)
    d = math.cos(p) * (math.cos(y) * B + math.sin(y) * G) + math.sin(p) * A
    eye = P + dist * d
    forward = -d
    right = np.cross(forward, A)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return eye, up, forward


def terms_for(params, yaw, pitch, head_up=A, head_forward=B):
    eye, up, forward = orbit(yaw, pitch)
    return view_terms(params, head_up, head_forward, Y, eye, P, up, forward)


def test_front_view_has_the_full_length_and_no_pitch_shift():
    params = HighlightParams(profile_length=0.3)
    t = terms_for(params, 0, 0)
    assert t.k == pytest.approx(0.0, abs=1e-12)
    assert t.f == pytest.approx(params.offset)
    assert t.m == pytest.approx(0.0, abs=1e-12)  # K^.B = -1: front
    # F = E x A points to screen right for a camera in front looking at the face
    assert t.cut_direction == pytest.approx([1.0, 0.0, 0.0])


def test_side_view_keeps_profile_length_and_paper_back_equals_side():
    params = HighlightParams(profile_length=0.3)
    side = terms_for(params, 90, 0)
    back = terms_for(params, 180, 0)
    assert side.m == pytest.approx(1 - 0.3)
    assert back.m == pytest.approx(side.m)  # eq. (2.9) as printed: the back is as short as the side


def test_mirrored_mode_makes_the_back_as_long_as_the_front():
    params = HighlightParams(profile_length=0.3, width_mode="mirrored")
    assert terms_for(params, 180, 0).m == pytest.approx(terms_for(params, 0, 0).m, abs=1e-12)
    assert terms_for(params, 90, 0).m == pytest.approx(0.7)


def test_pitch_moves_the_band_and_limits_clamp_it():
    params = HighlightParams(offset=0.4, upper_limit=0.6, lower_limit=0.2)
    below = terms_for(params, 0, -30)  # camera below: face seen looking up
    above = terms_for(params, 0, 30)
    assert below.k == pytest.approx(math.sin(math.radians(30)) * math.cos(math.radians(30)))
    assert above.k == pytest.approx(-below.k)
    assert below.f == pytest.approx(0.6)  # 0.4 + 0.433 clamped at i
    assert above.f == pytest.approx(0.2)  # 0.4 - 0.433 clamped at j
    small = terms_for(params, 0, -5)
    assert params.lower_limit < small.f < params.upper_limit


def test_cut_side_left_mirrors_the_cut_direction():
    right = terms_for(HighlightParams(), 30, 10)
    left = terms_for(HighlightParams(cut_side="left"), 30, 10)
    assert left.cut_direction == pytest.approx(-right.cut_direction)


def _normals_grid(n=64):
    theta = np.linspace(0, math.pi, n)
    phi = np.linspace(-math.pi, math.pi, 2 * n)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    return np.stack([np.sin(th) * np.sin(ph), np.cos(th), np.sin(th) * np.cos(ph)])  # (3, n, 2n)


def test_band_is_widest_at_the_cut_start_and_ends_at_the_cut():
    params = HighlightParams(width=0.3, offset=0.0, cut=0.2, lower_limit=-0.5, upper_limit=0.5)
    t = terms_for(params, 0, 0)
    # along the equator (A.N = 0 = f) the half-width is e*g/2 with g = (F.N + 1)/2 - n
    x = np.linspace(-1, 1, 201)
    normals = np.stack([x, np.zeros_like(x), np.sqrt(1 - x**2)])
    s = band_signed_distance(normals, A, t, params)
    expected = 0.3 * np.minimum((x + 1) / 2 - 0.2, 1) / 2
    assert s == pytest.approx(expected, abs=1e-12)
    inside = s > 0
    assert not inside[x < -0.6 + 1e-9].any() and inside[x > -0.59].all()


def test_hard_test_matches_equation_2_1_literally():
    params = HighlightParams(width=0.4, offset=0.3, cut=0.1, profile_length=0.6)
    t = terms_for(params, 35, 12)
    n = _normals_grid().reshape(3, -1)
    l_term = (t.cut_direction @ n + 1) / 2
    g = np.minimum(l_term - t.m - params.cut, 1)
    d = A @ n
    literal = (-params.width * g / 2 + t.f < d) & (d < params.width * g / 2 + t.f)
    assert np.array_equal(band_inside(n, A, t, params), literal)


def test_zero_width_and_equal_limits_are_finite():
    params = HighlightParams(width=0.0, upper_limit=0.3, lower_limit=0.3)
    t = terms_for(params, 10, 50)
    s = band_signed_distance(_normals_grid(), A, t, params)
    assert np.isfinite(s).all() and not (s > 0).any()
    assert t.f == 0.3


def test_camera_looking_along_the_head_up_axis_is_finite_and_continuous():
    params = HighlightParams()
    n = _normals_grid()
    limit = terms_for(params, 0, 90 - 1e-12)
    prev = None
    for eps in (1e-1, 1e-2, 1e-3, 1e-6, 1e-9, 1e-12):
        t = terms_for(params, 0, 90 - math.degrees(eps))
        s = band_signed_distance(n, A, t, params)
        assert np.isfinite(s).all()
        if prev is not None:
            # |K| ~ eps: below delta the K^.B term fades linearly, so successive steps move less and less
            assert abs(t.kb) <= abs(prev.kb) + 1e-12
        prev = t
    assert abs(limit.kb) < 1e-9
    assert np.linalg.norm(limit.cut_direction) < 1e-9  # F -> 0: l -> 1/2, an even ring


def test_kb_is_the_thesis_value_wherever_k_is_longer_than_delta():
    """K^.B (eq. 2.9) is blended only below |K| = delta; at and above it the printed formula holds exactly."""
    params = HighlightParams()
    for yaw in (0.0, 30.0, 90.0, 150.0, 180.0):
        for pitch in (0.0, 45.0, 80.0, 89.0, 89.4):
            t = terms_for(params, yaw, pitch)
            k_length = math.cos(math.radians(pitch))  # |K| of a unit camera forward pitched by this much
            if k_length >= KB_DEGENERATE_DELTA:
                assert t.kb == pytest.approx(-math.cos(math.radians(yaw)), abs=1e-9), (yaw, pitch)
            else:
                assert abs(t.kb) < 1.0


@settings(max_examples=60, deadline=None, derandomize=True)
@given(yaw=st.floats(-180, 180), pitch=st.floats(-89.9, 89.9), roll=st.floats(-180, 180),
       axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3), angle=st.floats(-math.pi, math.pi))
def test_rotating_character_and_camera_together_changes_nothing(yaw, pitch, roll, axis, angle):
    """Invariant: the band depends on the camera relative to the head, not on world orientation.

    The world up Y is rotated too (it plays the head's world frame in eq. 2.4).
    """
    axis = np.asarray(axis)
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
    params = HighlightParams()
    eye, up, forward = orbit(yaw, pitch)
    c, s_ = math.cos(math.radians(roll)), math.sin(math.radians(roll))
    right = np.cross(forward, up)
    up = c * up + s_ * right
    t0 = view_terms(params, A, B, Y, eye, P, up, forward)
    t1 = view_terms(params, R @ A, R @ B, R @ Y, R @ eye, R @ P, R @ up, R @ forward)
    n = _normals_grid(16).reshape(3, -1)
    s0 = band_signed_distance(n, A, t0, params)
    s1 = band_signed_distance(R @ n, R @ A, t1, params)
    assert np.allclose(s0, s1, atol=1e-9)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(yaw=st.floats(-180, 180), pitch=st.floats(-90, 90), width=st.floats(0, 2), cut=st.floats(-1, 2),
       r=st.floats(0, 1), mode=st.sampled_from(["paper", "mirrored"]))
def test_signed_distance_is_finite_for_any_view_and_parameters(yaw, pitch, width, cut, r, mode):
    params = HighlightParams(width=width, cut=cut, profile_length=r, width_mode=mode)
    eye, up, forward = orbit(yaw, pitch)
    if np.linalg.norm(np.cross(forward, A)) < 1e-12:
        up = B.copy()
    t = view_terms(params, A, B, Y, eye, P, up, forward)
    s = band_signed_distance(_normals_grid(12).astype(np.float32), A, t, params)
    assert s.dtype == np.float32 and np.isfinite(s).all()
    assert math.isfinite(t.m) and math.isfinite(t.f)


@pytest.mark.parametrize("values, needle", [
    ({"width": -0.1}, "width"),
    ({"upper_limit": 0.1, "lower_limit": 0.5}, "upper_limit"),
    ({"opacity": 1.5}, "opacity"),
    ({"opacity": -0.1}, "opacity"),
    ({"width_mode": "sideways"}, "width_mode"),
    ({"cut_side": "up"}, "cut_side"),
    ({"profile_length": 2}, "profile_length"),
    ({"color": [1, 2, 0]}, "color"),
    ({"colour": [1, 1, 1]}, "colour"),
    ({"width": float("nan")}, "width"),
    ({"e": 0.2, "width": 0.3}, "width"),
])
def test_bad_parameters_are_refused_with_their_name(values, needle):
    with pytest.raises(ParameterError, match=needle):
        HighlightParams.from_dict(values)


def test_thesis_symbols_are_aliases():
    p = HighlightParams.from_dict({"e": 0.2, "h": 0.1, "i": 0.5, "j": -0.5, "n": 0.3, "r": 0.9})
    assert (p.width, p.offset, p.upper_limit, p.lower_limit, p.cut, p.profile_length) == (0.2, 0.1, 0.5, -0.5,
                                                                                          0.3, 0.9)


def test_hex_colours_are_srgb_and_converted_to_linear():
    assert parse_color("#ffffff") == pytest.approx((1.0, 1.0, 1.0))
    assert parse_color("#808080")[0] == pytest.approx(0.2158605, abs=1e-6)
    assert parse_color("0.1,0.2,0.3") == (0.1, 0.2, 0.3)
    with pytest.raises(ParameterError, match="color"):
        parse_color("#12345")


def test_degenerate_camera_inputs_are_refused():
    params = HighlightParams()
    with pytest.raises(ParameterError, match="up vector C is zero"):
        view_terms(params, A, B, Y, [0, 0, 5], P, [0, 0, 0], [0, 0, -1])
    with pytest.raises(ParameterError, match="head position"):
        view_terms(params, A, B, Y, P, P, [0, 1, 0], [0, 0, -1])
