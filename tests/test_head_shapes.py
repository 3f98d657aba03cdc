"""What the head's shape tells the fit where names and rigs do not: the neck of a body with its head modelled in
(no head joint), ears and horns sticking out of the head mesh, and hair rigged to the head joint that hangs
off the head as tails or a ponytail; and what validate says of such setups."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.demo import DemoOptions, generate_demo
from kirikomi_assets.fit import detect_and_fit

from .test_orientation import _ellipsoid


def _merged_body(character):
    """The character with its head, face and body in one mesh called 'Body' and no head joint: what a static
    export (a scan, a store model) often is."""
    from kirikomi_assets.character import MeshPart

    pieces = [character.part(n) for n in ("Head", "Face", "Body")]
    start = np.cumsum([0] + [len(p.vertices) for p in pieces])[:-1]
    body = MeshPart("Body", "/Character/Body", np.concatenate([p.vertices for p in pieces]),
                    np.concatenate([p.faces + s for p, s in zip(pieces, start, strict=True)]), material=3,
                    usd_path="/Character/Body")
    character.parts = [p for p in character.parts if p.name not in ("Head", "Face", "Body")] + [body]
    character.head_hint.joint_position = None
    return character


@pytest.mark.parametrize("extra", ["none", "twin tails", "long twin tails", "ponytail"])
def test_without_a_head_mesh_or_joint_the_neck_tells_where_the_head_starts(extra):
    """No mesh named head or face and no joint (the head modelled into the body): the sphere was fitted to the
    upper half of the hair, 1.9x the head with twin tails beside it, 1.46x with long ones. The body's narrowest
    cut between the head and the shoulders is the neck; the skin above it is the head's."""
    from kirikomi_assets.character import MeshPart

    plain = detect_and_fit(generate_demo())
    c, r = plain.sphere.center, plain.sphere.radius
    character = _merged_body(generate_demo())
    pieces = {"none": [],
              "twin tails": [(c + [s * 1.55 * r, -0.3 * r, -0.2 * r], [0.4 * r, 1.2 * r, 0.4 * r]) for s in (-1, 1)],
              "long twin tails": [(c + [s * 1.3 * r, -2.5 * r, -0.2 * r], [0.3 * r, 2.5 * r, 0.3 * r])
                                  for s in (-1, 1)],
              "ponytail": [(c + [0, -1.5 * r, -1.1 * r], [0.3 * r, 1.6 * r, 0.3 * r])]}[extra]
    for k, (centre, radii) in enumerate(pieces):
        v, f = _ellipsoid(centre, radii, 30)
        character.parts.append(MeshPart(name=f"Hair_{k}", path=f"/Hair_{k}", vertices=v, faces=f,
                                        material=character.part("Hair").material))
    fit = detect_and_fit(character)
    assert "skin above the neck (of 'Body')" in fit.method and "no head joint" in fit.method, fit.method
    assert abs(fit.sphere.radius / r - 1) < 0.06, fit.method
    assert np.linalg.norm(fit.sphere.center - c) / r < 0.1, fit.method


def _stacked_body(head_height: float, neck: float, rings: int, seed: int):
    """A figure of ellipsoids (head, neck, torso, two legs) whose head is ``head_height`` tall (the body below
    scales with it: chibi to adult), tessellated with ``rings`` latitude rings each, turned about the vertical by
    up to 30 degrees: (triangles (T, 3, 3), the height of the neck's middle)."""
    rng = np.random.default_rng(seed)
    head_r = head_height / 2
    torso_h = 3.0 * head_height
    neck_top = 1.0
    pieces = [((0, neck_top + head_r * 0.9, 0), (head_r * 0.85, head_r, head_r * 0.9)),
              ((0, neck_top - neck / 2, 0), (head_r * 0.35, neck / 2 + 0.2 * head_r, head_r * 0.35)),
              ((0, neck_top - neck - torso_h / 2, 0), (head_r * 2.0, torso_h / 2, head_r * 1.1))]
    for s in (-1, 1):
        pieces.append(((s * head_r * 0.9, neck_top - neck - torso_h - torso_h / 2, 0),
                       (head_r * 0.5, torso_h / 1.8, head_r * 0.5)))
    turn = rng.uniform(-np.pi / 6, np.pi / 6)
    rotation = np.array([[np.cos(turn), 0, np.sin(turn)], [0, 1, 0], [-np.sin(turn), 0, np.cos(turn)]])
    triangles = []
    for centre, radii in pieces:
        v, f = _ellipsoid(centre, radii, rings)
        triangles.append((v @ rotation.T)[f])
    return np.concatenate(triangles), neck_top - neck / 2


@settings(max_examples=25, deadline=None)
@given(head_height=st.floats(0.1, 0.4), neck=st.floats(0.02, 0.12), rings=st.integers(6, 40),
       seed=st.integers(0, 10_000))
def test_the_neck_is_found_whatever_the_proportions_and_tessellation(head_height, neck, rings, seed):
    """Chibi to adult proportions, a short or long neck, 6 to 40 rings of vertices per piece (a slice between
    two sparse rings must not look narrow: the cuts come from the edges), a turn about the vertical."""
    from kirikomi_assets.fit import neck_point
    from kirikomi_assets.setup import HeadFrame

    triangles, middle = _stacked_body(head_height, neck, rings, seed)
    point = neck_point(triangles, HeadFrame(up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0])))
    assert point is not None
    assert abs(point[1] - middle) < neck / 2 + 0.25 * head_height, (point, middle)
    assert np.hypot(point[0], point[2]) < 0.05 * head_height


def test_a_vertex_flung_to_infinity_does_not_hide_the_neck():
    """One NaN or infinite vertex made the body's height range non-finite and the neck was given up."""
    from kirikomi_assets.fit import neck_point
    from kirikomi_assets.setup import HeadFrame

    frame = HeadFrame(up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    triangles, _ = _stacked_body(0.25, 0.06, 20, 1)
    clean = neck_point(triangles, frame)
    triangles[5, 1, 1], triangles[9, 0, 0] = np.inf, np.nan
    assert clean is not None and np.allclose(neck_point(triangles, frame), clean, atol=0.01)


def test_a_head_without_shoulders_has_no_neck():
    """A bust cut at the neck, or a head alone: nothing below is wider, so no neck is claimed (the hair fit
    stands)."""
    from kirikomi_assets.fit import neck_point
    from kirikomi_assets.setup import HeadFrame

    frame = HeadFrame(up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    head, head_f = _ellipsoid((0, 1.5, 0), (0.09, 0.11, 0.1), 24)
    neck, neck_f = _ellipsoid((0, 1.36, 0), (0.04, 0.08, 0.04), 12)
    assert neck_point(head[head_f], frame) is None
    assert neck_point(np.concatenate([head[head_f], neck[neck_f]]), frame) is None


def _pointed_ear(base, tip, width: float, n: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """A flattened cone from an elliptic base around ``base`` (``width`` tall, a third as thick) to ``tip``."""
    base, tip = np.asarray(base, float), np.asarray(tip, float)
    angle = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = base + np.stack([np.zeros(n), 0.5 * width * np.sin(angle), width / 6 * np.cos(angle)], axis=1)
    vertices = np.concatenate([ring, [tip, base]])
    faces = [[k, (k + 1) % n, n] for k in range(n)] + [[(k + 1) % n, k, n + 1] for k in range(n)]
    return vertices, np.asarray(faces)


@settings(max_examples=12, deadline=None)
@given(length=st.floats(0.5, 1.1), back=st.floats(-0.3, 0.6), lift=st.floats(-0.1, 0.5), n=st.integers(4, 16),
       one_side=st.booleans())
def test_elf_ears_modelled_into_the_head_mesh_do_not_widen_the_sphere(length, back, lift, n, one_side):
    """Long pointed ears in the head mesh reached up to 2x the head's half-width sideways, and the sphere (the
    larger horizontal half-extent) grew with them: the band slid off the hair's sides. Directions round the
    head's axis that reach far farther than the head does in most hold the ear, which the extents leave out."""
    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000)))
    c, r = plain.sphere.center, plain.sphere.radius
    character = generate_demo(DemoOptions(faces=6000))
    head = character.part("Head")
    vertices, faces, count = [head.vertices], [head.faces], len(head.vertices)
    for side in (1,) if one_side else (-1, 1):
        base = c + [side * 0.85 * r, -0.25 * r, 0.0]
        v, f = _pointed_ear(base, base + [side * length * r, lift * r, -back * r], 0.35 * r, n)
        vertices.append(v)
        faces.append(f + count)
        count += len(v)
    head.vertices, head.faces = np.concatenate(vertices), np.concatenate(faces)
    fit = detect_and_fit(character)
    assert fit.sphere.radius == pytest.approx(r, rel=0.03), fit.method
    assert np.linalg.norm(fit.sphere.center - c) / r < 0.05


def test_a_head_wider_than_deep_keeps_its_width():
    """A face shell wider than it is deep reaches farther sideways over its whole height: that is the head's
    width, not an ear, and it still sizes the sphere."""
    from kirikomi_assets.fit import protrusions

    v, _ = _ellipsoid((0, 0, 0), (1.5, 1.2, 1.0), 24)
    assert not protrusions(v).any()


def test_validate_checks_a_jointless_setup_against_the_neck():
    """Without a head joint the gate had nothing to say of a sphere fitted over the head (to a hat): the neck
    stands in for the joint. The fitted setup passes; the same sphere moved up by 1.2 radii does not."""
    import dataclasses

    from kirikomi_assets.parameters import HighlightParams
    from kirikomi_assets.pipeline import build_setup
    from kirikomi_assets.setup import Sphere
    from kirikomi_assets.validate import ValidateOptions, validate_setup

    character = _merged_body(generate_demo(DemoOptions(faces=6000)))
    _, setup = build_setup(character, HighlightParams())
    options = ValidateOptions(rules=("setup-sane",), sweep=("yaw=0", "pitch=0"), size=48, keep_images=False)
    assert validate_setup(character, setup, options)["findings"] == []
    lifted = dataclasses.replace(setup, sphere=Sphere(center=setup.sphere.center + 1.2 * setup.sphere.radius
                                                      * setup.frame.up, radius=setup.sphere.radius))
    messages = [f["message"] for f in validate_setup(character, lifted, options)["findings"]]
    assert any(m.startswith("the neck (where the body narrows below the head) lies") for m in messages), messages


def _rigged_on_head(extra: str):
    """The rigged fixture with all its hair skinned to the head joint (a simple rig: hair without bones of its
    own), plus ``extra`` hair on that joint: twin tails beside the head or a high ponytail out at the back."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.io import load

    from .conftest import FIXTURES

    character = load(FIXTURES / "variants" / "animated.glb")
    head_joint = next(k for k, j in enumerate(character.joints) if j.name == "Head")
    hair = character.part("Hair")
    hair.skin_joints = np.full_like(hair.skin_joints, head_joint)
    fit = detect_and_fit(load(FIXTURES / "variants" / "animated.glb"))
    c, r = fit.sphere.center, fit.sphere.radius
    pieces = {"none": [],
              "twin tails": [(c + [s * 1.55 * r, -0.3 * r, -0.2 * r], [0.4 * r, 1.2 * r, 0.4 * r]) for s in (-1, 1)],
              "ponytail": [(c + [0, 0.3 * r, -1.9 * r], [0.3 * r, 0.35 * r, 1.1 * r])],
              "long hair behind": [(c + [0, -2.4 * r, -0.9 * r], [0.9 * r, 1.8 * r, 0.3 * r])]}[extra]
    for k, (centre, radii) in enumerate(pieces):
        v, f = _ellipsoid(centre, radii, 24)
        joints, weights = np.zeros((len(v), 4), np.int64), np.zeros((len(v), 4))
        joints[:, 0], weights[:, 0] = head_joint, 1.0
        character.parts.append(MeshPart(name=f"Hair_{k}", path=f"/Hair_{k}", vertices=v, faces=f,
                                        material=hair.material, skin_joints=joints, skin_weights=weights))
    return character, fit


@pytest.mark.parametrize("extra", ["none", "twin tails", "ponytail", "long hair behind"])
def test_hair_rigged_to_the_head_joint_does_not_size_the_sphere_where_it_hangs_off_the_head(extra):
    """Every hair vertex skinned to the head joint counted as scalp however far it reached: twin tails on that
    joint made the sphere 2.1x the head and 1.1 radii off, a ponytail 1.7x, and validate passed them. Scalp hair
    below the head (half a radius under the centre) and hair sticking out round the skull's axis (1.5x farther
    than most of it) no longer count."""
    character, plain = _rigged_on_head(extra)
    fit = detect_and_fit(character)
    assert fit.sphere.radius == pytest.approx(plain.sphere.radius, rel=0.05), fit.method
    assert np.linalg.norm(fit.sphere.center - plain.sphere.center) / plain.sphere.radius < 0.08, fit.method


def test_validate_passes_a_correct_sphere_beside_twin_tails_and_flags_one_fitted_to_the_eyes():
    """setup-sane measured the radius against the whole hair's bounds: twin tails or a ponytail made a correct
    sphere 0.4-0.5x of it and the gate failed the good setup. The nearest hair is what a correct sphere has on
    its surface; a sphere fitted to the eyes has it two radii away."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.parameters import HighlightParams
    from kirikomi_assets.pipeline import FitOptions, build_setup
    from kirikomi_assets.validate import ValidateOptions, validate_setup

    character = generate_demo(DemoOptions(faces=6000))
    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000)))
    c, r = plain.sphere.center, plain.sphere.radius
    for s in (-1, 1):
        v, f = _ellipsoid(c + [s * 2.0 * r, -0.8 * r, -0.2 * r], [0.45 * r, 1.8 * r, 0.45 * r], 20)
        character.parts.append(MeshPart(name=f"Hair_Tail_{s}", path=f"/Tail{s}", vertices=v, faces=f,
                                        material=character.part("Hair").material))
    _, setup = build_setup(character, HighlightParams())
    options = ValidateOptions(rules=("setup-sane",), sweep=("yaw=0", "pitch=0"), size=48, keep_images=False)
    assert validate_setup(character, setup, options)["findings"] == []
    # the sphere fitted to the eyes and mouth (asked for by hand: detection no longer takes them for a skull)
    _, eyes = build_setup(character, HighlightParams(), FitOptions(head="Face"))
    assert eyes.sphere.radius < 0.6 * r
    messages = [f["message"] for f in validate_setup(character, eyes, options)["findings"]]
    assert any("the nearest 5 % of the hair's surface lie" in m for m in messages), messages


def test_a_whole_character_in_one_mesh_named_for_its_hair_is_refused_not_used_as_hair():
    """One mesh for everything with an atlas material called Body_Hair_Atlas: the whole character was hair and
    the band lay on the face and arms. Spanning 12 head radii across (arms out), it is not hair; with nothing
    else named hair, detection says so by name."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.errors import DetectionError

    character = generate_demo(DemoOptions(faces=6000))
    r = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere.radius
    arms = [_ellipsoid([s * 0.45, 1.30, 0.0], [0.33, 0.04, 0.04], 12) for s in (-1, 1)]
    pieces = [(p.vertices, p.faces) for p in character.parts] + arms
    start = np.cumsum([0] + [len(v) for v, _ in pieces])[:-1]
    everything = MeshPart("Character_mesh", "/Character_mesh", np.concatenate([v for v, _ in pieces]),
                          np.concatenate([f + s for (_, f), s in zip(pieces, start, strict=True)]), material=0)
    character.parts = [everything]
    character.materials[0].name = "Body_Hair_Atlas"
    assert np.ptp(everything.vertices[:, 0]) / r > 10
    with pytest.raises(DetectionError, match=r"spans .* head radii from side to side .* the whole character"):
        detect_and_fit(character)


def test_densely_meshed_tails_do_not_hide_a_sparsely_meshed_cap_from_the_gate():
    """The nearest hair was the nearest 5 % of its vertices: 6,400 vertices of twin tails beside a 72-vertex
    cap made a correct sphere look 1.7 radii from its hair. The surface is what counts, by area."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.rules import _nearest_hair

    character = generate_demo(DemoOptions(faces=6000))
    fit = detect_and_fit(generate_demo(DemoOptions(faces=6000)))
    c, r = fit.sphere.center, fit.sphere.radius
    cap = character.part("Hair")
    cap.vertices, cap.faces = _ellipsoid(c, [0.98 * r, 0.98 * r, 0.98 * r], 6)
    cap.uvs = cap.normals = cap.rest_vertices = None
    for k, side in enumerate((-1, 1)):
        v, f = _ellipsoid(c + [side * 1.8 * r, -0.3 * r, 0.0], [0.3 * r, 1.2 * r, 0.3 * r], 57)
        character.parts.append(MeshPart(name=f"Tail_{k}", path=f"/Tail_{k}", vertices=v, faces=f))
    assert sum(len(p.used_vertices) for p in character.parts if p.name.startswith("Tail")) > 80 * len(cap.used_vertices)
    gap = _nearest_hair(character, ["Hair", "Tail_0", "Tail_1"], c) / r
    assert gap < 1.2, gap


def test_a_config_naming_the_retired_min_radius_ratio_is_warned_about_not_refused():
    """Studio configs written for the earlier setup-sane set min_radius_ratio; it was replaced by max_hair_gap."""
    from kirikomi_assets.errors import KirikomiWarning
    from kirikomi_assets.rules import SetupSane
    from kirikomi_assets.validation_api import rule_settings

    config = {"rules": {"setup-sane": {"thresholds": {"min_radius_ratio": 0.5, "max_hair_gap": 1.7}}}}
    with pytest.warns(KirikomiWarning, match="min_radius_ratio' is retired .* max_hair_gap"):
        _, thresholds = rule_settings(SetupSane(), config)
    assert thresholds["max_hair_gap"] == 1.7 and "min_radius_ratio" not in thresholds


@pytest.mark.parametrize("lift", [0.06, 0.12, 0.2])
def test_a_halo_over_a_jointless_head_is_neither_neck_nor_skull(lift):
    """Something wider than the crown held above the head (a halo, hands on it, a sword overhead) made the
    crown the narrowest cut with a wider one above it: the 'neck' sat at the top of the head and the sphere
    came out a third of the head. Cuts above the hair's top are not the body's, and the skin above the neck
    stops at the hair's top."""
    from kirikomi_assets.character import MeshPart

    plain = detect_and_fit(generate_demo())
    c, r = plain.sphere.center, plain.sphere.radius
    character = _merged_body(generate_demo())
    top = max(float(p.used_vertices[:, 1].max()) for p in character.parts)
    v, f = _ellipsoid([c[0], top + lift, c[2]], [0.9 * r, 0.05 * r, 0.9 * r], 24)
    character.parts.append(MeshPart(name="Halo", path="/Halo", vertices=v, faces=f, material=3))
    fit = detect_and_fit(character)
    assert "skin above the neck" in fit.method, fit.method
    assert abs(fit.sphere.radius / r - 1) < 0.06 and np.linalg.norm(fit.sphere.center - c) / r < 0.1, fit.method


def test_two_characters_in_one_file_are_warned_about():
    """Two characters side by side got one sphere over both heads and process said nothing (validate failed
    it). Head meshes that lie apart are reported, and process warns."""
    import warnings

    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.errors import KirikomiWarning
    from kirikomi_assets.parameters import HighlightParams
    from kirikomi_assets.pipeline import build_setup

    character = generate_demo(DemoOptions(faces=6000))
    assert detect_and_fit(character).warnings == []
    twin = generate_demo(DemoOptions(faces=6000, seed=1))
    for part in twin.parts:
        character.parts.append(MeshPart(name=f"{part.name}_2", path=f"{part.path}_2", faces=part.faces, uvs=part.uvs,
                                        vertices=part.vertices + [1.2, 0, 0], material=part.material))
    fit = detect_and_fit(character)
    assert len(fit.warnings) == 1 and "two characters" in fit.warnings[0] and "'Head_2'" in fit.warnings[0]
    assert "lie in 2 places apart" in fit.warnings[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", KirikomiWarning)
        build_setup(character, HighlightParams())
    assert any("two characters in one file" in str(w.message) for w in caught)


def test_hair_pieces_that_touch_only_through_the_head_are_one_character():
    """A fringe and a bun with the scalp between them left out were 'two characters in one file?': only the hair
    meshes were compared with each other. The head joins them."""
    from kirikomi_assets.character import MeshPart

    character = generate_demo(DemoOptions(faces=6000))
    hair = character.part("Hair")
    sphere = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere
    forward = (hair.vertices[hair.faces].mean(axis=1) - sphere.center) @ [0, 0, 1] / sphere.radius
    character.parts.remove(hair)
    for name, keep in (("Hair_Front", forward > 0.9), ("Hair_Back", forward < -0.9)):
        character.parts.append(MeshPart(name=name, path=f"/Character/{name}", vertices=hair.vertices,
                                        faces=hair.faces[keep], uvs=hair.uvs, material=hair.material))
    fit = detect_and_fit(character)
    assert sorted(fit.hair_parts) == ["Hair_Back", "Hair_Front"]
    assert not [w for w in fit.warnings if "apart" in w], fit.warnings


def test_a_head_mesh_exported_with_its_neck_and_shoulders_is_cut_at_its_neck():
    """A bust: the head mesh held the neck and the top of the torso, whose width sized the sphere (1.23x, 0.31
    radii off, validate passed). The head mesh's own narrowest cut between head and shoulders is its neck."""
    from kirikomi_assets.character import MeshPart

    plain = detect_and_fit(generate_demo())
    character = generate_demo()
    head, body = character.part("Head"), character.part("Body")
    keep = body.vertices[body.faces].min(axis=1)[:, 1] > 1.18  # the torso's top, with the neck
    bust = np.concatenate([head.vertices, body.vertices])
    faces = np.concatenate([head.faces, body.faces[keep] + len(head.vertices)])
    character.parts = [MeshPart("Head", "/Head", bust, faces, material=head.material) if p is head else
                       (p.subset(~keep, "Body", "/Body") if p is body else p) for p in character.parts]
    fit = detect_and_fit(character)
    assert "above its neck" in fit.method, fit.method
    assert fit.sphere.radius == pytest.approx(plain.sphere.radius, rel=0.03)
    assert np.linalg.norm(fit.sphere.center - plain.sphere.center) / plain.sphere.radius < 0.05


def test_eyes_and_mouth_named_face_do_not_stand_for_a_skull_modelled_into_the_body():
    """The head in the body mesh and only the eyes and mouth called Face: the sphere was fitted to the eyes
    (0.46x, validate caught it, process was silent). Far narrower than the hair, they are not the skull; the
    skin above the neck is."""
    plain = detect_and_fit(generate_demo())
    character = _merged_body(generate_demo())
    face = generate_demo().part("Face")
    character.parts.append(face)
    fit = detect_and_fit(character)
    assert "not the head" in next(c.reason for c in fit.candidates if c.part == "Face")
    assert "skin above the neck" in fit.method, fit.method
    assert fit.sphere.radius == pytest.approx(plain.sphere.radius, rel=0.06), fit.method
    assert np.linalg.norm(fit.sphere.center - plain.sphere.center) / plain.sphere.radius < 0.1


def test_a_mask_or_glasses_named_after_the_face_is_not_the_face():
    from kirikomi_assets.character import MeshPart

    character = generate_demo()
    face = character.part("Face")
    character.parts.append(MeshPart(name="Face_Mask", path="/Face_Mask", vertices=face.vertices + [0, -0.05, 0.02],
                                    faces=face.faces, material=face.material))
    fit = detect_and_fit(character)
    assert "Face_Mask" not in fit.head_parts
    assert "worn on the head or face ('mask')" in next(c.reason for c in fit.candidates if c.part == "Face_Mask")


def _face_shell(character, fit, behind: float):
    """``character`` with its head mesh cut to a face shell: the faces in front of ``behind`` radii (along B) of the
    fitted centre and below the hairline (0.4 radii over it): the skull the hair covers is not modelled."""
    c, r = fit.sphere.center, fit.sphere.radius
    head = character.part("Head")
    rel = head.rest[head.faces].mean(axis=1) - c
    keep = (rel @ fit.frame.forward > behind * r) & (rel @ fit.frame.up < 0.4 * r)
    character.parts[character.parts.index(head)] = head.subset(keep, "Head", head.path)
    return character


@pytest.mark.parametrize("tails", [False, True])
@pytest.mark.parametrize("behind", [0.0, 0.2])
@pytest.mark.parametrize("rigged", [False, True])
def test_a_face_without_the_back_of_its_skull_is_not_taken_for_a_whole_head(behind, rigged, tails):
    """A head mesh modelled as a face shell (the hair covers where the skull would be) put the sphere's centre
    0.27-0.38 radii forward (rigged: validate passed it) or 0.6-1.8 radii off (static); the hair outlines the
    skull there, twin tails beside it left out."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.io import load

    from .conftest import FIXTURES

    source = (lambda: load(FIXTURES / "variants" / "animated.glb")) if rigged else generate_demo
    plain = detect_and_fit(source())
    character = _face_shell(source(), plain, behind)
    c, r = plain.sphere.center, plain.sphere.radius
    for s in (-1, 1) if tails else ():
        v, f = _ellipsoid(c + [s * 2.0 * r, -0.8 * r, -0.2 * r], [0.45 * r, 1.8 * r, 0.45 * r], 20)
        character.parts.append(MeshPart(name=f"Hair_Tail_{s}", path=f"/Tail{s}", vertices=v, faces=f,
                                        material=character.part("Hair").material))
    fit = detect_and_fit(character)
    assert "as deep as it is wide" in fit.method
    assert fit.sphere.radius == pytest.approx(plain.sphere.radius, rel=0.05), fit.method
    assert np.linalg.norm(fit.sphere.center - plain.sphere.center) / plain.sphere.radius < 0.1, fit.method


def _apart_pair_by_pair(parts):
    """The grouping as first written, one pair at a time: the reference for :func:`fit.apart`."""
    boxes = [(p.used_vertices.min(axis=0), p.used_vertices.max(axis=0)) for p in parts if len(p.faces)]
    names = [p.name for p in parts if len(p.faces)]
    group = list(range(len(boxes)))

    def root(k):
        while group[k] != k:
            k = group[k]
        return k

    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (lo_i, hi_i), (lo_j, hi_j) = boxes[i], boxes[j]
            grow = 0.25 * max(float(np.linalg.norm(hi_i - lo_i)), float(np.linalg.norm(hi_j - lo_j)))
            if np.all(lo_i - grow <= hi_j) and np.all(lo_j - grow <= hi_i):
                group[root(i)] = root(j)
    out = {}
    for k, name in enumerate(names):
        out.setdefault(root(k), []).append(name)
    return sorted(sorted(g) for g in out.values())


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31), count=st.integers(1, 40), spread=st.floats(0.5, 20.0))
def test_apart_groups_touching_parts_as_pair_by_pair_did(seed, count, spread):
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.fit import apart

    rng = np.random.default_rng(seed)
    parts = []
    for k in range(count):
        centre, size = rng.uniform(-spread, spread, 3), rng.uniform(0.05, 2.0, 3)
        vertices = centre + (rng.random((4, 3)) - 0.5) * size
        parts.append(MeshPart(name=f"p{k}", path=f"/p{k}", vertices=vertices, faces=np.array([[0, 1, 2], [0, 2, 3]])))
    assert sorted(sorted(g) for g in apart(parts)) == _apart_pair_by_pair(parts)


def _cylinder(bottom: float, top: float, radius: float, sections: int = 24) -> np.ndarray:
    """An open vertical cylinder about the y axis: triangles (T, 3, 3)."""
    a = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([np.cos(a) * radius, np.zeros(sections), np.sin(a) * radius], axis=1)
    lo, hi = ring + [0, bottom, 0], ring + [0, top, 0]
    nxt = np.roll(np.arange(sections), -1)
    return np.concatenate([np.stack([lo, lo[nxt], hi[nxt]], axis=1), np.stack([lo, hi[nxt], hi], axis=1)])


@pytest.mark.parametrize("length", [0.04, 0.07, 0.1, 0.13, 0.16])
def test_a_straight_neck_is_found_at_its_top_whatever_its_length(length):
    """A cylinder neck's cuts are all as narrow: the narrowest by rounding was anywhere from the shoulders to the
    chin (1.3 to 1.7 radii below the sphere's centre for lengths 0.75 to 1.0 radii, not growing with them), and
    a correct setup failed the gate's 1.6. The neck is now the top of that run, just under the head."""
    from kirikomi_assets.fit import neck_point
    from kirikomi_assets.setup import HeadFrame

    head, head_f = _ellipsoid((0, 1.5, 0), (0.1, 0.12, 0.1), 24)  # its underside at 1.38
    torso, torso_f = _ellipsoid((0, 1.38 - length - 0.18, 0), (0.18, 0.2, 0.1), 24)
    triangles = np.concatenate([head[head_f], _cylinder(1.38 - length - 0.04, 1.45, 0.04), torso[torso_f]])
    point = neck_point(triangles, HeadFrame(up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0])))
    assert point is not None and abs(point[1] - 1.385) < 0.015, point


def test_a_torso_modelled_apart_with_a_domed_top_is_no_neck():
    """The head modelled into the hair mesh (so not among the body's parts), a straight neck and a torso below a
    gap: the torso's dome narrows to its top with wider cuts above (the eyes) and below, and was taken for the
    neck, so the eyes and the neck were 'the skin above the neck' and the sphere was fitted to them (0.7x the
    head, on the face). A neck goes on up into the head: there is none here, and the hair is fitted."""
    from kirikomi_assets.character import Character, HeadHint, Material, MeshPart
    from kirikomi_assets.fit import neck_point
    from kirikomi_assets.setup import HeadFrame

    frame = HeadFrame(up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    torso, torso_f = _ellipsoid((0, 1.05, 0), (0.15, 0.2, 0.09), 24)  # its dome's top at 1.25, under a gap
    neck = _cylinder(1.26, 1.47, 0.038)
    eyes = [_ellipsoid((s * 0.038, 1.495, 0.098), (0.013, 0.021, 0.006), 8) for s in (-1, 1)]
    body = np.concatenate([torso[torso_f], neck])
    assert neck_point(np.concatenate([body, *(v[f] for v, f in eyes)]), frame) is None

    skull, skull_f = _ellipsoid((0, 1.5, 0), (0.1, 0.112, 0.102), 24)
    shell, shell_f = _ellipsoid((0, 1.51, 0), (0.11, 0.123, 0.114), 24)
    keep = shell[shell_f].mean(axis=1)
    keep = (keep[:, 1] > 1.47) | (keep[:, 2] < 0.0)  # a shell over the crown and the back: the face left open
    hair_v = np.concatenate([skull, shell])
    hair_f = np.concatenate([skull_f, shell_f[keep] + len(skull)])
    body_v = body.reshape(-1, 3)
    eyes_v = np.concatenate([v for v, _ in eyes])
    eyes_f = np.concatenate([eyes[0][1], eyes[1][1] + len(eyes[0][0])])
    character = Character(source="fused.glb", format="gltf", materials=[Material("Hair"), Material("Eye"),
                                                                        Material("Cloth")],
                          parts=[MeshPart("Head", "/Head", hair_v, hair_f, material=0),
                                 MeshPart("Eyes", "/Eyes", eyes_v, eyes_f, material=1),
                                 MeshPart("Body", "/Body", body_v, np.arange(len(body_v)).reshape(-1, 3), material=2)],
                          head_hint=HeadHint())
    fit = detect_and_fit(character)
    assert fit.hair_parts == ["Head"] and "skin above" not in fit.method, fit.method
    assert abs(fit.sphere.center[1] - 1.51) < 0.02 and abs(fit.sphere.radius / 0.11 - 1) < 0.1, fit.sphere


def test_two_characters_side_by_side_with_the_head_named_keep_the_frame_and_neck_of_that_head():
    """With --head and --hair naming one of two characters standing a metre apart, the other's body and head
    pulled 'down' sideways (the head frame was turned 90 degrees: every preview from the side, the band on
    the front covered) and widened every cut through the neck (the gate's neck 4.9 radii off). Only the parts
    that touch the named head's, or touch those, are its body."""
    import warnings

    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.errors import KirikomiWarning
    from kirikomi_assets.fit import head_base
    from kirikomi_assets.parameters import HighlightParams
    from kirikomi_assets.pipeline import FitOptions, build_setup
    from kirikomi_assets.rules import sphere_problems

    character = _merged_body(generate_demo(DemoOptions(faces=6000)))
    alone = detect_and_fit(_merged_body(generate_demo(DemoOptions(faces=6000))), head="Body", hair=["Hair"])
    twin = generate_demo(DemoOptions(faces=6000, seed=1))
    for part in twin.parts:
        character.parts.append(MeshPart(name=f"{part.name}_2", path=f"{part.path}_2", faces=part.faces, uvs=part.uvs,
                                        vertices=part.vertices + [1.0, 0, 0], material=part.material))
    fit = detect_and_fit(character, head="Body", hair=["Hair"])
    assert np.allclose(fit.frame.up, [0, 1, 0]) and np.allclose(fit.frame.forward, [0, 0, 1]), fit.frame_note
    assert np.allclose(fit.sphere.center, alone.sphere.center, atol=1e-3), (fit.sphere, alone.sphere)
    neck, what = head_base(character, [character.part("Hair")], fit.frame)
    assert what == "the neck" and abs(neck[0]) < 0.02, neck
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", KirikomiWarning)
        fitted, setup = build_setup(character, HighlightParams(), FitOptions(head="Body", hair=("Hair",)))
    assert sphere_problems(character, setup) == [] and not caught, [str(w.message) for w in caught]
    assert fitted.placement["visible_fraction"] > 0.5, fitted.placement


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), count=st.integers(1, 300), spread=st.floats(0.1, 3.0))
def test_attached_parts_are_the_flood_fill_of_touching_boxes(seed, count, spread):
    """attached_parts (its frontier in chunks of 256 parts) against a plain breadth-first fill, box by box."""
    from kirikomi_assets.character import MeshPart
    from kirikomi_assets.fit import attached_parts

    rng = np.random.default_rng(seed)
    parts = []
    for k in range(count):
        v = rng.uniform(-spread, spread, 3) + rng.uniform(-0.05, 0.05, (3, 3))
        if k % 17 == 5:  # a part without triangles touches nothing
            parts.append(MeshPart(f"p{k}", f"/p{k}", v, np.zeros((0, 3), dtype=np.int64)))
            continue
        if k % 29 == 7:  # a vertex flung off to infinity (or NaN): anywhere, so it touches everything
            v[1, k % 3] = np.inf if k % 2 else np.nan
        parts.append(MeshPart(f"p{k}", f"/p{k}", v, np.array([[0, 1, 2]])))
    lo, hi, margin = np.full(3, -0.1), np.full(3, 0.1), 0.02

    def box(p):
        if not np.isfinite(p.vertices).all():
            return np.full(3, -np.inf), np.full(3, np.inf)
        return p.vertices.min(axis=0), p.vertices.max(axis=0)

    boxes = [box(p) if len(p.faces) else None for p in parts]

    def touch(a, b):
        return a is not None and bool(np.all(a[0] <= b[1] + margin) and np.all(a[1] >= b[0] - margin))

    reached, queue = set(), [(lo, hi)]
    while queue:
        b = queue.pop()
        for k, a in enumerate(boxes):
            if k not in reached and touch(a, b):
                reached.add(k)
                queue.append(a)
    assert [p.name for p in attached_parts(parts, lo, hi, margin)] == [f"p{k}" for k in sorted(reached)]


def _cone(base, radius: float, height: float, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a) * radius, np.zeros(n), np.sin(a) * radius], axis=1) + base
    return np.vstack([ring, base + [0, height, 0]]), np.array([[k, n, (k + 1) % n] for k in range(n)])


def _ring(centre, inner: float, outer: float, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    unit = np.stack([np.cos(a), np.zeros(n), np.sin(a)], axis=1)
    k, j = np.arange(n), (np.arange(n) + 1) % n
    return (np.vstack([centre + unit * inner, centre + unit * outer]),
            np.concatenate([np.stack([k, j, n + j], axis=1), np.stack([k, n + j, n + k], axis=1)]))


def _with_headwear(kind: str):
    """The demo with a witch's hat (a cone and a brim) or a halo in the hair's own material, as a mesh of its own
    named for nothing ('Mesh_07') or modelled into the hair mesh; and the demo's own sphere."""
    from kirikomi_assets.character import MeshPart

    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere
    character = generate_demo(DemoOptions(faces=6000))
    hair = character.part("Hair")
    c, r, top = plain.center, plain.radius, float(hair.vertices[:, 1].max())
    if kind == "halo":
        v, f = _ring(np.array([c[0], top + 1.5 * r, c[2]]), 0.45 * r, 0.95 * r)
    else:  # the brim's inner edge is the crown's base: one piece
        brim_v, brim_f = _ring(np.array([c[0], top - 0.1 * r, c[2]]), 0.9 * r, 2.0 * r)
        cone_v, cone_f = _cone(np.array([c[0], top - 0.1 * r, c[2]]), 0.9 * r, 2.2 * r)
        v = np.vstack([brim_v, cone_v[-1:]])  # the cone's ring is the brim's inner ring
        f = np.vstack([brim_f, np.where(cone_f == 32, len(brim_v), cone_f)])
    if kind == "hat in the hair mesh":
        start = len(hair.vertices)
        hair.vertices = np.vstack([hair.vertices, v])
        hair.uvs = np.vstack([hair.uvs, np.full((len(v), 2), 0.99)])
        hair.faces = np.vstack([hair.faces, f + start])
    else:
        character.parts.append(MeshPart("Mesh_07", "/Mesh_07", v, f, material=hair.material))
    return character, plain


@pytest.mark.parametrize("kind", ["hat", "hat in the hair mesh", "halo"])
def test_a_hat_or_halo_in_the_hair_material_is_headwear_not_hair(kind):
    """A hat or a halo sharing the hair's material ('Hair') was hair by its name: the band was drawn on it, the
    sphere grew to it (a trial's witch hat, headphones and hairband: radius x1.14) and validate passed. Headwear
    rises a head radius or more over the head and lies over the rest of the hair: it is left out of the hair
    (split off when it is modelled into the hair mesh) and reported as covering it."""
    character, plain = _with_headwear(kind)
    fit = detect_and_fit(character)
    assert np.allclose(fit.sphere.center, plain.center, atol=0.02 * plain.radius), (fit.sphere, plain)
    assert abs(fit.sphere.radius / plain.radius - 1) < 0.02, fit.method
    if kind == "hat in the hair mesh":
        assert fit.hair_parts == ["Hair"] and "Hair_headwear" in {o["part"] for o in fit.occluders}
        assert len(character.part("Hair_headwear").faces) == 96 and len(character.part("Hair").faces) == len(
            generate_demo(DemoOptions(faces=6000)).part("Hair").faces)
    else:
        assert fit.hair_parts == ["Hair"] and "Mesh_07" in {o["part"] for o in fit.occluders}
        assert next(c for c in fit.candidates if c.part == "Mesh_07").role == "headwear"


def test_an_ahoge_rising_over_the_head_stays_hair():
    """A single upright strand (ahoge) rises as high as a hat's crown but is a sliver of the hair's area."""
    character = generate_demo(DemoOptions(faces=6000))
    hair = character.part("Hair")
    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere
    top = hair.vertices[np.argmax(hair.vertices[:, 1])]
    ys = np.linspace(-0.1, 1.6, 9) * plain.radius
    strand = np.concatenate([np.stack([top + [-0.01 * plain.radius, y, 0], top + [0.01 * plain.radius, y, 0]])
                             for y in ys])
    start = len(hair.vertices)
    faces = [[start + 2 * k, start + 2 * k + 1, start + 2 * k + 3] for k in range(len(ys) - 1)] + [
        [start + 2 * k, start + 2 * k + 3, start + 2 * k + 2] for k in range(len(ys) - 1)]
    hair.vertices = np.vstack([hair.vertices, strand])
    hair.uvs = np.vstack([hair.uvs, np.full((len(strand), 2), 0.99)])
    hair.faces = np.vstack([hair.faces, faces])
    fit = detect_and_fit(character)
    assert fit.hair_parts == ["Hair"] and fit.occluders == [] and "headwear" not in fit.method
    # nor does it lift the sphere: its root on the crown lay within the scalp's reach and raised the top (a trial's
    # ahoge: 0.23 radii, the band on the crown)
    assert np.linalg.norm(fit.sphere.center - plain.center) < 0.02 * plain.radius, (fit.sphere, plain)


def test_validate_flags_a_band_on_a_hat_named_as_hair(tmp_path):
    """The gate missed a band drawn on a hat that the setup took for hair (here forced with --hair): the pieces of
    the setup's hair that are headwear by their geometry count as off the hair, as eyebrows do."""
    from kirikomi_assets.cli import main
    from kirikomi_assets.io.gltf import write_glb

    character, _ = _with_headwear("hat")
    asset = write_glb(character, tmp_path / "hat.glb")
    assert main(["process", str(asset), "-o", str(tmp_path / "o"), "--hair", "Hair", "--hair", "Mesh_07",
                 "--size", "96", "--mask-size", "256", "-q"]) == 0
    report = tmp_path / "v.json"
    assert main(["validate", str(tmp_path / "o" / "kirikomi.usda"), "--size", "96", "-q", "--json", str(report)]) == 1
    findings = json.loads(report.read_text())["assets"][0]["findings"]
    on_hat = [f for f in findings if f["rule"] == "band-on-hair-and-mask"]
    assert on_hat and "'Mesh_07'" in on_hat[0]["message"] and "headwear" in on_hat[0]["message"], findings


def test_a_chibi_head_floating_over_its_body_keeps_its_neck_and_its_frame_lying_down():
    """A head modelled apart from the body with a gap (a chibi's, a tenth of the hair's width) is still the body's:
    with parts joined only within a tenth of the hair's width its body was 'another character', so it had no
    neck for the gate and, lying down, no body below the head to correct the frame."""
    from kirikomi_assets.fit import head_base

    character = generate_demo(DemoOptions(faces=6000, long_hair=False))
    character.head_hint.joint_position = None  # no joint: the neck tells where the head sits
    hair = character.part("Hair")
    width = float(np.ptp(hair.vertices[:, 0]))
    lift = float(character.part("Body").vertices[:, 1].max() - character.part("Head").vertices[:, 1].min())
    for name in ("Head", "Face", "Hair"):  # the head and its short hair float 0.15 hair widths over the neck
        character.part(name).vertices = character.part(name).vertices + [0, lift + 0.15 * width, 0]
    fit = detect_and_fit(character)
    assert head_base(character, [hair], fit.frame)[1] == "the neck"
    turn = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # +Y up -> +Z up: lying on its back
    for part in character.parts:
        part.vertices = part.vertices @ turn.T
    fit = detect_and_fit(character)
    assert np.allclose(fit.frame.up, [0, 0, 1]), fit.frame_note


def _uv_sphere(centre, radius: float, rows: int = 10, cols: int = 20) -> tuple[np.ndarray, np.ndarray]:
    lat = np.linspace(np.pi / 2, -np.pi / 2, rows + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, cols, endpoint=False)
    ring = np.stack([np.cos(lat)[:, None] * np.sin(lon), np.sin(lat)[:, None] * np.ones(cols),
                     np.cos(lat)[:, None] * np.cos(lon)], axis=-1).reshape(-1, 3)
    v = np.vstack([[0, 1, 0], ring, [0, -1, 0]]) * radius + centre
    k = np.arange(cols)
    faces = [np.stack([np.zeros(cols, int), 1 + k, 1 + (k + 1) % cols], axis=1)]
    for i in range(rows - 2):
        a, b = 1 + i * cols + k, 1 + i * cols + (k + 1) % cols
        faces += [np.stack([a, a + cols, b + cols], axis=1), np.stack([a, b + cols, b], axis=1)]
    last = 1 + (rows - 2) * cols
    faces.append(np.stack([last + k, np.full(cols, len(v) - 1), last + (k + 1) % cols], axis=1))
    return v, np.concatenate(faces)


@pytest.mark.parametrize("kind", ["bun", "topknot", "ahoge welded into the scalp"])
def test_a_bun_a_topknot_or_a_welded_ahoge_stays_hair(kind):
    """Headwear by geometry also took a big bun (0.75 head radii, on the crown), a tall topknot and a whole scalp
    shell with an ahoge welded into it for hats: only their tops and areas were weighed. A hat goes over the head
    (it spans the hair's width), and its area, not one strand's, rises high."""
    character = generate_demo(DemoOptions(faces=6000))
    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere
    hair = character.part("Hair")
    c, r, top = plain.center, plain.radius, float(hair.vertices[:, 1].max())
    if kind == "ahoge welded into the scalp":
        crown = int(np.argmax(hair.vertices[:, 1]))
        ys = np.linspace(0.15, 1.6, 8) * r
        strip = np.array([hair.vertices[crown] + [s * 0.06 * r, y, 0.3 * y] for y in ys for s in (-1, 1)])
        n = len(hair.vertices)  # the strip's first vertex; the crown's index stays the crown's after the shift
        faces = [[crown, n, n + 1]] + [f for k in range(len(ys) - 1) for f in (
            [n + 2 * k, n + 2 * k + 2, n + 2 * k + 3], [n + 2 * k, n + 2 * k + 3, n + 2 * k + 1])]
        v, f = strip, np.array(faces) - n
    else:
        radius = 0.75 * r if kind == "bun" else 0.38 * r
        v, f = _uv_sphere(np.array([c[0], top + 0.8 * radius, c[2] - 0.2 * r]), radius)
        if kind == "topknot":
            v[:, 1] = top + 0.6 * r + (v[:, 1] - v[:, 1].mean()) * 2.4
    start = len(hair.vertices)
    hair.vertices = np.vstack([hair.vertices, v])
    hair.uvs = np.vstack([hair.uvs, np.full((len(v), 2), 0.99)])
    hair.faces = np.vstack([hair.faces, f + start])
    fit = detect_and_fit(character)
    assert fit.hair_parts == ["Hair"] and fit.occluders == [] and "headwear" not in fit.method, fit.occluders
    assert len(character.part("Hair").faces) == len(hair.faces)
    if kind != "ahoge welded into the scalp":  # a piece standing up off the head: its root is not the scalp
        assert np.linalg.norm(fit.sphere.center - plain.center) < 0.02 * r, (fit.sphere, plain)


def test_a_hat_in_the_hair_material_passes_the_gate(tmp_path):
    """With the hat left out of the hair, the neck search still counted it as body: where the brim narrows to the
    crown read as a neck 0.9 radii above the sphere's centre, and setup-sane failed a correct setup."""
    from kirikomi_assets.cli import main
    from kirikomi_assets.io.gltf import write_glb

    for kind in ("hat", "hat in the hair mesh"):
        character, _ = _with_headwear(kind)
        character.head_hint.joint_position = None
        asset = write_glb(character, tmp_path / f"{kind}.glb")
        out = tmp_path / kind
        assert main(["process", str(asset), "-o", str(out), "--size", "96", "--mask-size", "256", "-q"]) == 0
        report = tmp_path / f"{kind}.json"
        code = main(["validate", str(out / "kirikomi.usda"), "--size", "96", "-q", "--json", str(report)])
        assert code == 0, json.loads(report.read_text())["assets"][0]["findings"]


def _hat_crown(base, radius: float, height: float, n: int = 32) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    unit = np.stack([np.cos(a), np.zeros(n), np.sin(a)], axis=1)
    v = np.vstack([base + unit * radius, base + unit * radius + [0, height, 0], base + [0, height, 0]])
    k, j = np.arange(n), (np.arange(n) + 1) % n
    return v, np.concatenate([np.stack([k, j, n + j], 1), np.stack([k, n + j, n + k], 1),
                              np.stack([n + k, n + j, np.full(n, 2 * n)], 1)])


@pytest.mark.parametrize("crown", [0.5, 0.8])
def test_a_small_top_hat_in_the_hair_mesh_is_headwear(crown):
    """Headwear by geometry asked a hat to span the head: a small top hat perched on it (crown 0.5-0.8 head radii,
    its brim a piece of its own) stayed hair and took the band (review). Its crown's faces are level or upright."""
    character = generate_demo(DemoOptions(faces=6000))
    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere
    hair = character.part("Hair")
    c, r, top = plain.center, plain.radius, float(hair.vertices[:, 1].max())
    v, f = _hat_crown(np.array([c[0], top - 0.05 * r, c[2]]), crown * r, 1.6 * r)
    start = len(hair.vertices)
    hair.vertices = np.vstack([hair.vertices, v])
    hair.uvs = np.vstack([hair.uvs, np.full((len(v), 2), 0.99)])
    hair.faces = np.vstack([hair.faces, f + start])
    fit = detect_and_fit(character)
    assert "Hair_headwear" in {o["part"] for o in fit.occluders}, fit.occluders
    assert len(character.part("Hair_headwear").faces) == len(f)


def test_spikes_welded_into_the_locks_do_not_sink_the_sphere():
    """Every lock with a spike welded to it counted as standing up off the head: its scalp was dropped and the
    sphere sank 0.08 radii (review). A lock keeps half its area on the scalp."""
    character = generate_demo(DemoOptions(faces=6000))
    plain = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere
    hair = character.part("Hair")
    c, r = plain.center, plain.radius
    rel = hair.vertices - c
    direction = rel / np.linalg.norm(rel, axis=1, keepdims=True)
    picks = np.random.default_rng(0).choice(np.flatnonzero(direction[:, 1] > 0.35), 40, replace=False)
    vertices, faces = [hair.vertices], [hair.faces]
    start = len(hair.vertices)
    for p in picks:
        t1 = np.cross(direction[p], [0, 0, 1.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(direction[p], t1)
        ring = [hair.vertices[p] + 0.35 * r * (np.cos(a) * t1 + np.sin(a) * t2)
                for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
        vertices.append(np.array(ring + [hair.vertices[p] + 1.2 * r * (direction[p] + [0, 0.6, 0])]))
        for i in range(6):  # a cone, welded to the lock by a fan from the lock's vertex
            faces += [np.array([[start + i, start + (i + 1) % 6, start + 6]]),
                      np.array([[p, start + (i + 1) % 6, start + i]])]
        start += 7
    hair.vertices, hair.faces = np.vstack(vertices), np.vstack(faces)
    hair.uvs = np.vstack([hair.uvs, np.full((len(hair.vertices) - len(hair.uvs), 2), 0.5)])
    fit = detect_and_fit(character)
    assert np.linalg.norm(fit.sphere.center - c) < 0.05 * r, (fit.sphere, plain)


def _shell(centre, radius, keep) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere shell (vertices (V, 3), faces (F, 3)) around ``centre``, with the faces ``keep`` accepts."""
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    vertices = np.asarray(ball.vertices) + centre
    faces = np.asarray(ball.faces)
    rel = vertices[faces].mean(axis=1) - centre
    return vertices, faces[keep(rel / radius)]


@pytest.mark.parametrize("size", [1.4, 1.8, 2.1])
def test_hair_standing_off_the_skull_all_round_is_the_head_as_drawn(size):
    """An afro: no hair vertex lies near enough the skull to be scalp, so the sphere stayed the skull's (radius
    0.10 inside hair of 0.19; the band a sliver at one side, and validate failed the setup it made). Hair that
    holds the skull all round sizes the sphere by its volume; a bald head's ponytail behind it does not."""

    c = generate_demo(DemoOptions(long_hair=False))
    skull = detect_and_fit(generate_demo(DemoOptions(long_hair=False))).sphere
    centre = skull.center + [0.0, 0.1 * skull.radius, 0.0]
    # open at the face (forward, below the brows) and at the neck
    vertices, faces = _shell(centre, size * skull.radius,
                             lambda d: ~(((d[:, 2] > 0.2) & (d[:, 1] < 0.35)) | (d[:, 1] < -0.55)))
    c.part("Hair").vertices, c.part("Hair").faces = vertices, faces
    c.part("Hair").uvs = c.part("Hair").normals = None
    fit = detect_and_fit(c)
    assert "fitted to the hair's volume" in fit.method, fit.method
    assert 0.8 * size < fit.sphere.radius / skull.radius < 1.1 * size
    assert np.linalg.norm(fit.sphere.center - centre) < 0.35 * size * skull.radius

    bald = generate_demo(DemoOptions(long_hair=False))
    tail_centre = skull.center + [0.0, -0.2 * skull.radius, -2.0 * skull.radius]
    vertices, faces = _shell(tail_centre, 0.5 * skull.radius, lambda d: np.ones(len(d), dtype=bool))
    bald.part("Hair").vertices, bald.part("Hair").faces = vertices, faces
    bald.part("Hair").uvs = bald.part("Hair").normals = None
    fit = detect_and_fit(bald)
    assert fit.method.endswith("no scalp hair to refine with") and fit.sphere.radius < skull.radius, fit.method

    import trimesh  # twin tails beside a bald head, no higher than its crown (a review's): no volume either

    tails = [trimesh.creation.cylinder(radius=0.3 * skull.radius, height=2.0 * skull.radius) for _ in range(2)]
    for tail, side in zip(tails, (-1.6, 1.6), strict=True):
        tail.apply_translation(skull.center + [side * skull.radius, 0.0, 0.0])
    both = trimesh.util.concatenate(tails)
    bald.part("Hair").vertices, bald.part("Hair").faces = np.asarray(both.vertices), np.asarray(both.faces)
    fit = detect_and_fit(bald)
    assert "hair's volume" not in fit.method, fit.method
