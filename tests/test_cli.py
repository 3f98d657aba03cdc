"""The command line as a user runs it: exit codes on good and bad inputs, and nothing half-written."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from PIL import Image

from kirikomi_assets.cli import main

from .conftest import FIXTURES, ROOT


def run(*args):
    return subprocess.run([sys.executable, "-m", "kirikomi_assets.cli", *map(str, args)], capture_output=True,
                          text=True)


def test_process_on_the_builtin_demo_writes_everything(tmp_path):
    out = tmp_path / "run"
    result = run("process", "-o", out, "--size", "128", "--mask-size", "256")
    assert result.returncode == 0, result.stderr
    assert "rendering view 'front'" in result.stderr  # progress
    summary = json.loads((out / "summary.json").read_text())
    for rel in [summary["files"]["layer"], summary["files"]["contact_sheet"], *summary["files"]["previews"],
                *summary["files"]["masks"], summary["files"]["geometry"]]:
        assert (out / rel).is_file(), rel
    assert [p.split("/")[-1] for p in summary["files"]["previews"]] == [
        "front.png", "face_up.png", "face_down.png", "side.png", "diagonal.png"]
    with Image.open(out / "previews" / "front.png") as img:
        assert img.size == (128, 128) and img.mode == "RGB"


def help_text(*args) -> str:
    """``kirikomi ARGS --help`` in this process: its stdout (argparse exits 0 after printing)."""
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exit_info:
        main([*args, "--help"])
    assert exit_info.value.code == 0
    return out.getvalue()


def test_every_command_has_help_that_teaches():
    for cmd in ("process", "demo", "inspect", "fit", "mask", "attach", "preview", "bench", "bake", "validate"):
        assert "usage: kirikomi " + cmd in help_text(cmd)
    assert "width [e]" in help_text("process")
    assert run("process", "--help").returncode == 0  # and as a real command line


def test_demo_fit_inspect_mask_attach_preview_chain(tmp_path):
    glb = tmp_path / "demo.glb"
    assert main(["demo", "-o", str(glb), "--faces", "3000"]) == 0
    assert main(["fit", str(glb)]) == 0
    assert main(["inspect", str(glb), "--json"]) == 0
    assert main(["mask", str(glb), "-o", str(tmp_path / "m"), "--mask-size", "128"]) == 0
    assert (tmp_path / "m" / "masks" / "Hair_mask.png").is_file()
    layer = tmp_path / "a" / "setup.usda"
    assert main(["attach", str(glb), "-o", str(layer), "--set", "width=0.2", "--mask-size", "128"]) == 0
    assert main(["preview", str(layer), "-o", str(tmp_path / "p"), "--size", "64", "--views", "front,side",
                 "--set", "opacity=0.5", "-q"]) == 0
    assert sorted(p.name for p in (tmp_path / "p" / "previews").iterdir()) == ["front.png", "side.png"]
    assert main(["preview", str(glb), "-o", str(tmp_path / "s"), "--size", "48", "--sweep", "yaw=0:90:45",
                 "--sweep", "pitch=-30:30:30", "-q", "--exr"]) == 0
    assert len(list((tmp_path / "s" / "previews").glob("*.png"))) == 9
    assert len(list((tmp_path / "s" / "previews").glob("*.exr"))) == 9


def test_demo_usda_output(tmp_path):
    assert main(["demo", "-o", str(tmp_path / "d.usda"), "--faces", "2000"]) == 0
    assert main(["fit", str(tmp_path / "d.usda"), "--json"]) == 0


def test_explicit_camera_in_world_coordinates(tmp_path):
    out = tmp_path / "c"
    r = run("preview", FIXTURES / "demo_small.glb", "-o", out, "--size", "48", "-q",
            "--camera", "eye=0.3,1.6,0.8 target=0,1.52,0 name=left_high")
    assert r.returncode == 0, r.stderr
    assert (out / "previews" / "left_high.png").is_file()


@pytest.mark.parametrize("args, needle", [
    (["process", "missing.glb"], "missing.glb: no such file"),
    (["process", FIXTURES / "bad" / "not_a_model.glb"], "not a format kirikomi reads"),
    (["process", FIXTURES / "bad" / "truncated.glb"], "truncated.glb"),
    (["process", "--set", "width=-1"], "'width'"),
    (["process", "--set", "opacity=2"], "'opacity'"),
    (["process", "--set", "width_mode=wide"], "width_mode"),
    (["process", "--set", "nonsense=1"], "unknown parameter 'nonsense'"),
    (["process", "--params", FIXTURES / "params" / "bad_width.json"], "parameter 'width'"),
    (["process", "--params", FIXTURES / "params" / "bad_limits.json"], "upper_limit"),
    (["process", "--camera", "eye=0,1.5321,0 target=0,1.5321,1"], "move it out of the head"),
    (["process", "--camera", "eye=0,1.5,2 target=0,1.5,0 up=0,0,0"], "up vector is zero"),
    (["process", "--views", "sideways"], "unknown view 'sideways'"),
    (["process", "--sweep", "yaw=90:0:10"], "yaw range"),
    (["process", "--hair", "NoSuchMesh"], "no mesh named 'NoSuchMesh'"),
])
def test_bad_input_exits_2_with_a_clear_message_and_writes_nothing(tmp_path, args, needle):
    out = tmp_path / "never"
    result = run(*args, "-o", out, "--size", "32", "--mask-size", "64")
    assert result.returncode == 2, result.stderr
    assert needle in result.stderr
    assert "Traceback" not in result.stderr
    assert not out.exists()
    assert not list(tmp_path.iterdir()), "no staging leftovers either"


def test_numpy_integer_seeds_and_sizes_are_taken():
    """A script looping over np.arange(n) seeds was refused after the seed check came in (review)."""
    import numpy as np

    from kirikomi_assets.demo import DemoOptions

    options = DemoOptions(seed=np.int64(3), faces=np.int32(6000))
    assert (options.seed, options.faces) == (3, 6000) and type(options.seed) is int


def test_a_negative_demo_seed_is_refused_by_name(tmp_path):
    """numpy refuses negative seeds: a traceback and exit 1 before."""
    result = run("demo", "-o", tmp_path / "d.glb", "--seed", "-1")
    assert result.returncode == 2 and "demo option 'seed'" in result.stderr and "Traceback" not in result.stderr
    assert not list(tmp_path.iterdir())


def test_a_file_without_meshes_says_so(tmp_path):
    """A scene of empty nodes said 'found no hair (meshes: )' and proposed --hair, which has nothing to name."""
    import struct

    doc = json.dumps({"asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"name": "Empty"}],
                      "scene": 0}).encode()
    doc += b" " * (-len(doc) % 4)
    glb = tmp_path / "empty.glb"
    glb.write_bytes(struct.pack("<III", 0x46546C67, 2, 20 + len(doc)) + struct.pack("<II", len(doc), 0x4E4F534A) + doc)
    result = run("fit", glb)
    assert result.returncode == 2 and "holds no meshes" in result.stderr and "--hair" not in result.stderr


def test_renamed_file_is_read_by_its_content(tmp_path):
    renamed = tmp_path / "really_a_glb.usda"
    shutil.copy(FIXTURES / "demo_small.glb", renamed)
    assert main(["fit", str(renamed)]) == 0


def test_inputs_are_never_modified(tmp_path):
    src = tmp_path / "in.glb"
    shutil.copy(FIXTURES / "demo_collapsed_uv.glb", src)
    before = src.read_bytes()
    assert main(["process", str(src), "-o", str(tmp_path / "o"), "--size", "32", "--views", "front", "-q",
                 "--mask-size", "64"]) == 0
    assert src.read_bytes() == before


def test_no_hair_exits_2(tmp_path):
    from kirikomi_assets.demo import generate_demo
    from kirikomi_assets.io.gltf import write_glb

    c = generate_demo()
    c.parts = [p for p in c.parts if p.name != "Hair"]
    write_glb(c, tmp_path / "bald.glb")
    r = run("process", tmp_path / "bald.glb", "-o", tmp_path / "o")
    assert r.returncode == 2 and "found no hair" in r.stderr


def test_inspect_lists_an_asset_detection_fails_on_and_exits_1_fit_json_prints_the_error(tmp_path):
    """inspect exited 0 where fit and process fail (a CI script could not tell), and fit --json printed nothing
    on stdout on an error (a script parsing it got no object)."""
    from kirikomi_assets.demo import generate_demo
    from kirikomi_assets.io.gltf import write_glb

    c = generate_demo()
    c.parts = [p for p in c.parts if p.name != "Hair"]
    bald = write_glb(c, tmp_path / "bald.glb")
    r = run("inspect", bald)
    assert r.returncode == 1 and "problem: " in r.stdout and "found no hair" in r.stdout, r
    r = run("inspect", bald, "--json")
    assert r.returncode == 1 and "found no hair" in json.loads(r.stdout)["problem"]
    r = run("inspect", FIXTURES / "demo_small.glb", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["problem"] == ""
    for command, asset, wanted in (("fit", bald, "found no hair"), ("inspect", FIXTURES / "bad" / "truncated.glb", "")):
        r = run(command, asset, "--json")
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        answer = json.loads(r.stdout)
        assert answer["source"] == str(asset) and answer["exit_code"] == 2 and wanted in answer["error"], answer
        assert answer["error"] in r.stderr, "the same message on stderr"
    r = run("fit", bald)
    assert r.returncode == 2 and r.stdout == "", "no JSON without --json"
    assert "1 detection fails" in help_text("inspect") and '"error": MESSAGE' in help_text("fit")


def test_fit_says_what_the_fit_warned_of():
    """``kirikomi fit`` kept the fit's warnings to itself (two characters in one file, a head 1000x too large)
    while process printed them: it prints them too, and ``--json`` holds them."""
    asset = FIXTURES / "variants" / "tall_23_units.glb"
    r = run("fit", asset)
    assert r.returncode == 0 and f"kirikomi fit: warning: {asset}: the head's sphere has a radius of 1.58 m" in r.stderr
    r = run("fit", asset, "--json")
    assert r.returncode == 0 and "10x too large" in json.loads(r.stdout)["warnings"][0]
    r = run("fit", FIXTURES / "demo_small.glb", "--json")
    assert r.returncode == 0 and "warnings" not in json.loads(r.stdout) and "warning" not in r.stderr, r.stderr


def test_sphere_set_by_hand(tmp_path):
    out = tmp_path / "o"
    r = run("process", FIXTURES / "demo_small.glb", "-o", out, "--size", "32", "--views", "front", "-q",
            "--mask-size", "64", "--sphere", "0,1.53,0,0.13")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sphere"] == {"center": [0.0, 1.53, 0.0], "radius": 0.13}
    assert "--sphere" in summary["head"]["method"]
    bad = run("process", "-o", tmp_path / "x", "--sphere", "0,1,2")
    assert bad.returncode == 2 and "X,Y,Z,R" in bad.stderr
    bad = run("process", "-o", tmp_path / "x", "--sphere", "0,1,2,-1")
    assert bad.returncode == 2 and "radius" in bad.stderr


def test_a_full_turn_sweep_renders_180_once(tmp_path):
    out = tmp_path / "turn"
    assert main(["preview", str(FIXTURES / "demo_small.glb"), "-o", str(out), "--size", "32", "-q",
                 "--sweep", "yaw=-180:180:90"]) == 0
    names = sorted(p.stem for p in (out / "previews").glob("*.png"))
    assert names == ["yaw+0_pitch+0", "yaw+90_pitch+0", "yaw-180_pitch+0", "yaw-90_pitch+0"]


def test_options_with_values_do_not_swallow_the_asset(tmp_path):
    out = tmp_path / "o"
    # the asset follows --hair and --camera: they take one value each, so it stays the positional argument
    assert main(["preview", "--hair", "Hair", "--camera", "eye=0,1.55,0.8 target=0,1.52,0 name=c", "--size", "32",
                 str(FIXTURES / "demo_small.glb"), "-o", str(out), "-q"]) == 0
    assert (out / "previews" / "c.png").is_file()


def test_help_lists_only_options_the_command_takes_and_an_example():
    for cmd in ("demo", "inspect", "fit", "mask"):
        text = help_text(cmd)
        assert "--set" not in text and "band parameters" not in text, cmd
        assert "example:\n  kirikomi " + cmd in text, cmd
    for cmd in ("process", "attach", "preview", "bake", "validate"):
        text = help_text(cmd)
        assert "--set" in text and "width [e]" in text and "example:\n  kirikomi " + cmd in text, cmd
    bench = help_text("bench", "render")
    assert "--sizes" in bench and "--counts" not in bench and "--reference-samples" not in bench


def test_validate_does_not_suggest_an_option_it_lacks(tmp_path, capsys):
    """The fit's advice (--hair) is an option of process: validate says so in its note, as for the fit's warnings
    (it had dropped the advice, leaving 'found no hair' with nothing to do)."""
    from kirikomi_assets.demo import DemoOptions, generate_demo
    from kirikomi_assets.io.gltf import write_glb

    character = generate_demo(DemoOptions(faces=1500))
    for part in character.parts:
        part.name = {"Hair": "Mop", "Head": "Head"}.get(part.name, part.name)
    character.materials[2].name = "Mop"
    glb = write_glb(character, tmp_path / "nohair.glb")
    assert main(["validate", str(glb), "-q"]) == 2
    out = capsys.readouterr().out
    assert "found no hair" in out and "note: --hair is an option of kirikomi process, not of validate" in out, out
    assert out.count(str(glb)) == 1, f"the path is said once: {out}"
    assert main(["fit", str(glb)]) == 2
    assert "name the hair meshes with --hair NAME" in capsys.readouterr().err


def test_fit_json_into_a_closed_pipe_ends_quietly():
    # the reader is gone before kirikomi writes (as with `kirikomi fit --json | head` once head has its lines)
    proc = subprocess.Popen([sys.executable, "-m", "kirikomi_assets.cli", "fit", str(FIXTURES / "demo_small.glb"),
                             "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait() == 0 and err == "", err


@pytest.mark.parametrize("argv, named", [
    (["process", "--size", "abc"], "argument --size: invalid int value: 'abc'"),
    (["process"], "the following arguments are required: -o/--output"),
    (["bench", "render", "--bogus"], "kirikomi bench render: error: unrecognized arguments: --bogus"),
    (["fit", str(FIXTURES / "demo_small.glb"), "--set", "width=0.2"], "kirikomi fit: error: unrecognized"),
    # a misspelled option is named with the nearest, also where it leaves a required one missing
    (["process", "--outptu", "x"], "unrecognized arguments: --outptu; --outptu: did you mean --output?"),
    (["validate", "a.glb", "--jbos", "2"], "unrecognized arguments: --jbos 2; --jbos: did you mean --jobs?"),
    (["bench", "render", "--sizs", "5"], "--sizs: did you mean --sizes?"),
    # an option of other commands is named with them, not matched to a look-alike (--set was '--quiet?')
    (["fit", "a.glb", "--set", "width=0.2"], "--set is an option of attach, bake, batch, preview, process, "
                                             "studio, validate, not of this command"),
    (["process", "-o", "x", "--views", "front", "--bogus"], "unrecognized arguments: --bogus (see"),
    (["-q", "process", "-o", "x"], "kirikomi process: error: -q goes after the command: kirikomi process -q ..."),
    (["procss", "-o", "x"], "invalid choice: 'procss' (choose from 'process', "),
    (["procss", "-o", "x"], "; did you mean 'process'?"),
    (["process", "-o", "x", "--band-edge", "hrad"], "; did you mean 'hard'?"),
    (["process", "-o", "x", "--sphere", "-0.5,1,0,1"], "expected one argument (a value starting with '-' is "
                                                       "written --sphere=-0.5,1,0,1)"),
])
def test_a_bad_option_is_one_line_naming_it_and_where_the_options_are_listed(argv, named, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert err.count("\n") == 1 and named in err and "--help)" in err and "usage:" not in err, err


def test_studio_refuses_an_empty_output_as_process_does(capsys):
    assert main(["studio", str(FIXTURES / "demo_small.glb"), "-o", "", "--no-browser", "-q"]) == 2
    assert "-o '' names no folder" in capsys.readouterr().err


def test_an_unreadable_image_is_named_without_internals(tmp_path, capsys):
    fake = tmp_path / "mask.png"
    fake.write_text("not a picture\n")
    assert main(["process", "-o", str(tmp_path / "out"), "--mask", str(fake), "--size", "32", "-q"]) == 2
    err = capsys.readouterr().err
    assert f"{fake}: not an image kirikomi reads" in err and "BytesIO" not in err and "0x" not in err, err
    assert not (tmp_path / "out").exists()


def test_bench_startup_times_each_command_against_the_imports(tmp_path, monkeypatch):
    """One round of ``bench startup``: every command ran as a fresh process (a failing one is an error naming it)
    and has its ratio; run from a folder holding a ``kirikomi_assets`` source folder of its own (a checkout's
    root), the processes still import the package this one runs, as the entry point does."""
    from kirikomi_assets.bench import bench_startup

    (tmp_path / "kirikomi_assets").mkdir()
    (tmp_path / "kirikomi_assets" / "__init__.py").write_text("raise ImportError('the wrong kirikomi_assets')\n")
    monkeypatch.chdir(tmp_path)
    report = bench_startup(repeat=1)
    assert set(report.data["ratio_to_imports"]) == {"imports", "process", "validate", "validate_glb"}
    assert report.data["ratio_to_imports"]["imports"] == 1.0
    assert all(v > 0 for v in report.data["median_s"].values())
    assert "bytecode cached" in report.text


def test_bench_startup_names_a_command_that_fails(monkeypatch):
    import subprocess

    from kirikomi_assets.bench import bench_startup
    from kirikomi_assets.errors import KirikomiError

    real = subprocess.run
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: real(
        [*cmd, "--no-such-option"] if "validate" in cmd else cmd, **kw))
    with pytest.raises(KirikomiError, match=r"bench startup: 'validate -q .*' exited 2: .*--no-such-option"):
        bench_startup(repeat=1)


def test_schema_files_are_found_from_a_source_checkout_imported_directly(monkeypatch):
    """A checkout's own kirikomi_assets/ has no schemas sub-package (an install maps the top-level schemas/ into
    it): the top-level folder is the one then."""
    import sys
    from pathlib import Path

    import kirikomi_assets
    from kirikomi_assets.package_files import schema_folder

    assert (schema_folder() / "plugInfo.json").is_file()
    monkeypatch.setitem(sys.modules, "kirikomi_assets.schemas", None)  # importing it raises ImportError
    beside = Path(kirikomi_assets.__file__).resolve().parent.parent / "schemas"
    assert schema_folder() == beside
    if beside.parent == ROOT.resolve():  # the tests import this checkout (an editable install): it is there
        assert (beside / "plugInfo.json").is_file()


def test_a_run_builds_only_its_own_command_and_each_parses_and_helps_as_in_the_full_parser():
    from kirikomi_assets.cli import build_parser

    full = build_parser()
    commands = full._subparsers._group_actions[0].choices
    for name, sub in commands.items():
        alone = build_parser(only=name)
        assert list(alone._subparsers._group_actions[0].choices) == list(commands)  # every command still listed
        assert alone._subparsers._group_actions[0].choices[name].format_help() == sub.format_help()
    assert build_parser(only="process").format_help() == full.format_help()  # kirikomi --help is the same
    argv = ["process", "-o", "out", "--views", "front,side", "--set", "width=0.25"]
    assert vars(build_parser(only="process").parse_args(argv)).keys() == vars(full.parse_args(argv)).keys()


@pytest.mark.parametrize("command, option, message", [
    ("process", ["--views", "frnt"], "--views: unknown view 'frnt'"),
    ("process", ["--sweep", "yaw=abc"], "--sweep: yaw range 'abc' is not A:B:S"),
    ("process", ["--size", "0"], "--size 0: the image size must lie in 8..8192"),
    ("preview", ["--views", "nope"], "--views: unknown view 'nope'"),
    ("validate", ["--sweep", "roll=3"], "--sweep: a sweep takes yaw=A:B:S and pitch=A:B:S, got 'roll=3'"),
])
def test_bad_view_options_are_refused_by_name_before_the_asset_is_read(tmp_path, capsys, command, option, message):
    missing = tmp_path / "not_there.glb"  # were it read first, the error would be about it
    argv = [command, str(missing), *option] + (["-o", str(tmp_path / "out")] if command != "validate" else [])
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "not_there" not in err, err
    assert not (tmp_path / "out").exists()


_WHERE_A_LARGE_ARRAY_LIVES = """
import ctypes, sys
import numpy as np
from kirikomi_assets.limits import keep_freed_memory
tuned = sys.argv[1] == "tuned" and keep_freed_memory()
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                     "fsmblks", "uordblks", "fordblks", "keepcost")]
info = ctypes.CDLL(None).mallinfo2
info.restype = MallInfo2
before = info().hblkhd
image = np.ones(4 << 20)  # 32 MiB: a 1024^2 float32 RGBA image and some
print(int(tuned), info().hblkhd - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator is tuned on Linux only")
def test_the_command_line_keeps_image_sized_arrays_on_the_reused_heap(monkeypatch):
    """Tuned, an image-sized array comes from the heap, whose freed memory serves the next one (glibc's default
    maps it from the kernel afresh and unmaps it when freed); the command line tunes its own process."""
    def run_probe(mode):
        result = subprocess.run([sys.executable, "-c", _WHERE_A_LARGE_ARRAY_LIVES, mode], capture_output=True,
                                text=True)
        if result.returncode:
            pytest.skip(f"no glibc mallinfo2 here: {result.stderr.strip().splitlines()[-1]}")
        return [int(v) for v in result.stdout.split()]

    tuned, mapped = run_probe("tuned")
    assert tuned == 1 and mapped < 1 << 20
    _, mapped = run_probe("plain")
    assert mapped >= 32 << 20, "glibc's default maps it apart"
    calls = []
    monkeypatch.setattr("kirikomi_assets.limits.keep_freed_memory", lambda: calls.append(1) or True)
    with pytest.raises(SystemExit):
        main(["--version"])
    assert calls == [1]


_BLAS_THREADS = """
import os, sys
from kirikomi_assets import cli  # noqa: F401  (the command line's module must not load numpy: main sizes BLAS first)
assert "numpy" not in sys.modules
from kirikomi_assets.limits import one_blas_thread
applied = one_blas_thread()
import numpy as np
np.ones((2000, 3)) @ np.ones((3, 3))  # a product of the size a scene's vertices times a frame is
print(int(applied), os.environ.get("OPENBLAS_NUM_THREADS"), len(os.listdir("/proc/self/task")), int(one_blas_thread()))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="counts the process's threads in /proc")
def test_the_command_line_gives_blas_one_thread_unless_the_user_sized_it():
    """OpenBLAS's spinning threads shared the two cores with kirikomi's own (render/embree 1.40 -> 0.82 at 320k
    triangles once gone): the command line sets OPENBLAS_NUM_THREADS=1 before numpy loads, so numpy starts no BLAS
    thread; a value the user set is kept, and once numpy is loaded nothing changes."""
    from kirikomi_assets.limits import BLAS_SIZING_VARIABLES

    env = {k: v for k, v in os.environ.items() if k not in BLAS_SIZING_VARIABLES}
    done = subprocess.run([sys.executable, "-c", _BLAS_THREADS], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "1", "1", "0"], done.stdout
    for name in BLAS_SIZING_VARIABLES:  # the user's own sizing, in any of the variables OpenBLAS reads, stands
        done = subprocess.run([sys.executable, "-c", _BLAS_THREADS], capture_output=True, text=True,
                              env={**env, name: "2"})
        applied, value, threads, _ = done.stdout.split()
        assert applied == "0" and value == ("2" if name == "OPENBLAS_NUM_THREADS" else "None"), (name, done.stdout)
        if (os.cpu_count() or 1) >= 2:
            assert threads == "2", f"{name}=2: OpenBLAS starts its second thread ({done.stdout})"


@pytest.mark.parametrize("command", [["process", "-o", "{ro}/out"], ["demo", "-o", "{ro}/demo.glb"],
                                     ["validate", str(FIXTURES / "demo_small.glb"), "--json", "{ro}/report.json"],
                                     ["batch", str(FIXTURES / "demo_small.glb"), "-o", "{ro}/farm"]])
def test_an_output_on_a_read_only_folder_is_refused_before_the_work(tmp_path, monkeypatch, capsys, command):
    """A read-only file system (or no permission) is named at once, with exit 2, not as a traceback at the end."""
    import os

    ro = tmp_path / "ro"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if os.path.abspath(p) == str(ro)
                        else real_access(p, mode, **kw))
    argv = [a.format(ro=ro) for a in command]
    assert main([*argv, "-q"]) == 2
    err = capsys.readouterr().err
    assert f"cannot write in '{ro}'" in err and "Traceback" not in err, err
    assert list(ro.iterdir()) == []


def test_the_machine_refusing_a_write_midway_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys):
    from kirikomi_assets import pipeline

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "out" / "summary.json"))

    monkeypatch.setattr(pipeline, "write_previews", full_disk)
    assert main(["process", "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.strip().endswith("summary.json: No space left on device") and "Traceback" not in err, err
    assert not (tmp_path / "out").exists(), "nothing half-written"


def test_the_package_and_the_command_line_import_without_numpy_so_an_early_interrupt_is_reported():
    """The console script imports kirikomi_assets.cli before main() runs: nothing heavy may load there, or an
    interrupt in those first tenths of a second ends in a traceback instead of 'kirikomi: interrupted'."""
    code = ("import sys, kirikomi_assets, kirikomi_assets.cli; heavy = [m for m in ('numpy', 'PIL', 'pxr') "
            "if m in sys.modules]; print(heavy); from kirikomi_assets import HighlightParams, view_terms; "
            "print(HighlightParams().width > 0, callable(view_terms))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "[]", out
    assert out[1] == "True True"
    # an interrupt while a command imports numpy is the command's: one line, exit 130
    code = ("import builtins, sys\nreal = builtins.__import__\n"
            "def hook(name, *a, **k):\n    if name == 'numpy':\n        raise KeyboardInterrupt\n"
            "    return real(name, *a, **k)\n"
            "builtins.__import__ = hook\nfrom kirikomi_assets.cli import main\nsys.exit(main(['inspect', 'x.glb']))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 130 and done.stderr.strip() == "kirikomi: interrupted", done.stderr


def test_process_warns_when_the_sphere_fails_the_gates_own_checks(tmp_path, capsys):
    """validate's setup-sane sphere checks run in process too (a few ms), so a sphere off the head is said at
    once, not only at the gate."""
    assert main(["process", str(FIXTURES / "demo_small.glb"), "-o", str(tmp_path / "off"), "--sphere", "0,0.8,0,0.1",
                 "-q"]) == 0
    err = capsys.readouterr().err
    assert "warning: the sphere looks wrong: sphere centre [0.0, 0.8, 0.0] lies outside the hair's bounds" in err
    assert main(["process", str(FIXTURES / "demo_small.glb"), "-o", str(tmp_path / "ok"), "-q"]) == 0
    assert "looks wrong" not in capsys.readouterr().err


def test_processing_a_kirikomi_layer_says_when_its_stored_sphere_is_not_kept(tmp_path, capsys):
    """A layer given to process is fitted anew like any asset; a stored sphere the new fit does not keep (one set
    by hand, or a converted geometry that fits differently) is named with the --sphere that keeps it."""
    assert main(["process", "-o", str(tmp_path / "a"), "--sphere", "0,1.53,0,0.14", "-q"]) == 0
    capsys.readouterr()
    assert main(["process", str(tmp_path / "a" / "kirikomi.usda"), "-o", str(tmp_path / "b"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "holds a kirikomi setup whose sphere" in err and "--sphere 0,1.53,0,0.14" in err, err
    assert main(["process", str(tmp_path / "a" / "kirikomi.usda"), "-o", str(tmp_path / "c"), "--sphere",
                 "0,1.53,0,0.14", "-q"]) == 0
    assert "holds a kirikomi setup" not in capsys.readouterr().err


def test_the_refit_warning_reads_only_a_stored_sphere_of_the_right_type(tmp_path, capsys):
    """A layer without sphere attributes (the schema's fallbacks are no stored sphere) warned to keep centre
    (0, 0, 0) radius 1; a centre of the wrong type was a traceback (review)."""
    assert main(["process", "-o", str(tmp_path / "a"), "-q"]) == 0
    layer = (tmp_path / "a" / "kirikomi.usda").read_text()
    lines = layer.splitlines(keepends=True)
    (tmp_path / "a" / "nosphere.usda").write_text("".join(x for x in lines if "kirikomi:sphere:" not in x))
    (tmp_path / "a" / "badtype.usda").write_text("".join(
        "        double kirikomi:sphere:center = 3\n" if "kirikomi:sphere:center" in x else x for x in lines))
    capsys.readouterr()
    for name in ("nosphere", "badtype"):
        code = main(["process", str(tmp_path / "a" / f"{name}.usda"), "-o", str(tmp_path / name), "-q"])
        err = capsys.readouterr().err
        assert code in (0, 2) and "Traceback" not in err and "holds a kirikomi setup" not in err, (name, err)
