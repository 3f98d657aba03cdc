"""Structure-aware fuzzing of the readers and the glTF writer (Hypothesis, derandomized, bounded).

Valid files are mutated where their structure is: glTF JSON values anywhere in the document tree
(replaced by values of the wrong type, out of range, huge, negative, NaN-like; deleted; arrays truncated or
reordered), GLB containers chunk by chunk (header fields, chunk lengths and types, truncation, extra
chunks), USD text token by token (numbers, names, lines, composition arcs to missing files). Each mutant
is run through the command line in-process; the property is the issue's contract:

* the exit code is 0 or 2 (never a traceback, never 1, which means "findings");
* the run ends within a time bound (no hang);
* the input folder is byte-identical afterwards; nothing is written but under -o.

``derandomize=True`` makes every run of the suite try the same mutants; raise ``FUZZ_EXAMPLES`` in the
environment for a longer local campaign (the report counts how many were tried).
"""

from __future__ import annotations

import copy
import json
import os
import re
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .conftest import FIXTURES
from .hostile import Hang, cli, glb_bytes, read_glb, snapshot

SCALE = float(os.environ.get("FUZZ_EXAMPLES", "1"))


def fuzz_settings(examples: int):
    return settings(max_examples=max(1, int(examples * SCALE)), derandomize=True, database=None, deadline=None,
                    suppress_health_check=list(HealthCheck), print_blob=False)


NASTY_VALUES = [-1, 0, 1, 3, 2**31, 2**32 + 1, 2**63, -(2**31), 1e308, -1e308, 1e-320, 3.5, "", "x" * 300,
                "VEC3", "SCALAR", 5126, 5125, 34962, None, True, False, [], {}, [0, 0, 0], [0, 0, 0, 0],
                [1e308, 1e308, 1e308], [None], {"index": 0}, {"uri": "../../etc/passwd"},
                "data:application/octet-stream;base64,!!", "/etc/passwd", "../outside.bin", "%2e%2e/x.bin"]


def _paths(node, prefix=()):
    """Every (path, value) in a JSON tree, the root excluded."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append((prefix + (k,), v))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:12]):  # long arrays: their first items stand for the rest
            out.append((prefix + (i,), v))
            out += _paths(v, prefix + (i,))
    return out


def _parent(doc, path):
    obj = doc
    for key in path[:-1]:
        obj = obj[key]
    return obj


@st.composite
def mutated_gltf(draw, doc: dict):
    """``doc`` with one to three structural mutations (returns the mutant and a description of them)."""
    doc = copy.deepcopy(doc)
    done = []
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path, value = draw(st.sampled_from(paths))
        parent = _parent(doc, path)
        key = path[-1]
        ops = ["replace", "replace", "delete"]
        if isinstance(value, list) and value:
            ops += ["truncate", "reverse", "duplicate"]
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            ops += ["negate", "huge", "fraction"]
        op = draw(st.sampled_from(ops))
        if op == "replace":
            parent[key] = copy.deepcopy(draw(st.sampled_from(NASTY_VALUES)))
        elif op == "delete":
            del parent[key]
        elif op == "truncate":
            parent[key] = value[: draw(st.integers(0, len(value) - 1))]
        elif op == "reverse":
            parent[key] = value[::-1]
        elif op == "duplicate":
            parent[key] = value + value[:1]
        elif op == "negate":
            parent[key] = -value - 1
        elif op == "huge":
            parent[key] = value * 10**9 + 7
        else:
            parent[key] = value + 0.5
        done.append(f"{op} {'/'.join(map(str, path))}")
    return doc, done


def _outcomes(test: str, codes: list[int]) -> None:
    refused = sum(c == 2 for c in codes)
    print(f"{test}: {len(codes)} mutants, {refused} refused (exit 2), {len(codes) - refused} read (exit 0)")
    assert codes and refused, "no mutant was refused: the mutations are not reaching the reader"


#: FUZZ_TALLY=FILE records every mutant's outcome there (one JSON line each) instead of stopping at the
#: first failure: how the report counts what the fuzz finds (e.g. run against an older checkout)
TALLY = os.environ.get("FUZZ_TALLY")


def _input(tmp_path_factory, prefix: str, name: str, data: bytes | str) -> tuple[Path, Path, Path]:
    """(a fresh run folder, its input folder ``in/``, the input file ``in/<name>`` holding ``data``)."""
    tmp = tmp_path_factory.mktemp(prefix)
    folder = tmp / "in"
    folder.mkdir()
    path = folder / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return tmp, folder, path


def _check_run(tmp_path: Path, folder: Path, args: list, timeout: float = 20.0) -> int:
    if TALLY:
        try:
            return _checked_run(tmp_path, folder, args, timeout, tally=True)
        except BaseException as exc:  # noqa: BLE001 - tallying every kind of failure is the point
            with open(TALLY, "a") as fh:
                fh.write(json.dumps({"command": str(args[0]), "outcome": type(exc).__name__,
                                     "detail": str(exc)[:200]}) + "\n")
            return 2
    return _checked_run(tmp_path, folder, args, timeout)


def _checked_run(tmp_path: Path, folder: Path, args: list, timeout: float, tally: bool = False) -> int:
    before = snapshot(folder)
    try:
        code, _, err = cli(*args, timeout=timeout)
    except Hang as exc:
        raise AssertionError(f"hang: {exc}") from None
    assert code in ((0, 1, 2) if args[0] == "inspect" else (0, 2)), f"exit {code}: {err[-600:]}"  # inspect: 1 = no hair
    assert "Traceback" not in err
    assert snapshot(folder) == before, "the input folder changed"
    written = [p for p in tmp_path.rglob("*") if not p.is_relative_to(folder) and not p.is_relative_to(tmp_path / "o")
               and p != tmp_path / "o"]
    assert written == [], f"written outside -o: {written}"
    if tally:
        with open(TALLY, "a") as fh:
            fh.write(json.dumps({"command": str(args[0]), "outcome": f"exit {code}"}) + "\n")
    return code


SOURCES = {name: read_glb(FIXTURES / name) for name in ("demo_small.glb", "variants/animated.glb",
                                                         "variants/vrm0.vrm")}


@pytest.mark.parametrize("name", list(SOURCES))
def test_fuzz_gltf_json_structure(tmp_path_factory, name):
    doc, blob = SOURCES[name]
    tried = []

    @fuzz_settings(60)
    @given(mutant=mutated_gltf(doc))
    def run(mutant):
        mutated, what = mutant
        tmp, folder, path = _input(tmp_path_factory, "gltf", Path(name).name, glb_bytes(mutated, blob))
        args = ["inspect", path, "--json"]
        if "animations" in doc and len(tried) % 2:
            args = ["preview", path, "-o", tmp / "o", "--time", "0.3", "--size", "16", "--views", "front",
                    "--mask-size", "32", "-q"]
        tried.append((what, _check_run(tmp, folder, args)))

    run()
    _outcomes(name, [c for _, c in tried])


def test_fuzz_gltf_through_the_writer(tmp_path_factory):
    """Mutants that still load go through process, i.e. the extension writer's reads and compaction too."""
    doc, blob = SOURCES["demo_small.glb"]
    codes = []

    @fuzz_settings(20)
    @given(mutant=mutated_gltf(doc))
    def run(mutant):
        mutated, _ = mutant
        tmp, folder, path = _input(tmp_path_factory, "write", "asset.glb", glb_bytes(mutated, blob))
        code = _check_run(tmp, folder, ["process", path, "-o", tmp / "o", "--size", "16", "--views", "front",
                                        "--mask-size", "32", "-q"], timeout=60)
        codes.append(code)
        if code == 0:
            assert (tmp / "o" / "asset_kirikomi.glb").is_file()
        else:
            assert not (tmp / "o").exists()

    run()
    _outcomes("process", codes)


@st.composite
def mutated_glb(draw, raw: bytes):
    """A GLB with its container damaged: header fields, chunk headers, truncation, extra or missing chunks."""
    data = bytearray(raw)
    json_len = struct.unpack_from("<I", data, 12)[0]
    bin_at = 20 + json_len
    fields = {"magic": 0, "version": 4, "length": 8, "json_length": 12, "json_type": 16, "bin_length": bin_at,
              "bin_type": bin_at + 4}
    op = draw(st.sampled_from(["field", "field", "truncate", "append_chunk", "drop_bin", "flip", "swap_chunks",
                               "json_garbage"]))
    if op == "field":
        name = draw(st.sampled_from(sorted(fields)))
        value = draw(st.sampled_from([0, 1, 3, 7, 2**31 - 1, 2**32 - 1, len(data) + 4, len(data) - 4,
                                      0x4E4F534A, 0x004E4942]))
        struct.pack_into("<I", data, fields[name], value)
    elif op == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif op == "append_chunk":
        size = draw(st.sampled_from([0, 4, 2**31]))
        data += struct.pack("<II", size, draw(st.sampled_from([0x004E4942, 0x4E4F534A, 0x12345678]))) + b"\0" * 8
        struct.pack_into("<I", data, 8, len(data))
    elif op == "drop_bin":
        data = data[:bin_at]
        struct.pack_into("<I", data, 8, len(data))
    elif op == "flip":
        at = draw(st.integers(0, len(data) - 1))
        data[at] ^= draw(st.integers(1, 255))
    elif op == "swap_chunks":
        json_chunk, bin_chunk = data[12:bin_at], data[bin_at:]
        data = data[:12] + bin_chunk + json_chunk
    else:
        at = draw(st.integers(20, bin_at - 1))
        data[at:at + 1] = draw(st.sampled_from([b"\xff", b"{", b"]", b"\0", b'"', b"NaN"]))
    return bytes(data), op


def test_fuzz_glb_chunks(tmp_path_factory):
    raw = (FIXTURES / "variants" / "vrm0.vrm").read_bytes()
    codes = []

    @fuzz_settings(60)
    @given(mutant=mutated_glb(raw))
    def run(mutant):
        data, _ = mutant
        tmp, folder, path = _input(tmp_path_factory, "glb", "c.vrm", data)
        codes.append(_check_run(tmp, folder, ["inspect", path, "--json"]))

    run()
    _outcomes("glb chunks", codes)


def _small_usda() -> str:
    import tempfile

    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.usd import write_usd_geometry

    with tempfile.TemporaryDirectory() as tmp:
        path = write_usd_geometry(generate_demo(DemoOptions(faces=600)), Path(tmp) / "small.usda")
        return path.read_text()


NASTY_NUMBERS = ["nan", "inf", "-inf", "-1", "0", "1e309", "-1e309", "99999999999", "3.5", "-2147483649", "1e-320"]
INSERTED_LINES = ["    subLayers = [@missing.usda@]", "    prepend references = @missing.usda@</X>",
                  "    prepend payload = @gone.usdc@", "    metersPerUnit = nan", "    upAxis = \"W\"",
                  "int[] faceVertexCounts = [3, 3, 3, -7, 100000]", "point3f[] points = [(nan, 0, 0)]",
                  "asset inputs:file = @/etc/passwd@", "rel material:binding = </Nowhere>", "}", "{", "("]


@st.composite
def mutated_usda(draw, text: str):
    """USD text with one to three token-level mutations (numbers, names, lines, composition arcs)."""
    lines = text.split("\n")
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["number", "number", "name", "delete_line", "duplicate_line", "swap_lines",
                                   "insert_line", "truncate"]))
        k = draw(st.integers(0, len(lines) - 1))
        if op == "number":
            numbers = list(re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?", lines[k]))
            if numbers:
                m = numbers[draw(st.integers(0, min(len(numbers), 50) - 1))]
                lines[k] = lines[k][:m.start()] + draw(st.sampled_from(NASTY_NUMBERS)) + lines[k][m.end():]
        elif op == "name":
            names = re.findall(r"[A-Za-z_][A-Za-z0-9_:]*", lines[k])
            pool = ["faceVertexCounts", "faceVertexIndices", "points", "primvars:st", "Mesh", "Xform", "over",
                    "def", "class", "uniform", "float3[]", "int[]", "token", "asset", "rel"]
            if names:
                old = draw(st.sampled_from(names[:30]))
                lines[k] = lines[k].replace(old, draw(st.sampled_from(pool)), 1)
        elif op == "delete_line" and len(lines) > 1:
            del lines[k]
        elif op == "duplicate_line":
            lines.insert(k, lines[k])
        elif op == "swap_lines":
            j = draw(st.integers(0, len(lines) - 1))
            lines[k], lines[j] = lines[j], lines[k]
        elif op == "insert_line":
            lines.insert(k, draw(st.sampled_from(INSERTED_LINES)))
        else:
            lines[k] = lines[k][: draw(st.integers(0, len(lines[k])))]
            lines = lines[: k + 1]
    return "\n".join(lines)


def test_fuzz_usd_text(tmp_path_factory):
    text = _small_usda()
    codes = []

    @fuzz_settings(70)
    @given(mutant=mutated_usda(text))
    def run(mutant):
        tmp, folder, path = _input(tmp_path_factory, "usd", "c.usda", mutant)
        codes.append(_check_run(tmp, folder, ["inspect", path, "--json"]))

    run()
    _outcomes("usd text", codes)


def test_fuzz_kirikomi_layers(tmp_path_factory):
    """Mutated setup layers through preview (stored parameters, hair relationships, mask paths)."""
    base = tmp_path_factory.mktemp("layer")
    (base / "src.usda").write_text(_small_usda())
    code, _, err = cli("attach", base / "src.usda", "-o", base / "k.usda", "--mask-size", "32")
    assert code == 0, err
    # the layer names its source relative to the folder it was written in; the mutants live elsewhere
    text = re.sub(r"@[^@]*src\.usda@", "@./src.usda@", (base / "k.usda").read_text())
    files = {p.relative_to(base): p.read_bytes() for p in base.rglob("*") if p.is_file() and p.name != "k.usda"}
    codes = []

    @fuzz_settings(25)
    @given(mutant=mutated_usda(text))
    def run(mutant):
        tmp = tmp_path_factory.mktemp("lay")
        folder = tmp / "in"
        for rel, data in files.items():
            (folder / rel).parent.mkdir(parents=True, exist_ok=True)
            (folder / rel).write_bytes(data)
        (folder / "k.usda").write_text(mutant)
        codes.append(_check_run(tmp, folder, ["preview", folder / "k.usda", "-o", tmp / "o", "--size", "16",
                                              "--views", "front", "-q"], timeout=60))

    run()
    _outcomes("kirikomi layers", codes)


def test_fuzz_json_is_written_strictly(tmp_path):
    """The reports a fuzzed run writes are strict JSON (no NaN), so any JSON reader can read them."""
    folder = tmp_path / "in"
    folder.mkdir()
    (folder / "bad.usda").write_text(_small_usda().replace("metersPerUnit = 1", "metersPerUnit = nan"))
    code, _, _ = cli("validate", folder, "--json", tmp_path / "r.json", "--size", "32", "--sweep", "yaw=0")
    assert code == 2
    json.loads((tmp_path / "r.json").read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the report"))
