"""Loading, detection, sphere fitting and masks."""

from __future__ import annotations

import copy
import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kirikomi_assets.demo import DemoOptions, generate_demo
from kirikomi_assets.errors import DetectionError, InputError, ParameterError
from kirikomi_assets.fit import NameDetector, detect_and_fit, fit_sphere_to_head
from kirikomi_assets.io import identify, load
from kirikomi_assets.masks import MaskOptions, hair_mask, prepare_hair_targets, rasterize_uv_triangles, uv_problem
from kirikomi_assets.naming import name_words
from kirikomi_assets.parameters import gather_overrides, load_params_file, parse_set
from kirikomi_assets.setup import HeadFrame

from .conftest import FIXTURES, shared_asset


# -- io ------------------------------------------------------------------------------------------------
def test_glb_and_usda_fixtures_load_to_the_same_character():
    glb, usda = load(FIXTURES / "demo_small.glb"), load(FIXTURES / "demo_small.usda")
    assert [p.name for p in glb.parts] == [p.name for p in usda.parts] == ["Head", "Face", "Hair", "Body"]
    for a, b in zip(glb.parts, usda.parts, strict=True):
        assert a.faces.shape == b.faces.shape
        assert np.allclose(a.vertices, b.vertices, atol=1e-6)
    ha, hb = glb.part("Hair"), usda.part("Hair")
    assert np.allclose(ha.uvs, hb.uvs, atol=1e-6), "st (v up) must come back as image UVs (v down)"


def test_fixtures_are_what_the_generator_writes(tmp_path):
    from kirikomi_assets.fixtures import write_fixtures

    for path in write_fixtures(tmp_path):
        rel = path.relative_to(tmp_path)
        if path.suffix == ".usda":  # text layers carry no timestamps; compare them whole
            assert path.read_text() == (FIXTURES / rel).read_text(), rel
        else:
            assert path.read_bytes() == (FIXTURES / rel).read_bytes(), rel


def test_identify_by_content():
    assert identify(FIXTURES / "demo_small.glb") == "gltf"
    assert identify(FIXTURES / "demo_small.usda") == "usd"
    with pytest.raises(InputError, match="not a format"):
        identify(FIXTURES / "bad" / "not_a_model.glb")
    with pytest.raises(InputError, match="no such file"):
        identify(FIXTURES / "nope.glb")
    with pytest.raises(InputError, match="truncated.glb"):
        load(FIXTURES / "bad" / "truncated.glb")


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), long_hair=st.booleans())
def test_the_demo_s_triangles_at_scale_1_are_the_constant_its_budget_is_scaled_by(seed, long_hair):
    """generate_demo scales the tessellation by FACES_AT_SCALE_1 without building a probe: any seed, either hair."""
    from kirikomi_assets.demo import FACES_AT_SCALE_1, _build

    assert _build(DemoOptions(seed=seed, long_hair=long_hair), 1.0).face_count == FACES_AT_SCALE_1


def test_demo_is_deterministic_and_bumpy():
    a, b = generate_demo(DemoOptions(seed=3, faces=3000)), generate_demo(DemoOptions(seed=3, faces=3000))
    assert all(np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, b.parts, strict=True))
    c = generate_demo(DemoOptions(seed=4, faces=3000))
    assert not np.array_equal(a.part("Hair").vertices, c.part("Hair").vertices)
    assert a.face_count == pytest.approx(3000, rel=0.25)

    def bumpiness(part):
        """Median angle between the normals of faces sharing an edge, per edge length over the part's size:
        about 1 for a smooth tessellated sphere whatever its resolution, larger for ridges and clumps."""
        v, f = part.vertices, part.faces
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        face = np.tile(np.arange(len(f)), 3)
        order = np.lexsort(edges.T[::-1])
        e, fo = edges[order], face[order]
        shared = np.all(e[1:] == e[:-1], axis=1)
        angle = np.arccos(np.einsum("ij,ij->i", n[fo[1:][shared]], n[fo[:-1][shared]]).clip(-1, 1))
        length = np.linalg.norm(v[e[1:][shared][:, 0]] - v[e[1:][shared][:, 1]], axis=1)
        size = 0.5 * np.ptp(v[np.unique(f)], axis=0).max()
        return float(np.median(angle / (length / size)))

    # the thesis's test condition: the hair is bumpy where the head is smooth (head ~0.85, hair ~1.5-1.8)
    assert bumpiness(a.part("Head")) < 1.0
    assert bumpiness(a.part("Hair")) > 1.5 * bumpiness(a.part("Head"))


# -- detection and fit ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name, words", [
    ("HairBack", ["hair", "back"]), ("J_Sec_Hair1_L", ["j", "sec", "hair", "l"]),
    ("mixamorig:Head", ["mixamorig", "head"]),
    ("kami_front", ["kami", "front"]), ("髪", ["髪"]), ("chair", ["chair"]),
])
def test_name_words(name, words):
    assert name_words(name) == words


def _named_character(names):
    c = generate_demo(DemoOptions(faces=2000))
    template = c.part("Hair")
    c.parts = [c.part("Head")] + [copy.deepcopy(template) for _ in names]
    for p, n in zip(c.parts[1:], names, strict=True):
        p.name = n
        p.material = -1
    return c


def test_hair_detection_uses_whole_words_and_rejects_facial_hair_and_hats():
    c = _named_character(["HairBack", "kami", "Eyebrow_hair", "HairHat", "Chair", "_HAIR"])
    roles = {cand.part: (cand.role, cand.taken) for cand in NameDetector().classify(c)}
    assert roles["HairBack"] == ("hair", True) and roles["kami"] == ("hair", True)
    assert roles["_HAIR"] == ("hair", True)
    assert roles["Eyebrow_hair"][1] is False and roles["HairHat"][1] is False and roles["Chair"][1] is False


def test_fit_ignores_stray_vertices_and_long_hair():
    c = generate_demo(DemoOptions(faces=4000))
    clean = detect_and_fit(c)
    head = c.part("Head")
    head.vertices = np.concatenate([head.vertices, [[5.0, 9.0, -3.0], [-4.0, -2.0, 7.0]]])
    head.faces = np.concatenate([head.faces, [[len(head.vertices) - 2, len(head.vertices) - 1, 0]]])
    noisy = detect_and_fit(c)
    assert noisy.dropped_vertices == 2
    assert np.allclose(noisy.sphere.center, clean.sphere.center, atol=1e-9)
    short = detect_and_fit(generate_demo(DemoOptions(faces=4000, long_hair=False)))
    assert np.allclose(short.sphere.center, clean.sphere.center, atol=1e-3)
    # the sphere sits in the head: centre near the head's centre, radius near its size
    assert clean.sphere.center == pytest.approx([0, 1.52, 0], abs=0.02)
    # ... and sized like the head with the hair cap it wears (head radii 0.09-0.11, cap 1.07-1.1x)
    assert 0.1 <= clean.sphere.radius <= 0.125


@settings(max_examples=25, deadline=None, derandomize=True)
@given(angles=st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
       shift=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3), scale=st.floats(1e-3, 1e3))
def test_fit_moves_with_its_points_under_rigid_transforms_and_scale(angles, shift, scale):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(400, 3)) * [0.09, 0.11, 0.1] + [0, 1.5, 0]
    frame = HeadFrame(up=[0, 1, 0], forward=[0, 0, 1])
    ref, _ = fit_sphere_to_head(pts, frame)
    a, b, g = angles
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(g), -math.sin(g), 0], [math.sin(g), math.cos(g), 0], [0, 0, 1]])
    R = rz @ ry @ rx
    moved = scale * pts @ R.T + shift
    fit, _ = fit_sphere_to_head(moved, HeadFrame(up=R @ frame.up, forward=R @ frame.forward))
    expected = scale * R @ ref.center + shift
    assert np.allclose(fit.center, expected, atol=1e-9 * max(1.0, np.abs(expected).max()))
    assert fit.radius == pytest.approx(scale * ref.radius, rel=1e-9)


def test_no_hair_is_a_detection_error():
    c = generate_demo(DemoOptions(faces=2000))
    c.parts = [p for p in c.parts if p.name != "Hair"]
    with pytest.raises(DetectionError, match="found no hair"):
        detect_and_fit(c)


def test_cesium_man_has_no_hair():
    c = load(shared_asset("cesiumman.usdz"))
    with pytest.raises(DetectionError, match="found no hair"):
        detect_and_fit(c)


def test_overrides_choose_head_and_hair():
    c = generate_demo(DemoOptions(faces=2000))
    fit = detect_and_fit(c, head="Face", hair=["Body"])
    assert fit.head_parts == ["Face"] and fit.hair_parts == ["Body"]
    with pytest.raises(DetectionError):
        detect_and_fit(c, exclude=["Hair"])


# -- masks -------------------------------------------------------------------------------------------
def test_mask_is_white_on_the_uv_layout_and_black_elsewhere():
    uvs = np.array([[0.1, 0.1], [0.4, 0.1], [0.1, 0.4]])
    faces = np.array([[0, 1, 2]])
    m = rasterize_uv_triangles(uvs, faces, 100)
    assert m[20, 15] == 1 and m[80, 80] == 0
    dil = hair_mask(uvs, faces, MaskOptions(size=100, dilate=3))
    assert dil.sum() > m.sum() and dil[80, 80] == 0
    assert dil[8, 15] == 1, "dilation grows the layout across its border"


def test_unusable_uvs_are_detected():
    c = generate_demo(DemoOptions(faces=2000))
    hair = c.part("Hair")
    assert uv_problem(hair) == ""
    assert "no UVs" in uv_problem(c.part("Head"))
    assert "one point" in uv_problem(hair, np.full_like(hair.uvs, 0.3))
    line = hair.uvs.copy()
    line[:, 1] = 0.5
    assert "one line" in uv_problem(hair, line)
    overlapped = hair.uvs.copy()  # lay the clumps' charts (u > 0.5) over the cap's (u < 0.5)
    overlapped[overlapped[:, 0] > 0.5, 0] -= 0.49
    assert "overlap" in uv_problem(hair, overlapped)


def test_collapsed_uvs_are_unwrapped_and_cached(tmp_path):
    c = load(FIXTURES / "demo_collapsed_uv.glb")
    targets = prepare_hair_targets(c, ["Hair"], MaskOptions(size=128, cache_dir=str(tmp_path)))
    t = targets[0]
    assert t.uv_source == "xatlas" and "one point" in t.uv_reason
    assert uv_problem(c.part("Hair"), t.uvs) == ""
    assert len(list(tmp_path.glob("xatlas-*.npz"))) == 1
    c2 = load(FIXTURES / "demo_collapsed_uv.glb")
    t2 = prepare_hair_targets(c2, ["Hair"], MaskOptions(size=128, cache_dir=str(tmp_path)))[0]
    assert np.array_equal(t2.uvs, t.uvs)


def test_the_unwrap_runs_in_a_child_process_with_xatlas_s_own_result(tmp_path):
    """xatlas runs in a process of its own (masks.XATLAS_CHILD): the same arrays as calling it here."""
    import xatlas

    from kirikomi_assets.masks import _xatlas_in_child

    part = load(FIXTURES / "demo_collapsed_uv.glb").part("Hair")
    got = _xatlas_in_child(part)
    want = xatlas.parametrize(part.rest.astype(np.float32), part.faces.astype(np.uint32))
    assert all(np.array_equal(a, b) for a, b in zip(got, want, strict=True))


def test_a_crash_of_xatlas_is_a_clean_error_naming_the_mesh(tmp_path, monkeypatch, capsys):
    """xatlas 0.0.11 segfaults on some meshes (an 82k-triangle icosphere): in the command's own process that killed
    kirikomi with no message. The child's crash is one line naming the mesh, exit 2, nothing written."""
    from kirikomi_assets import masks
    from kirikomi_assets.cli import main

    monkeypatch.setattr(masks, "XATLAS_CHILD", ("-c", "import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"))
    monkeypatch.setenv("KIRIKOMI_CACHE", str(tmp_path / "cache"))  # not unwrapped before: the child runs
    out = tmp_path / "o"
    code = main(["process", str(FIXTURES / "demo_collapsed_uv.glb"), "-o", str(out), "--size", "32", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "hair mesh 'Hair': xatlas crashed (signal 11)" in err and "Traceback" not in err, err
    assert not out.exists()


@pytest.mark.parametrize("child, outcome", [
    (("-c", "import sys; print('kirikomi: error: invalid choice', file=sys.stderr); sys.exit(2)"), "here"),
    (("-c", "import sys; print('xatlas failed: RuntimeError: bad mesh', file=sys.stderr); sys.exit(3)"), "refused")])
def test_a_child_that_cannot_run_unwraps_here_and_xatlas_s_refusal_names_the_mesh(child, outcome, monkeypatch):
    """A frozen or embedded interpreter, or a child that cannot import the package, is not the mesh's fault: the
    unwrap runs in this process (it blamed the hair's UVs, exit 2; review). xatlas's own refusal names the mesh."""
    from kirikomi_assets import masks
    from kirikomi_assets.errors import InputError

    monkeypatch.setattr(masks, "XATLAS_CHILD", child)
    part = load(FIXTURES / "demo_collapsed_uv.glb").part("Hair")
    if outcome == "here":
        assert masks._xatlas_in_child(part)[1].size == 3 * len(part.faces)
    else:
        with pytest.raises(InputError, match=r"hair mesh 'Hair': xatlas failed \(RuntimeError: bad mesh\)"):
            masks._xatlas_in_child(part)


@pytest.mark.parametrize("quiet", [False, True])
def test_a_long_unwrap_is_announced_unless_quiet(quiet, tmp_path, monkeypatch, capsys):
    """A trial's million-triangle hair sat on 'building masks' for 170 s without a word. The notice is a progress
    line of the command (not -q), and a host program's root logging handler does not print it again."""
    import logging

    from kirikomi_assets import masks
    from kirikomi_assets.cli import main

    monkeypatch.setattr(masks, "ANNOUNCE_UNWRAP_FACES", 0)
    monkeypatch.setenv("KIRIKOMI_CACHE", str(tmp_path / "cache"))
    logger = logging.getLogger("kirikomi_assets")
    before = (logger.level, logger.propagate, list(logger.handlers))
    host: list[str] = []

    class Host(logging.Handler):  # a host program's root handler, at INFO
        def emit(self, record: logging.LogRecord) -> None:
            host.append(record.getMessage())

    root, handler = logging.getLogger(), Host(logging.INFO)
    root_level = root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    try:
        args = ["mask", str(FIXTURES / "demo_collapsed_uv.glb"), "-o", str(tmp_path / "m"), "--mask-size", "64"]
        assert main(args + (["-q"] if quiet else [])) == 0
    finally:
        root.removeHandler(handler)
        root.setLevel(root_level)
    err = capsys.readouterr().err
    assert ("unwrapping hair mesh 'Hair' (3,118 triangles) with xatlas" in err) != quiet, err
    assert not [m for m in host if "unwrapping" in m], host
    assert (logger.level, logger.propagate, list(logger.handlers)) == before


def test_a_long_unwrap_says_it_is_still_at_it(tmp_path, monkeypatch):
    """A 530k-triangle hair sat for 265 s after 'unwrapping ... may take minutes' without another word: an announced
    unwrap says every UNWRAP_HEARTBEAT_S that it is still going, and its result is the same."""
    from kirikomi_assets import masks
    from kirikomi_assets.notices import listening

    monkeypatch.setattr(masks, "ANNOUNCE_UNWRAP_FACES", 0)
    monkeypatch.setattr(masks, "UNWRAP_HEARTBEAT_S", 0.02)  # the child's start alone takes longer
    # a payload over a pipe's 64 KiB, still unread when the first wait ends: a retry of communicate() does not go
    # on sending its input, and the child waited for the rest for ever
    part = generate_demo(DemoOptions(faces=20000)).part("Hair")
    assert 12 * (len(part.vertices) + len(part.faces)) > 4 * 65536
    heard: list[str] = []
    with listening(heard.append):
        vmapping, indices, uvs = masks._xatlas_in_child(part)
    assert heard[0].startswith(f"unwrapping hair mesh 'Hair' ({len(part.faces):,} triangles)"), heard
    assert any(h.startswith("still unwrapping hair mesh 'Hair' with xatlas (") for h in heard[1:]), heard
    assert indices.size == 3 * len(part.faces) and len(uvs) == len(vmapping)


def test_a_library_notice_without_a_listener_goes_to_the_logger():
    """A host program that calls the library (not the command line) gets the notices through logging, as before
    the command line stopped importing logging for them; a listener takes them instead while it listens."""
    import logging

    from kirikomi_assets.notices import listening, notice

    got: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            got.append(record.getMessage())

    logger = logging.getLogger("kirikomi_assets")
    keep, level = Keep(logging.INFO), logger.level
    logger.addHandler(keep)
    logger.setLevel(logging.INFO)
    try:
        notice("a long step: 50% here")
        heard: list[str] = []
        with listening(heard.append):
            notice("heard, not logged")
        notice("logged again")
    finally:
        logger.removeHandler(keep)
        logger.setLevel(level)
    assert got == ["a long step: 50% here", "logged again"] and heard == ["heard, not logged"]


def test_vertex_normals_are_kept_for_the_arrays_they_came_from():
    """Computed once per geometry (the placement's scene, the previews' scene and the USD writer ask), read-only so
    no caller changes the kept copy, and computed anew when the part gets new vertices or faces (an unwrap)."""
    part = generate_demo(DemoOptions(faces=2000)).part("Hair")
    first = part.vertex_normals()
    assert part.vertex_normals() is first and not first.flags.writeable
    assert np.allclose(np.linalg.norm(first, axis=1), 1.0)
    part.vertices = part.vertices * [1.0, 2.0, 1.0]  # stretched: other normals
    stretched = part.vertex_normals()
    assert stretched is not first and not np.allclose(stretched, first)
    part.faces = part.faces[:, ::-1].copy()  # winding flipped: normals turn round
    assert np.allclose(part.vertex_normals(), -stretched)
    import pickle

    for copied in (copy.deepcopy(part), pickle.loads(pickle.dumps(part))):  # a copy keeps no writeable normals
        assert "_vertex_normals" not in copied.__dict__
        assert not copied.vertex_normals().flags.writeable and np.allclose(copied.vertex_normals(), -stretched)


@pytest.mark.parametrize("radius, meters_per_unit, file_format, expected", [
    (0.115, 1.0, "gltf", ""),  # the demo
    (115.0, 0.001, "usd", ""),  # a USD layer in millimetres that says so
    (119.0, 1.0, "vrm1", r"radius of 119 m .* 1000x too large \(exported in millimetres while glTF is in metres"),
    (11.5, 1.0, "usd", r"100x too large \(the geometry looks like centimetres: metersPerUnit should be 0\.01\?"),
    (0.1, 0.01, "usd", r"100x too small \(the geometry looks like metres: metersPerUnit should be 1, and 0\.01 is "
                       r"USD's value when the layer does not set it\?"),
    (11.5, 1.0, "demo", r"100x too large \(a scale applied at export\?"),
    (float("nan"), 1.0, "gltf", ""),
    (0.007, 1.0, "gltf", r"0\.007 m .* 10x too small \(a scale applied at export"),
    (0.5, 1.0, "gltf", ""),  # a chibi's big head, a mascot: left alone
])
def test_a_head_of_the_wrong_size_for_its_units_is_named(radius, meters_per_unit, file_format, expected):
    """A trial's glTF in millimetres (a head 119 m across) went through without a word: the setup works at any scale,
    but an engine shows that character 1000x too large."""
    from kirikomi_assets.fit import scale_problem

    problem = scale_problem(radius, meters_per_unit, file_format)
    assert (re.search(expected, problem) is not None) if expected else problem == "", problem


def test_hair_uvs_on_a_sliver_of_the_texture_are_unwrapped(tmp_path):
    """A trial's hair UVs squeezed into a corner passed the UV checks: process warned and wrote a mask lit on 0.03 %
    of its texels, which its own validate then failed (setup-sane). Under --unwrap auto a material's hair on a
    sliver of its texture (under MIN_LIT_SHARE of the mask's texels, dilation included) is unwrapped instead."""
    from kirikomi_assets.masks import MIN_LIT_SHARE

    options = MaskOptions(size=1024, cache_dir=str(tmp_path / "cache"))
    c = generate_demo(DemoOptions(faces=3000))
    (usual,) = prepare_hair_targets(c, ["Hair"], options)
    assert usual.uv_source == "source" and np.mean(usual.mask > 0) > MIN_LIT_SHARE
    c = generate_demo(DemoOptions(faces=3000))
    c.part("Hair").uvs = 0.3 + c.part("Hair").uvs * 0.01  # 10 texels across
    (squeezed,) = prepare_hair_targets(c, ["Hair"], options)
    assert squeezed.uv_source == "xatlas" and "a sliver" in squeezed.uv_reason, squeezed.uv_reason
    assert np.mean(squeezed.mask > 0) > 100 * MIN_LIT_SHARE
    c = generate_demo(DemoOptions(faces=3000))
    c.part("Hair").uvs = 0.3 + c.part("Hair").uvs * 0.01
    (kept,) = prepare_hair_targets(c, ["Hair"], dataclasses.replace(options, unwrap="never"))
    assert kept.uv_source == "source", "--unwrap never keeps the file's UVs (process warns)"


def test_artist_mask_black_stays_black(tmp_path):
    from PIL import Image

    painted = np.full((64, 64, 3), 255, np.uint8)
    painted[:, :32] = 0  # left half of UV space forbidden
    Image.fromarray(painted).save(tmp_path / "paint.png")
    c = generate_demo(DemoOptions(faces=2000))
    t = prepare_hair_targets(c, ["Hair"], MaskOptions(size=128, artist_mask=str(tmp_path / "paint.png")))[0]
    assert t.mask[:, :64].max() == 0
    assert t.mask[:, 64:].max() == 1


# -- parameter files -----------------------------------------------------------------------------------
def test_parameter_file_and_set_merge():
    data = load_params_file(FIXTURES / "params" / "good.json")
    assert data["h"] == 0.4
    merged = gather_overrides(str(FIXTURES / "params" / "good.json"), ["offset=0.3", "effects=base,highlight"])
    assert merged["offset"] == 0.3 and "h" not in merged and merged["effects"] == ["base", "highlight"]
    with pytest.raises(ParameterError, match="'width'"):
        load_params_file(FIXTURES / "params" / "bad_width.json")
    with pytest.raises(ParameterError, match="name=value"):
        parse_set(["width"])
    with pytest.raises(ParameterError, match="not a number"):
        parse_set(["width=wide"])


def test_parameter_file_must_be_json(tmp_path):
    (tmp_path / "p.json").write_text("{width: 1")
    with pytest.raises(InputError, match="not valid JSON"):
        load_params_file(tmp_path / "p.json")


def test_a_mesh_node_named_head_is_not_a_head_joint():
    """An unrigged file's mesh called Head sits at its node's origin: taking it for the skull-base joint put the
    'joint' 13 sphere radii from the head. Rig names count on joints and plain transform nodes only."""
    unrigged = load(FIXTURES / "demo_small.glb")
    assert any(p.name == "Head" for p in unrigged.parts) and unrigged.head_hint.joint_position is None
    rigged = load(FIXTURES / "variants" / "animated.glb")
    assert rigged.head_hint.joint_name == "Head" and rigged.head_hint.joint_position is not None


def test_repeated_mesh_names_are_renamed_and_said_once():
    """Two characters of one rig repeat every mesh name: four warnings a command said the same thing."""
    from kirikomi_assets.character import Character, check_geometry

    parts = [*generate_demo().parts, *generate_demo().parts]
    for k, part in enumerate(parts):
        part.path = f"/{'Alice' if k < len(parts) // 2 else 'Bob'}/{part.name}"
    character = check_geometry(Character(source="two.usda", format="usd", parts=parts, materials=[]))
    names = [p.name for p in character.parts]
    assert len(set(names)) == len(names) and "Hair_2" in names
    said = [w for w in character.warnings if "used again" in w]
    assert len(said) == 1 and "'Hair_2' (/Bob/Hair)" in said[0], character.warnings
