"""The head frame from the geometry where a file breaks its format's convention (kirikomi_assets.orientation),
hair words in more languages, accessories named after the hair, and what validate says of a wrong frame."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.demo import DemoOptions, generate_demo
from kirikomi_assets.errors import DetectionError
from kirikomi_assets.fit import detect_and_fit
from kirikomi_assets.naming import HAIR_WORDS, HEAD_WORDS, NOT_HAIR_WORDS, name_words, not_hair_words
from kirikomi_assets.orientation import body_down, face_direction

from .conftest import ROOT


def _rotated(character, rotation: np.ndarray):
    """The character with every vertex and normal turned by ``rotation`` (3x3) about the origin: what an
    exporter that skips its axis conversion writes. The convention's frame (the loader's hint) stays."""
    for part in character.parts:
        part.vertices = part.vertices @ rotation.T
        if part.rest_vertices is not None:
            part.rest_vertices = part.rest_vertices @ rotation.T
        if part.normals is not None:
            part.normals = part.normals @ rotation.T
    return character


TURN_Y_180 = np.diag([-1.0, 1.0, -1.0])  # faces -Z
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # +Y -> +Z, +Z -> -Y: a Z-up scene without its root turn
FACES_PLUS_X = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]])  # +Z -> +X


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 10_000), short=st.booleans())
def test_a_character_that_keeps_its_convention_keeps_its_frame(seed, short):
    fit = detect_and_fit(generate_demo(DemoOptions(seed=seed, long_hair=not short)))
    assert fit.frame_note == ""
    assert np.allclose(fit.frame.up, [0, 1, 0]) and np.allclose(fit.frame.forward, [0, 0, 1])


@pytest.mark.parametrize("rotation, up, forward, words", [
    (TURN_Y_180, [0, 1, 0], [0, 0, -1], ["front +Z -> -Z", "face"]),
    (FACES_PLUS_X, [0, 1, 0], [1, 0, 0], ["front +Z -> +X", "face"]),
    (Z_UP, [0, 0, 1], [0, -1, 0], ["up +Y -> +Z", "body", "front -> -Y"]),
])
def test_a_character_against_its_convention_gets_the_frame_of_its_geometry(rotation, up, forward, words):
    plain = detect_and_fit(generate_demo())
    character = _rotated(generate_demo(), rotation)
    fit = detect_and_fit(character)
    assert np.allclose(fit.frame.up, up) and np.allclose(fit.frame.forward, forward), fit.frame_note
    assert all(w in fit.frame_note for w in words), fit.frame_note
    assert "head frame from the geometry" in fit.method
    # the same sphere as the unturned character's, turned
    assert np.allclose(fit.sphere.center, rotation @ plain.sphere.center, atol=1e-3 * plain.sphere.radius)
    assert fit.sphere.radius == pytest.approx(plain.sphere.radius, rel=1e-3)
    assert np.allclose(character.world_up, up) and np.allclose(character.head_hint.forward, forward)


def test_a_head_without_a_body_keeps_its_up():
    character = generate_demo()
    character.parts = [p for p in character.parts if any(w in p.name.lower() for w in ("head", "hair", "eye"))]
    lying = _rotated(character, Z_UP)
    fit = detect_and_fit(lying)
    assert np.allclose(fit.frame.up, [0, 1, 0])  # nothing below the head to tell: the convention stands


def _shell(n: int, rng, radius: float = 1.0) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_face_direction_points_where_the_hair_leaves_the_head_open():
    rng = np.random.default_rng(3)
    up = np.array([0.0, 1.0, 0.0])
    skin = _shell(4000, rng)
    hair = _shell(4000, rng, 1.1)
    hair = hair[hair[:, 2] < 0.3]  # hair all round but the front (+Z)
    direction, count = face_direction(np.zeros(3), 1.0, hair, skin, up)
    assert count > 6 and direction[2] > 0.5 and abs(direction[0]) < 0.2 and abs(direction[1]) < 1e-9
    # a hood (skin-like, not hair) all round: no side stands out
    around, _ = face_direction(np.zeros(3), 1.0, np.zeros((0, 3)), skin, up)
    assert np.linalg.norm(around) < 0.1
    # no body, or one at the head: no verdict
    assert body_down(np.zeros(3), 1.0, skin) is None
    assert np.allclose(body_down(np.zeros(3), 1.0, skin - [0, 5.0, 0]), [0, -1, 0], atol=0.05)


def test_validate_flags_a_stored_frame_that_the_geometry_contradicts(tmp_path):
    from pxr import Gf, Sdf

    from kirikomi_assets.fixtures import write_glb_with_textures

    source = write_glb_with_textures(_rotated(generate_demo(), TURN_Y_180), tmp_path / "faces_back.glb")
    out = tmp_path / "out"
    run = [sys.executable, "-m", "kirikomi_assets.cli"]
    done = subprocess.run([*run, "process", str(source), "-o", str(out), "-q"], capture_output=True, text=True,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert "head frame is taken from the geometry" in done.stderr and "-Z" in done.stderr
    frame = json.loads((out / "summary.json").read_text())["head_frame"]
    assert frame["forward"] == [0.0, 0.0, -1.0] and "front +Z -> -Z" in frame["from_geometry"]
    assert subprocess.run([*run, "validate", str(out / "kirikomi.usda")], capture_output=True,
                          cwd=ROOT).returncode == 0
    # the frame the convention gave (what an older kirikomi or another tool wrote): the gate catches it
    layer = Sdf.Layer.FindOrOpen(str(out / "kirikomi.usda"))
    attrs = [s for s in _specs(layer) if s.name == "kirikomi:head:forward"]
    assert attrs
    for spec in attrs:
        spec.default = Gf.Vec3d(0, 0, 1)
    layer.Save()
    done = subprocess.run([*run, "validate", str(out / "kirikomi.usda")], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 1
    assert "contradicts the geometry" in done.stdout and "front +Z -> -Z" in done.stdout


def _specs(layer):
    found = []

    def visit(path):
        spec = layer.GetObjectAtPath(path)
        if hasattr(spec, "attributes"):
            found.extend(spec.attributes)

    layer.Traverse(layer.pseudoRoot.path, visit)
    return found


@pytest.mark.parametrize("name", ["hairstyle", "Haare", "ヘア", "頭髮", "头发", "前髪", "かみのけ", "Cheveux_01",
                                  "花子の髪"])
def test_hair_words_in_other_languages_are_hair(name):
    words = set(name_words(name))
    assert words & HAIR_WORDS and not words & NOT_HAIR_WORDS


@pytest.mark.parametrize("name", ["髪飾り", "HairBand", "Hair_Flower", "Skirt_Fringe", "HairTie_L", "ヘアピン",
                                  "hair_accessory", "Hair_Ornament", "发饰", "发带", "发光"])
def test_what_is_worn_in_the_hair_or_a_fringe_on_clothes_is_not_hair(name):
    words = set(name_words(name))
    assert not words & HAIR_WORDS or words & NOT_HAIR_WORDS, name


@pytest.mark.parametrize("mesh, material", [("Headphones", "Hair_Black"), ("Kachusha", "Hair_Mat"),
                                            ("Boushi", "Hair_Mat"), ("Kabuto", "kami"), ("Hige", "Hair_Mat"),
                                            ("Halo", "Hair_Mat"), ("Beanie", "HairMat"), ("ヘッドホン", "髪"),
                                            ("Horns", "Hair"), ("Goggles", "Hair_Mat"), ("ツノ", "髪")])
def test_headwear_and_beards_in_the_hair_material_are_not_hair_by_their_mesh_names(mesh, material):
    """A trial's headphones, hairband (kachusha), hat (boushi) and beard (hige) in the hair's material were hair by
    the material's name: the band was drawn on them."""
    words = set(name_words(mesh)) | set(name_words(material))
    assert words & HAIR_WORDS and words & NOT_HAIR_WORDS, (mesh, material)


@pytest.mark.parametrize("mesh, material, hair", [
    ("Hair_Cap", "Hair_Mat", True), ("HairCap", "", True), ("hair_cap_geo", "", True), ("Kami_Cap", "", True),
    ("Hair_Crown", "", True), ("Hair_Helmet", "", True), ("Hair_Bangs", "HairCap_Mat", True),
    ("Cap", "Hair_Mat", False), ("Baseball_Cap", "Hair", False), ("Helmet", "kami", False), ("Crown", "Hair", False)])
def test_a_hair_cap_is_hair_and_a_cap_in_the_hair_material_is_not(mesh, material, hair):
    """'Hair_Cap' (the scalp shell of hair-card and marketplace hair), 'Hair_Crown' and a 'hair helmet' were thrown
    out as headwear by their names, and a material 'HairCap_Mat' threw out every mesh using it ('found no hair').
    A covering word beside a hair word in one name is hair; in another name it still says headwear."""
    names = [set(name_words(mesh)), set(name_words(material))]
    assert bool(set().union(*names) & HAIR_WORDS and not not_hair_words(*names)) == hair, (mesh, material)


def test_a_material_named_hair_cap_keeps_its_meshes_hair():
    import dataclasses

    character = generate_demo(DemoOptions(faces=6000))
    hair = character.part("Hair")
    character.materials[hair.material] = dataclasses.replace(character.materials[hair.material], name="HairCap_Mat")
    fit = detect_and_fit(character)
    assert "Hair" in fit.hair_parts


def test_an_ornament_named_after_the_head_is_not_the_head():
    character = generate_demo()
    from kirikomi_assets.character import MeshPart

    head = character.part("Head")
    character.parts.append(MeshPart(name="头饰", path="/ornament", vertices=head.vertices + [0, 0.2, 0],
                                    faces=head.faces.copy(), material=head.material))
    fit = detect_and_fit(character)
    assert fit.head_parts == ["Head"]
    assert "worn on the head or face" in next(c.reason for c in fit.candidates if c.part == "头饰")


def test_a_head_word_beside_a_hair_word_is_hair():
    assert set(name_words("頭髮")) & HEAD_WORDS  # 頭 is 'head' ...
    character = generate_demo()
    character.part("Hair").name = "頭髮"
    fit = detect_and_fit(character)
    assert fit.hair_parts == ["頭髮"]  # ... but the hair word decides


def test_a_hair_named_part_far_from_the_head_is_not_hair():
    from kirikomi_assets.character import MeshPart

    character = generate_demo()
    hair = character.part("Hair")
    low = MeshPart(name="Fringe", path="/Fringe", vertices=hair.vertices - [0, 1.2, 0], faces=hair.faces.copy(),
                   uvs=None if hair.uvs is None else hair.uvs.copy(), material=hair.material)
    character.parts.append(low)
    fit = detect_and_fit(character)
    assert fit.hair_parts == ["Hair"]
    reason = next(c.reason for c in fit.candidates if c.part == "Fringe")
    assert "head radii from the head" in reason
    character.parts = [p for p in character.parts if p.name != "Hair"]
    with pytest.raises(DetectionError, match="Fringe"):
        detect_and_fit(character)


def _ellipsoid(center, radii, n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV ellipsoid: (vertices (V, 3), faces (F, 3)), outward winding."""
    lat, lon = np.meshgrid(np.linspace(-np.pi / 2, np.pi / 2, n), np.linspace(0, 2 * np.pi, 2 * n, endpoint=False),
                           indexing="ij")
    unit = np.stack([np.cos(lat) * np.cos(lon), np.sin(lat), np.cos(lat) * np.sin(lon)], axis=-1).reshape(-1, 3)
    vertices = np.asarray(center) + unit * np.asarray(radii)
    faces = []
    for i in range(n - 1):
        for j in range(2 * n):
            a, b = i * 2 * n + j, i * 2 * n + (j + 1) % (2 * n)
            faces += [[a, b + 2 * n, b], [a, a + 2 * n, b + 2 * n]]
    return vertices, np.asarray(faces)


def test_without_a_head_mesh_twin_tails_beside_the_head_do_not_size_the_sphere():
    """No mesh named head or face: the sphere was fitted to the hair above the head joint, whose twin tails
    rising beside the head made it 1.87x the head's and the band fell on the tails. The skin above the joint
    (whatever its mesh is called) outlines the head instead."""
    from kirikomi_assets.character import MeshPart

    plain = detect_and_fit(generate_demo())
    c, r = plain.sphere.center, plain.sphere.radius
    character = generate_demo()
    character.part("Head").name, character.part("Face").name = "Mesh_001", "Mesh_002"
    hair = character.part("Hair")
    for side in (-1, 1):
        v, f = _ellipsoid(c + [side * 1.55 * r, -0.3 * r, -0.2 * r], [0.4 * r, 1.2 * r, 0.4 * r])
        character.parts.append(MeshPart(name=f"Hair_Tail_{side}", path=f"/Tail{side}", vertices=v, faces=f,
                                        material=hair.material))
    fit = detect_and_fit(character)
    assert "skin above the head joint" in fit.method and "Mesh_001" in fit.method
    assert fit.sphere.radius / r < 1.25, fit.method
    assert np.linalg.norm(fit.sphere.center - c) / r < 0.3


def _plane(center, width, height, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A finely meshed vertical plane (n x n quads) facing +Z: (vertices, faces)."""
    xs, ys = np.meshgrid(np.linspace(-width / 2, width / 2, n + 1), np.linspace(-height / 2, height / 2, n + 1))
    vertices = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1) + np.asarray(center)
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    faces = np.concatenate([np.stack([k, k + 1, k + n + 2], 1), np.stack([k, k + n + 2, k + n + 1], 1)])
    return vertices, faces


def test_a_densely_meshed_accessory_beside_a_correct_character_does_not_turn_its_frame():
    """The body was a vertex-count centroid: 15k vertices of wings behind the shoulders turned up to +Z. It is
    weighed by surface area now (and a stray giant triangle by at most five typical ones)."""
    from kirikomi_assets.character import MeshPart

    character = generate_demo()
    v, f = _plane([0.0, 1.4, -0.3], 1.4, 0.7, 120)  # 29k triangles of wings behind the shoulders
    character.parts.append(MeshPart(name="Wings", path="/Wings", vertices=v, faces=f))
    fit = detect_and_fit(character)
    assert fit.frame_note == "" and np.allclose(fit.frame.up, [0, 1, 0]), fit.frame_note


def test_head_frame_convention_keeps_the_files_frame():
    character = _rotated(generate_demo(), TURN_Y_180)
    fit = detect_and_fit(character, head_frame="convention")
    assert fit.frame_note == "" and np.allclose(fit.frame.forward, [0, 0, 1])


@pytest.mark.parametrize("rise", [0.2, 0.45, 0.8])
def test_horns_or_ears_modelled_into_the_head_mesh_do_not_lift_the_sphere(rise):
    """The fit took the head mesh's highest point as its top: horns rising 0.35 radii above the crown lifted the
    sphere by as much, and validate passed it. The top near the head's axis is the crown."""
    plain = detect_and_fit(generate_demo())
    c, r = plain.sphere.center, plain.sphere.radius
    character = generate_demo()
    head = character.part("Head")
    top = head.vertices[:, 1].max()
    vertices, faces = [head.vertices], [head.faces]
    count = len(head.vertices)
    for side in (-1, 1):  # a horn on each side of the crown, off the axis, rising `rise` radii above it
        half = 0.5 * rise * r + 0.1 * r
        v, f = _ellipsoid([c[0] + side * 0.6 * r, top + half - 0.2 * r, c[2]], [0.12 * r, half, 0.12 * r])
        vertices.append(v)
        faces.append(f + count)
        count += len(v)
    head.vertices, head.faces = np.concatenate(vertices), np.concatenate(faces)
    fit = detect_and_fit(character)
    assert np.linalg.norm(fit.sphere.center - c) / r < 0.05 and fit.sphere.radius == pytest.approx(r, rel=0.05)


def _renamed(names: dict[str, str]):
    """The demo with its meshes renamed (old -> new) and its materials' names neutral (M0, M1 ...)."""
    character = generate_demo()
    for k, material in enumerate(character.materials):
        material.name = f"M{k}"
    for old, new in names.items():
        character.part(old).name = new
    return character


@pytest.mark.parametrize("hair_name", ["머리카락", "앞머리", "뒷머리"])
def test_korean_head_or_hair_is_the_head_beside_a_mesh_named_hair(hair_name):
    """머리 means head and hair: beside 머리카락 (or front, back hair) it is the head."""
    fit = detect_and_fit(_renamed({"Head": "머리", "Hair": hair_name}))
    assert fit.head_parts == ["머리"] and fit.hair_parts == [hair_name]


def test_korean_head_or_hair_is_the_hair_where_nothing_else_is():
    """Alone, 머리 is the hair (it was neither: detection found no hair, or the sphere went to the eyes)."""
    fit = detect_and_fit(_renamed({"Head": "얼굴", "Face": "눈", "Hair": "머리"}))
    assert fit.hair_parts == ["머리"] and fit.head_parts == ["얼굴"]
    assert "no other mesh is named hair" in next(c.reason for c in fit.candidates if c.part == "머리")


@pytest.mark.parametrize("degrees", [30, 40, 45])
@pytest.mark.parametrize("long_hair", [True, False])
def test_a_bowing_character_keeps_its_front(degrees, long_hair):
    """Bowed 40-45 degrees, the nape and the back of the skull tip up into the band of elevations the face
    test reads, and the front flipped to the back of the head (every view from behind). The face is never
    taken to look the way the body lies."""
    a = np.radians(degrees)
    bow = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])  # +Y tips towards +Z
    fit = detect_and_fit(_rotated(generate_demo(DemoOptions(long_hair=long_hair)), bow))
    assert np.allclose(fit.frame.forward, [0, 0, 1]) and "front" not in fit.frame_note, fit.frame_note


def test_a_head_turned_round_and_leaning_back_still_gets_its_front_from_the_face():
    """The bowing guard (the front never towards the body) must not keep a wrong front where the face shows
    clearly: VRM 0.x content re-saved as glTF (facing -Z), posed leaning back 20 degrees."""
    a = np.radians(20)
    lean_back = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])  # +Y tips to +Z
    fit = detect_and_fit(_rotated(generate_demo(), lean_back @ TURN_Y_180))
    assert np.allclose(fit.frame.forward, [0, 0, -1]), fit.frame_note


@pytest.mark.parametrize("turn, warned", [(0, False), (20, False), (45, True), (-45, True)])
def test_a_head_turned_in_its_rest_pose_is_warned_about(turn, warned):
    """The frame keeps to the world's axes: a head modelled turned 45 degrees got the body's front, the 'front'
    preview showed three quarters of the face, and nothing said so. The open face's direction is measured
    against the frame's front."""
    character = generate_demo(DemoOptions(faces=6000))
    centre = detect_and_fit(generate_demo(DemoOptions(faces=6000))).sphere.center
    a = np.radians(turn)
    rotation = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    for name in ("Head", "Face", "Hair"):
        part = character.part(name)
        part.vertices = (part.vertices - centre) @ rotation.T + centre
    fit = detect_and_fit(character)
    said = [w for w in fit.warnings if "degrees away from the head frame's front" in w]
    assert bool(said) == warned, (turn, fit.warnings)


def test_a_head_rolled_sideways_keeps_its_front():
    """A head rolled 30 degrees (tilted to a shoulder) lifts its hair off one temple: the skin bared there outweighed
    the face (+X 0.63 against the face's own +Z 0.41), the front turned to +X and every thesis view was taken from
    the side (a trial's; validate passed). The front turns only where the old one shows no face."""
    from kirikomi_assets.orientation import checked_frame
    from kirikomi_assets.setup import HeadFrame

    rng = np.random.default_rng(0)
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    azimuth, elevation = np.degrees(np.arctan2(d[:, 0], d[:, 2])), np.degrees(np.arcsin(d[:, 1]))
    face = (np.abs(azimuth) < 35) & (elevation > -30) & (elevation < 35)
    temple = (np.abs(azimuth - 90) < 50) & (elevation > -30) & (elevation < 45)  # the side the hair lifted off
    skin, hair = d * 1.0, (d * 1.1)[~(face | temple)]
    body = np.array([[0.0, -3.0 - k * 0.1, 0.0] for k in range(50)])  # below the head: up stays +Y
    frame = HeadFrame(up=np.array([0.0, 1.0, 0.0]), forward=np.array([0.0, 0.0, 1.0]))
    checked, why = checked_frame(frame, np.zeros(3), 1.0, hair, skin, body)
    assert np.allclose(checked.forward, [0, 0, 1]), why
    # a face that shows nowhere at the old front (a character modelled facing +X) still turns it
    turned, why = checked_frame(frame, np.zeros(3), 1.0, (d * 1.1)[~temple], skin, body)
    assert np.allclose(turned.forward, [1, 0, 0]), why


@pytest.mark.parametrize("apart", [0.4, 0.9])
@pytest.mark.parametrize("ground", [False, True])
def test_the_character_picked_from_two_side_by_side_keeps_its_up(tmp_path, apart, ground):
    """Two characters shoulder to shoulder (or on one ground): picking one with --head and --hair turned its
    up sideways, the other's body being taken for part of its own, and validate then failed the right frame
    (a trial's). Surfaces nearer another head (a mesh named head, apart from this one) are that character's."""
    from kirikomi_assets.character import Character, MeshPart
    from kirikomi_assets.fit import NameDetector, frame_against_geometry, head_skin
    from kirikomi_assets.io.gltf import write_glb

    first, second = generate_demo(), generate_demo()
    for part in first.parts:
        part.vertices = part.vertices - [apart / 2, 0.0, 0.0]
    for part in second.parts:
        part.vertices = part.vertices + [apart / 2, 0.0, 0.0]
        part.name = f"Bob_{part.name}"
    parts = first.parts + second.parts
    if ground:
        corners = np.array([[-2.0, 0.0, -1.0], [2.0, 0.0, -1.0], [2.0, 0.0, 1.0], [-2.0, 0.0, 1.0]])
        parts.append(MeshPart("Ground", "/Ground", corners, np.array([[0, 2, 1], [0, 3, 2]])))
    character = Character(source="two.glb", format="gltf", parts=parts, materials=first.materials)
    for head, hair, x in (("Head", "Hair", -apart / 2), ("Bob_Head", "Bob_Hair", apart / 2)):
        fit = detect_and_fit(character, head=head, hair=[hair])
        assert np.allclose(fit.frame.up, [0, 1, 0]) and np.allclose(fit.frame.forward, [0, 0, 1]), fit.method
        assert abs(fit.sphere.center[0] - x) < 0.02
        candidates = NameDetector().classify(character)  # as validate's setup-sane reads a stored setup
        _, why = frame_against_geometry(character, fit.frame, fit.sphere, {hair}, head_skin([head], candidates),
                                        candidates=candidates)
        assert why == "", why
    glb = write_glb(character, tmp_path / "two.glb")
    out = subprocess.run([sys.executable, "-m", "kirikomi_assets.cli", "validate", str(glb), "--size", "64", "-q"],
                         capture_output=True, text=True, cwd=ROOT)
    assert "note: --head, --hair" in out.stdout and "run kirikomi process ASSET -o OUT with them" in out.stdout, out


def test_a_head_mesh_holding_the_neck_and_shoulders_is_not_another_character():
    """A mesh named for the head that holds the neck and shoulders (a bust's 'Head_Neck') counted as another
    character's head when it was not taken (--head Head): the body then belonged to it, and a lying character's
    frame was no longer turned (a review's). Only a head-sized mesh apart from this head is another's."""
    turn = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # lying along -Z, face up +Y

    def lying(rename: bool):
        c = generate_demo(DemoOptions(faces=6000))
        for part in c.parts:
            part.vertices = part.vertices @ turn.T
            if rename and part.name == "Body":
                part.name = "Head_Neck"
        return c

    plain = detect_and_fit(lying(False), head="Head", hair=["Hair"])
    renamed = detect_and_fit(lying(True), head="Head", hair=["Hair"])
    assert plain.frame_note, "the lying character's frame is turned"
    assert np.allclose(renamed.frame.up, plain.frame.up) and np.allclose(renamed.frame.forward, plain.frame.forward)
