"""The ``kirikomi`` command line: parses options, calls the library, maps errors to exit codes.

Exit codes: 0 ok; 1 findings (validation failed); 2 bad input or usage (the message names the file,
mesh or parameter). Progress goes to stderr, results to stdout. Every command's work is one library
call (``pipeline.process``, ``bake.bake_asset``, ``validate.validate_paths`` ...); this module only turns
options into the typed options objects those take, and their results into lines.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path

from .errors import KirikomiError, KirikomiWarning, ParameterError

EXIT_CODES = "exit codes: 0 ok, 1 findings (validate), 2 bad input or usage"
INSPECT_EXIT_CODES = ("exit codes: 0 ok, 1 detection fails (the listing shows what was seen and, under 'problem', "
                      "why), 2 bad input or usage")
JSON_ERRORS = ("With --json an error in the run (not in the command line itself) is JSON on stdout too: {\"source\": "
               "ASSET, \"error\": MESSAGE, \"exit_code\": CODE}, with the message on stderr as always.")


#: when this command started (set by :func:`main`): progress lines and notices print seconds since then
_STARTED: list[float] = []


class _Progress:
    """One line per step on stderr; quiet with --quiet."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.start = _STARTED[0] if _STARTED else time.perf_counter()  # the clock the notices print by too

    def __call__(self, message: str, step: int, total: int) -> None:
        if not self.quiet:
            print(f"[{time.perf_counter() - self.start:6.2f}s] {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _named_by(option: str):
    """Re-raise a refusal inside the block with ``option`` (what gave the value) in front of its message."""
    try:
        yield
    except KirikomiError as exc:
        raise type(exc)(f"{option}: {exc}") from exc


def _one_file_each(*outputs: tuple[str, str | None]) -> None:
    """Refuse two output options naming one file: each is checked before either exists, so the second written
    would replace the first whatever its kind."""
    given = [(option, path) for option, path in outputs if path]
    for k, (option, path) in enumerate(given):
        for other, other_path in given[k + 1:]:
            if os.path.realpath(path) == os.path.realpath(other_path):
                raise ParameterError(f"{option} and {other} name one file '{path}': give each its own")


def _split_items(values: list[str] | None) -> list[str]:
    """Repeatable options whose value may hold several space-separated items (``--sweep "yaw=.. pitch=.."``)."""
    return [item for v in values or [] for item in v.split()]


def _add_param_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("highlight parameters (listed below)")
    g.add_argument("--params", metavar="FILE", help="JSON file of band parameters (schema: "
                   "schemas/kirikomi_params.schema.json)")
    g.add_argument("--set", dest="sets", action="append", metavar="NAME=VALUE", default=[],
                   help="override one parameter, e.g. --set width=0.25 --set color=#ffeedd (repeatable)")


def _add_fit_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("head and hair detection")
    g.add_argument("--head", metavar="MESH", help="mesh (name or path) to fit the sphere to")
    g.add_argument("--hair", action="append", metavar="MESH", default=[],
                   help="a hair mesh (name or path, as inspect lists them); repeat for several")
    g.add_argument("--exclude", action="append", metavar="MESH", default=[],
                   help="a mesh never to treat as hair; repeat for several")
    g.add_argument("--sphere", metavar="X,Y,Z,R", help="set the highlight sphere by hand (world coordinates and "
                   "units of the asset) instead of the fitted one")
    g.add_argument("--head-frame", choices=("auto", "convention"), default="auto",
                   help="head up and front: the format's convention (glTF +Y up +Z front, VRM 0.x -Z, USD's "
                        "upAxis) unless the geometry clearly says otherwise (auto, the default: the body below "
                        "the head, the face where no hair covers it), or the convention always")
    g.add_argument("--detector", default="names", metavar="NAME",
                   help="head/hair detector plugin (entry-point group kirikomi_assets.detectors; built in: names)")
    g.add_argument("--auto-place", action="store_true",
                   help="when the band hides from the front (under a hat, off the hair), use the offset and "
                        "limits the check proposes (stored as ordinary parameters)")


def _add_mask_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("hair masks")
    g.add_argument("--mask-size", type=int, default=1024, metavar="N", help="mask resolution in texels (1024)")
    g.add_argument("--dilate", type=int, default=4, metavar="TEXELS",
                   help="grow masks across UV seams by this many texels (4)")
    g.add_argument("--mask", metavar="FILE", help="artist-painted mask: its black texels never get the band")
    g.add_argument("--unwrap", choices=("auto", "always", "never"), default="auto",
                   help="xatlas unwrap: only when the hair UVs are missing/collapsed/overlapping (auto)")


def _add_setup_options(p: argparse.ArgumentParser) -> None:
    """What builds a setup from an asset: band parameters, detection overrides, mask options."""
    _add_param_options(p)
    _add_fit_options(p)
    _add_mask_options(p)


def _add_view_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("views (default: the five thesis views)")
    g.add_argument("--views", metavar="NAMES", help="comma list of front, face_up, face_down, side, diagonal, "
                   "back, top")
    g.add_argument("--sweep", action="append", metavar="AXIS=A:B:S", help="orbit sweep in the head frame, degrees "
                   "from A to B in steps of S, e.g. --sweep yaw=-90:90:45 --sweep pitch=-30:30:30 (or both in one "
                   "quoted value); a single number is one angle")
    g.add_argument("--camera", action="append", metavar="'KEY=VALUE ...'", default=[],
                   help="explicit camera in the asset's world coordinates, one quoted value: "
                        "'eye=x,y,z target=x,y,z [up=x,y,z] [fov=deg] [name=label]' (repeatable)")
    g = p.add_argument_group("rendering")
    g.add_argument("--size", type=int, default=512, metavar="PX", help="image width and height (512)")
    g.add_argument("--samples", type=int, default=1, metavar="N", help="rays per pixel per axis; 2 = 4 rays (1)")
    g.add_argument("--band-edge", choices=("analytic", "hard"), default="analytic",
                   help="analytic: anti-aliased band edge from its screen derivative; hard: thesis test")
    g.add_argument("--exr", action="store_true", help="also write linear half-float EXR previews")
    _add_backend_option(g)
    _add_time_options(p)


def _add_backend_option(g) -> None:
    g.add_argument("--backend", choices=("auto", "embree", "raster"), default="auto",
                   help="primary visibility: embree, or the compiled rasteriser (the same hits; for machines "
                        "without embree, e.g. ARM); auto = embree where installed (auto)")


def _add_time_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("animation (glTF/VRM animations, USD time samples, UsdSkel)")
    g.add_argument("--time", type=float, metavar="SECONDS", help="pose the character at this time")
    g.add_argument("--frame", type=float, metavar="N", help="pose at frame N (N / --fps seconds)")
    g.add_argument("--fps", type=float, default=24.0, help="frames per second for --frame (24)")


def _mask_options(args):
    from .masks import MaskOptions

    return MaskOptions(size=args.mask_size, dilate=args.dilate, artist_mask=args.mask, unwrap=args.unwrap)


def _fit_options(args):
    from .errors import ParameterError
    from .pipeline import FitOptions

    sphere = None
    if getattr(args, "sphere", None):
        try:
            sphere = tuple(float(v) for v in args.sphere.split(","))
        except ValueError as exc:
            raise ParameterError(f"--sphere '{args.sphere}' is not X,Y,Z,R") from exc
        if len(sphere) != 4 or not all(math.isfinite(v) for v in sphere):
            raise ParameterError(f"--sphere '{args.sphere}' needs four finite numbers X,Y,Z,R")
        from .setup import Sphere

        with _named_by("--sphere"):  # refused now, by the option's name, not when the first view is placed
            Sphere(center=sphere[:3], radius=sphere[3])
    return FitOptions(head=args.head, hair=tuple(args.hair), exclude=tuple(args.exclude), sphere=sphere,
                      head_frame=getattr(args, "head_frame", "auto"),
                      detector=args.detector, auto_place=args.auto_place)


def _overrides(args) -> dict:
    from .parameters import gather_overrides

    return gather_overrides(args.params, args.sets)


def _render_options(args):
    from .render.renderer import RenderOptions

    if not 8 <= args.size <= 8192:  # RenderOptions would name its width, not the option given
        raise KirikomiError(f"--size {args.size}: the image size must lie in 8..8192 pixels")
    return RenderOptions(width=args.size, height=args.size, samples=args.samples, band_edge=args.band_edge,
                         backend=args.backend)


def _time(args) -> float | None:
    if args.time is not None and args.frame is not None:
        raise KirikomiError("give --time or --frame, not both")
    for option, value in (("--time", args.time), ("--frame", args.frame), ("--fps", args.fps)):
        if value is not None and not math.isfinite(value):
            raise KirikomiError(f"{option} must be a finite number, got {value}")
    if args.frame is not None:
        if args.fps <= 0:
            raise KirikomiError(f"--fps must be > 0, got {args.fps}")
        return args.frame / args.fps
    return args.time


def _view_spec(args):
    from .pipeline import ViewSpec

    names = tuple(v.strip() for v in args.views.split(",") if v.strip()) if args.views else ()
    if args.views is not None and not names:  # '--views ,,' or '--views ""' would silently mean the defaults
        raise ParameterError(f"--views '{args.views}' names no view (a comma list such as front,side)")
    sweep = tuple(_split_items(args.sweep))
    # ViewSpec refuses bad names and sweeps now, before the asset is read; each is named by its option
    with _named_by("--views"):
        ViewSpec(names=names)
    with _named_by("--sweep"):
        ViewSpec(sweep=sweep)
    return ViewSpec(names=names, sweep=sweep, cameras=tuple(tuple(c.split()) for c in args.camera))


# ---------------------------------------------------------------------------------------------------
def cmd_demo(args) -> int:
    from .demo import DemoOptions, generate_demo
    from .files import check_output_file
    from .io.gltf import write_glb
    from .io.usd import write_usd_geometry

    ext = Path(args.output).suffix.lower()
    if ext not in (".glb", ".usda", ".usdc", ".usd"):
        raise KirikomiError(f"{args.output}: demo output must end in .glb, .usda, .usdc or .usd")
    out = check_output_file(args.output, what="-o", kind="glb" if ext == ".glb" else "usd")
    character = generate_demo(DemoOptions(seed=args.seed, faces=args.faces, long_hair=not args.short_hair))
    if ext == ".glb":
        write_glb(character, out)
    else:
        write_usd_geometry(character, out)
    print(f"wrote {out}: {character.face_count} triangles, meshes "
          + ", ".join(f"{p.name} ({len(p.faces)})" for p in character.parts))
    return 0


def cmd_inspect(args) -> int:
    from .pipeline import inspect_character, load_character

    info = inspect_character(load_character(args.asset), detector=args.detector)
    code = 1 if info["problem"] else 0  # listed, but fit and process would fail on it: a script can tell
    if args.json:
        print(json.dumps(info, indent=2))
        return code
    lo, hi = info["bounds"]["min"], info["bounds"]["max"]
    print(f"{info['source']}  [{info['format']}]  up {info['units']['world_up']}  "
          f"{info['units']['meters_per_unit']} m/unit")
    print(f"bounds {[round(float(x), 4) for x in lo]} .. {[round(float(x), 4) for x in hi]}")
    hj = info["head_joint"]
    where = [round(float(x), 4) for x in hj["position"]] if hj["position"] else ""
    why = f"({hj['reason']})" if hj["reason"] else ""
    print(f"head joint: {hj['name'] or '(none)'} {where} {why}  forward {hj['forward']}")
    if info["joints"]:
        print(f"{info['joints']} joints; spring-bone groups: {', '.join(info['spring_groups']) or '(none)'}")
    print(f"{len(info['meshes'])} meshes:")
    for m in info["meshes"]:
        mark = "+" if m["taken"] else "-"
        print(f"  {mark} {m['name']:<24} {m['triangles']:>7} tris  role={m['role']:<5} uvs: {m['uvs']}")
        print(f"      {m['reason']}")
    if info["problem"]:
        print(f"problem: {info['problem']}")
    return code


def cmd_fit(args) -> int:
    from .fit import detect_and_fit
    from .highlight import HighlightParams
    from .pipeline import apply_sphere_override, fit_placement, load_character, warn_of_fit

    character = load_character(args.asset)
    options = _fit_options(args)
    fit = detect_and_fit(character, head=options.head, hair=list(options.hair) or None,
                         exclude=list(options.exclude), detector=options.detector, head_frame=options.head_frame)
    apply_sphere_override(fit, options.sphere)
    warn_of_fit(character, fit)
    fit_placement(character, fit, HighlightParams(), options.auto_place)
    if args.json:
        print(json.dumps(fit.to_dict(), indent=2))
        return 0
    c = fit.sphere.center
    print(f"head:   {', '.join(fit.head_parts) or '(no head mesh)'}")
    print(f"hair:   {', '.join(fit.hair_parts)}")
    print(f"sphere: centre ({c[0]:.6g}, {c[1]:.6g}, {c[2]:.6g})  radius {fit.sphere.radius:.6g} "
          f"(source world units)")
    print(f"frame:  up A {fit.frame.up.round(4).tolist()}  forward B {fit.frame.forward.round(4).tolist()}")
    print(f"how:    {fit.method}")
    if fit.occluders:
        print("over the hair: " + "; ".join(f"{o['part']} ({o['reason']})" for o in fit.occluders))
    print(f"band:   {fit.placement['message']}")
    print("why:")
    for cand in fit.candidates:
        print(f"  {'+' if cand.taken else '-'} {cand.part}: {cand.role}; {cand.reason}")
    return 0


def cmd_mask(args) -> int:
    from .files import OutputLock

    with OutputLock(args.output):  # a second writer of this OUT is refused now, not after the long work
        return _cmd_mask(args)


def _cmd_mask(args) -> int:
    from .files import check_output_dir, staged_directory
    from .highlight import HighlightParams
    from .pipeline import build_setup, load_character, run_inputs, write_mask_files

    check_output_dir(args.output, [args.asset])
    character = load_character(args.asset)
    _, setup = build_setup(character, HighlightParams(), _fit_options(args), _mask_options(args))
    with staged_directory(args.output, run_inputs(args.asset, _mask_options(args))) as stage:
        files = write_mask_files(character, setup, stage)
    for hair in setup.hair:
        print(f"{hair.part}: {hair.mask_file}  ({hair.uv_reason}; {100 * float((hair.mask > 0).mean()):.1f}% "
              f"of texels allowed)")
    print(f"wrote {', '.join(str(Path(args.output) / f) for f in files)}")
    return 0


def cmd_attach(args) -> int:
    from .files import check_output_file, staged_files
    from .pipeline import attach, load_setup, run_inputs
    from .usd_schema import check_replaceable_layer, refuse_files_of_other_layers

    out = check_output_file(args.output, [args.asset], what="-o", kind="usd-layer")
    if out.suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise KirikomiError(f"{out}: the layer must end in .usda, .usdc or .usd")
    check_replaceable_layer(out)
    character, setup, _ = load_setup(args.asset, None, _overrides(args), _fit_options(args), _mask_options(args))
    inputs = run_inputs(args.asset, _mask_options(args), (args.params,))
    with staged_files(out.parent, out.name, inputs,
                      check_replaced=lambda paths: refuse_files_of_other_layers(out, paths)) as stage:
        files = attach(character, setup, stage / out.name)
    written = [files["layer"], *([files["geometry"]] if "geometry" in files else []), *files.get("textures", []),
               *files["masks"]]
    print(f"wrote {', '.join(str(out.parent / f) for f in written)}; the layer references "
          f"{files.get('geometry', character.source)}")
    return 0


def cmd_preview(args) -> int:
    from .files import OutputLock

    with OutputLock(args.output):  # a second writer of this OUT is refused now, not after the long work
        return _cmd_preview(args)


def _cmd_preview(args) -> int:
    from .files import check_output_dir, staged_directory
    from .pipeline import load_setup, render_setup, render_views, run_inputs, write_previews

    check_output_dir(args.output, [args.asset, args.params])
    progress = _Progress(args.quiet)
    views, options = _view_spec(args), _render_options(args)  # refused before the asset is read
    character, setup, _ = load_setup(args.asset, None, _overrides(args), _fit_options(args), _mask_options(args),
                                     time=_time(args))
    setup = render_setup(character, setup)
    cams = views.resolve(setup)
    results = render_views(character, setup, cams, options, progress=progress)
    with staged_directory(args.output, run_inputs(args.asset, _mask_options(args), (args.params,))) as stage:
        files = write_previews(results, stage, exr=args.exr, title=f"kirikomi - {Path(args.asset).name}")
    print(f"wrote {len(results)} previews in {Path(args.output) / 'previews'} and "
          f"{Path(args.output) / files['contact_sheet']}")
    return 0


def _process_options(args):
    """``kirikomi process``'s options (also every asset's in ``kirikomi batch``); band parameters go separately."""
    from .pipeline import ProcessOptions

    return ProcessOptions(fit=_fit_options(args), mask=_mask_options(args), render=_render_options(args),
                          views=_view_spec(args), exr=args.exr, time=_time(args))


def cmd_process(args) -> int:
    from .pipeline import process

    progress = _Progress(args.quiet)
    overrides = _overrides(args)
    options = _process_options(args)
    summary = process(args.asset, args.output, options, overrides=overrides, progress=progress,
                      extra_inputs=(args.params,))
    out = Path(args.output)
    c = summary["sphere"]["center"]
    files = summary["files"]
    print(f"head {', '.join(summary['head']['parts']) or '-'}; hair {', '.join(h['part'] for h in summary['hair'])}")
    print(f"sphere centre ({c[0]:.5g}, {c[1]:.5g}, {c[2]:.5g}) radius {summary['sphere']['radius']:.5g}")
    written = [files["layer"], *([files["geometry"]] if "geometry" in files else []),
               *([files["gltf"]] if "gltf" in files else []), files["contact_sheet"], files["summary"]]
    textures = f", {len(files['textures'])} textures" if files.get("textures") else ""
    print(f"wrote {', '.join(str(out / f) for f in written)}, {len(files['masks'])} masks{textures} and "
          f"{len(files['previews'])} previews")
    return 0


def cmd_bake(args) -> int:
    from .bake import BakeOptions, bake_asset

    options = BakeOptions(views=args.views, sweep=tuple(_split_items(args.sweep)), size=args.size,
                          distance=args.distance, fov_y=args.fov, exr=args.exr, time=_time(args))
    index = bake_asset(args.asset, args.output, options, _overrides(args), _fit_options(args), _mask_options(args),
                       progress=_Progress(args.quiet), extra_inputs=(args.params,))
    out = Path(args.output)
    gltf = f", {out / index['gltf']}" if index.get("gltf") else ""
    print(f"baked {index['baked_now']} textures ({len(index['textures']) - index['baked_now']} unchanged) for "
          f"{len(index['views'])} views at {args.size}^2 into {out / 'bake'}; wrote {out / 'bake' / 'index.json'}, "
          f"{out / 'kirikomi_bake.usda'}{gltf}")
    return 0


def _validation_choices(config_file: str | None, rules_text: str | None, sweep: list[str] | None
                        ) -> tuple[dict | None, tuple[str, ...], tuple[str, ...]]:
    """``--config``, ``--rules`` and ``--sweep`` of a validation (``validate``, ``batch``'s validate step): the studio
    config read and checked, the rules (each a known one) and the sweep (the option's, else the config's, else the
    default)."""
    from . import plugins
    from .render.camera import parse_sweep
    from .validate import DEFAULT_SWEEP, load_config

    config = load_config(config_file) if config_file else None
    rules = tuple(r.strip() for r in rules_text.split(",") if r.strip()) if rules_text else ()
    known = plugins.names("rules")
    for r in rules:
        if r not in known:
            raise KirikomiError(f"unknown rule '{r}'; see kirikomi validate --list-rules")
    chosen = tuple(_split_items(sweep)) or tuple((config or {}).get("sweep", DEFAULT_SWEEP))
    with _named_by("--sweep" if sweep else f"{config_file}: sweep"):  # checked now, before any asset is read
        parse_sweep(chosen)
    return config, rules, chosen


def cmd_validate(args) -> int:
    from . import plugins
    from .validate import ValidateOptions, exit_code, report_json, validate_paths, write_json_report

    if args.list_rules:
        for name in plugins.names("rules"):
            rule = plugins.load("rules", name)
            limits = ", ".join(f"{k}={v}" for k, v in rule.thresholds.items())
            print(f"{name:<26} {rule.severity:<8} {rule.description}" + (f"  [{limits}]" if limits else ""))
        return 0
    if not args.paths:
        raise KirikomiError("give one or more assets, layers or folders to validate (or --list-rules)")
    config, rules, sweep = _validation_choices(args.config, args.rules, args.sweep)
    overrides = _overrides(args) or None
    options = ValidateOptions(sweep=sweep, rules=rules, size=args.size, overrides=overrides, config=config,
                              keep_images=bool(args.html), backend=args.backend)
    from .files import check_output_file
    from .validate import walk_paths

    files, skipped = walk_paths(args.paths)
    inputs = [*files, *(s["path"] for s in skipped), args.params, args.config]
    _one_file_each(("--json", args.json), ("--html", args.html))
    for report_file, kind in ((args.json, "json"), (args.html, "html")):
        if report_file is not None:
            check_output_file(report_file, inputs, what="report", kind=kind)
    results = validate_paths(files, options, jobs=args.jobs, progress=_Progress(args.quiet))
    problem = "" if results else f"no assets found in {', '.join(args.paths)}"
    report = report_json(results, skipped, args.strict, problem)
    # the report is always written (CI reads it), also when nothing could be checked
    if args.json:
        write_json_report(args.json, report)
    if args.html:
        from .report import write_html_report

        write_html_report(args.html, results, report)
    if not results:
        raise KirikomiError(problem)
    for r in results:
        errors = sum(f["severity"] == "error" for f in r["findings"])
        warnings = sum(f["severity"] == "warning" for f in r["findings"])
        if r["error"]:  # it could not be checked: no findings to count, only why (the path said once)
            why = r["error"].removeprefix(f"{r['path']}: ")
            print(f"{r['status']:<9} {r['path']}  {why}")
        else:
            print(f"{r['status']:<9} {r['path']}  ({errors} errors, {warnings} warnings)")
        for f in r["findings"]:
            if f["severity"] != "info" or args.verbose:
                views = f" [{', '.join(f['views'])}]" if f["views"] else ""
                print(f"    {f['severity']:<7} {f['rule']}: {f['message']}{views}")
    for item in skipped:
        print(f"{'skipped':<9} {item['path']}  ({item['reason']})")
    _note_options_of_process(args.parser, results)
    s = report["summary"]
    if len(results) > 1 or skipped:
        print(f"{s['assets']} assets: {s['passed']} passed, {s['warnings']} with warnings, {s['failed']} failed, "
              f"{s['errors']} could not be checked" + (f"; {s['skipped']} skipped" if skipped else ""))
    return exit_code(results, args.strict)


def _note_options_of_process(parser: argparse.ArgumentParser, results: list[dict]) -> None:
    """Where the report's messages (the fit's, shared with process) advise options that validate does not take
    (--head, --hair, --sphere ...), say once how to use them: the setup is made by process, then validated."""
    import re

    texts = [r.get("error") or "" for r in results] + [w for r in results for w in r.get("warnings", [])]
    texts += [f["message"] for r in results for f in r["findings"]]
    advised = dict.fromkeys(o for t in texts for o in re.findall(r"(?<![\w-])--[a-z][a-z-]+", t))
    foreign = [o for o in advised if not _accepts(parser, o)]
    if not foreign:
        return
    process = build_parser(only="process").command_parsers["process"]
    theirs = [o for o in foreign if _accepts(process, o)]
    if theirs:
        several = len(theirs) > 1
        print(f"note: {', '.join(theirs)} {'are options' if several else 'is an option'} of kirikomi process, not of "
              f"validate: run kirikomi process ASSET -o OUT with {'them' if several else 'it'}, then kirikomi validate "
              "OUT/kirikomi.usda (the setup it wrote)")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


class _BatchProgress:
    """A one-line progress bar on a terminal (tasks, assets per second, time left); asset lines elsewhere;
    nothing with --quiet."""

    def __init__(self, quiet: bool, stream=None):
        self.quiet = quiet
        # the bar's own carriage returns go to the terminal as they are; what an asset named is escaped here
        self.stream = getattr(stream or sys.stderr, "unescaped", stream or sys.stderr)
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, event: dict) -> None:
        if self.quiet:
            return
        kind = event["kind"]
        if kind == "start":
            if event["units"]:
                print(f"kirikomi batch: {_count(event['units'], 'unit')} of {_count(event['assets'], 'asset')} to "
                      f"run ({event['cached']} done before) on {event['scheduler']}", file=self.stream, flush=True)
            if event.get("dashboard"):
                print(f"dashboard: {event['dashboard']}", file=self.stream, flush=True)
            elif event.get("note") and event["units"]:
                print(event["note"], file=self.stream, flush=True)
        elif kind == "unit" and self.tty:
            done, total, elapsed = event["done"], event["total"], event["elapsed"]
            width = 28
            filled = int(width * done / max(total, 1))
            rate = event["assets_done"] / elapsed if elapsed > 0 else 0.0
            left = elapsed / done * (total - done) if done else 0.0
            line = (f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} tasks  "
                    f"{event['assets_done']}/{event['assets_total']} assets  {rate:.2f} assets/s  "
                    f"{int(left) // 60}:{int(left) % 60:02d} left ")
            print(line, end="\n" if done == total else "", file=self.stream, flush=True)
        elif kind == "skipped":
            print(f"[batch] skipped {event['path']}: {event['reason']}".translate(_UNPRINTABLE), file=self.stream,
                  flush=True)
        elif kind == "asset":
            for warning in event.get("warnings", []):  # on a terminal too: the bar does not show them
                print(f"{chr(10) if self.tty else ''}[batch] {event['name']}: warning: {warning}".translate(
                    _UNPRINTABLE), file=self.stream, flush=True)
            if not self.tty:
                why = f"  {event['message']}" if event["message"] else ""
                print(f"[batch] {event['name']}: {event['status']}{why}".translate(_UNPRINTABLE), file=self.stream,
                      flush=True)


def _batch_settings(args):
    from .bake import BakeOptions
    from .batch import BatchSettings, ValidationSettings

    config, rules, sweep = _validation_choices(args.config, args.rules, args.validate_sweep)
    steps = tuple(s.strip() for s in args.steps.split(",") if s.strip())
    validation = ValidationSettings(sweep=sweep, size=args.validate_size, rules=rules, config=config,
                                    strict=args.strict)
    bake = BakeOptions(views=args.bake_views, sweep=tuple(_split_items(args.bake_sweep)), size=args.bake_size,
                       distance=args.bake_distance, fov_y=args.bake_fov, exr=args.bake_exr, time=_time(args))
    return BatchSettings(steps=steps, overrides=_overrides(args), process=_process_options(args),
                         validation=validation, bake=bake, chunk=args.chunk)


#: batch options that do something only with a step or a mode: (options, what they need, is it there)
_BATCH_NEEDS = (
    (("--validate-sweep", "--validate-size", "--rules", "--config", "--strict"), "without the validate step "
     "(--steps ...,validate)", lambda a, steps: "validate" in steps),
    (("--bake-views", "--bake-sweep", "--bake-size"), "without the bake step (--steps ...,bake)",
     lambda a, steps: "bake" in steps),
    (("--plan-command",), "without --plan", lambda a, steps: a.plan is not None),
    (("--scheduler", "--workers", "--retries"), "with --plan (the farm runs its units)",
     lambda a, steps: a.plan is None),
)


def _warn_unused_batch_options(args, steps) -> None:
    """Say which options given on the command line do nothing in this run (a farm engineer's --strict without
    the validate step had silently gated nothing)."""
    import warnings

    given = {w.split("=", 1)[0] for w in getattr(args.parser, "given", ()) if w.startswith("--")}
    for options, needs, present in _BATCH_NEEDS:
        unused = [o for o in options if o in given]
        if unused and not present(args, steps):
            warnings.warn(f"{', '.join(unused)} {'do' if len(unused) > 1 else 'does'} nothing {needs}",
                          KirikomiWarning, stacklevel=2)


def cmd_batch(args) -> int:
    from .batch import BatchOptions, run_batch, write_plan

    settings = _batch_settings(args)
    _warn_unused_batch_options(args, settings.steps)
    out = Path(args.output)
    if args.plan is not None:  # --plan '' is refused, not taken for no plan
        import shlex

        try:
            command = tuple(shlex.split(args.plan_command))
        except ValueError as exc:  # an unbalanced quote
            raise ParameterError(f"--plan-command {args.plan_command!r}: {exc}") from exc
        if not command:
            raise ParameterError("--plan-command '' names no command; give how the nodes run kirikomi")
        plan = write_plan(args.paths, args.output, args.plan, settings, command=command)  # -o as given
        units = [t for t in plan["tasks"] if t["kind"] != "report"]
        print(f"wrote {args.plan}: {len(units)} units for {len(plan['assets'])} assets and a report unit; run each "
              f"task's command once its depends_on have finished, e.g. {shlex.join(plan['tasks'][0]['command'])}")
        return 0
    options = BatchOptions(scheduler=args.scheduler, workers=args.workers, retries=args.retries)
    result = run_batch(args.paths, args.output, settings, options, events=_BatchProgress(args.quiet))
    for e in result.report["assets"]:
        why = f"  {e['message']}" if e["message"] else ""
        print(f"{e['status']:<9} {e['name']}{why}")
    s = result.report["summary"]
    print(f"{s['assets']} assets: {s['ok']} ok, {s['cached']} cached, {s['findings']} with findings, {s['error']} "
          f"errors ({s['units_run']} of {s['units']} units run, {result.report['seconds']:.1f} s); wrote "
          f"{out / 'batch.json'}, {out / 'batch.html'}")
    return result.exit_code


def cmd_batch_unit(args) -> int:
    from .batch import run_plan_unit

    return run_plan_unit(args.plan, args.unit)


def cmd_studio(args) -> int:
    import signal
    import threading

    from .studio.server import StudioServer
    from .studio.session import StudioOptions, StudioSession

    progress = _Progress(args.quiet)
    progress(f"loading {args.asset}, fitting the sphere, building masks", 0, 2)
    # -o as given: the session refuses '' (which Path() would turn into '.') before it loads anything
    options = StudioOptions(out_dir=args.output, overrides=_overrides(args), fit=_fit_options(args),
                            mask=_mask_options(args), extra_inputs=(args.params,))
    session = StudioSession(args.asset, options)
    try:
        server = StudioServer(session, port=args.port,
                              log=None if args.quiet else lambda line: print(line, file=sys.stderr, flush=True))
    except KirikomiError:
        session.close()  # a taken port: nothing served, nothing left behind
        raise
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.start()
        print(f"studio: {server.url}", flush=True)
        progress("serving until Ctrl+C (SIGINT) or SIGTERM", 1, 2)
        if not args.no_browser:
            import webbrowser

            webbrowser.open(server.url)
        while not stop.wait(0.25):
            pass
    finally:
        server.stop()
        session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    progress("stopped", 2, 2)
    return 0


def cmd_bench(args) -> int:
    from . import __version__, bench
    from .files import WRITTEN_BY, check_output_file

    plot = getattr(args, "plot", None)
    _one_file_each(("--json", args.json), ("--plot", plot))
    for option, path, kind in (("--json", args.json, "json"), ("--plot", plot, "png")):
        if path is not None:  # refused now, not after minutes of measuring
            check_output_file(path, what=option, kind=kind)
    progress = _Progress(args.quiet)
    if args.bench == "batch":
        from .batch.bench import bench_batch

        report = bench_batch(assets=args.assets, faces=args.faces, views=args.views, size=args.size,
                             repeat=args.repeat, noop_tasks=args.noop_tasks, progress=progress)
    elif args.bench == "studio":
        from .studio.bench import bench_studio

        report = bench_studio(faces=args.faces, sizes=tuple(args.sizes), repeat=args.repeat, progress=progress)
    elif args.bench == "bake":
        report = bench.bench_bake(sizes=tuple(args.sizes), counts=tuple(args.counts), faces=args.faces,
                                  plot=args.plot, k=args.k, progress=progress)
    elif args.bench == "startup":
        report = bench.bench_startup(repeat=args.repeat, progress=progress)
    elif args.bench == "accuracy":
        report = bench.bench_accuracy(size=args.size, repeat=args.repeat, reference_samples=args.reference_samples,
                                      faces=args.faces, plot=args.plot, progress=progress)
    else:
        report = bench.bench_render(faces=tuple(args.faces), sizes=tuple(args.sizes), repeat=args.repeat,
                                    gl=not args.no_gl, progress=progress)
    print(report.text)
    if args.json:
        from .files import write_text_atomic

        write_text_atomic(args.json, json.dumps({"tool": f"{WRITTEN_BY} {__version__}", **report.data}, indent=2)
                          + "\n")
    return 0


# ---------------------------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: the bad option and where the options are listed, not the whole usage
    block (every other bad value is reported in one line too). Sub-command parsers are of this class too.

    A misspelled option is named with the nearest one it takes ("--outptu: did you mean --output?"), also where
    argparse would only say that the option it stands for is missing (``given``: the arguments main() passed).
    """

    given: tuple[str, ...] = ()

    def _long_options(self) -> list[str]:
        return [s for action in self._actions for s in action.option_strings if s.startswith("--")]

    def unknown_options(self, args) -> list[str]:
        """The option-like words of ``args`` this parser takes no option for (abbreviations of one count as it)."""
        known, long_known = [s for action in self._actions for s in action.option_strings], self._long_options()
        out = []
        for word in args:
            name = word.split("=", 1)[0]
            if not word.startswith("-") or word == "-" or word == "--" or word[1:2].isdigit() or word[1:2] == ".":
                continue  # a value, a negative number or the end of the options
            if name.startswith("--"):
                if not any(s.startswith(name) for s in long_known):
                    out.append(name)
            elif name[:2] not in known:
                out.append(name)
        return out

    def error(self, message: str):
        import difflib

        def nearest(word: str, choices: list[str]) -> str | None:
            near = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
            return near[0] if near else None

        if message.startswith("the following arguments are required"):
            wrong = self.unknown_options(self.given)
            if wrong:  # what stands in for the missing option is a misspelling of it
                message = f"unrecognized arguments: {' '.join(wrong)}"
        if message.endswith(": expected one argument") and message.startswith("argument "):
            options = message[len("argument "):-len(": expected one argument")].split("/")
            given = list(self.given)
            at = next((k for k, w in enumerate(given) if w in options), -1)
            if 0 <= at < len(given) - 1 and given[at + 1].startswith("-"):  # a value starting with '-': -0.5,1,0,1
                message += f" (a value starting with '-' is written {options[-1]}={given[at + 1]})"
        if ": invalid choice: '" in message and "(choose from " in message:  # a misspelled command or value
            import re

            word = message.split(": invalid choice: '", 1)[1].split("'", 1)[0]
            near = nearest(word, re.findall(r"'([^']*)'", message.split("(choose from ", 1)[1]))
            if near:
                message += f"; did you mean '{near}'?"
        if message.startswith("unrecognized arguments:"):
            words = [w for w in message.split(":", 1)[1].split() if w.startswith("--")]
            hints = []
            for w in words:
                name = w.split("=", 1)[0]
                elsewhere = _commands_taking(name)
                if elsewhere:  # a real option, of other commands: say which, not a look-alike of this one's
                    hints.append(f"{name} is an option of {', '.join(elsewhere)}, not of this command")
                elif near := nearest(name, self._long_options()):
                    hints.append(f"{w}: did you mean {near}?")
            if hints:
                message += "; " + "; ".join(hints)
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _commands_taking(option: str) -> list[str]:
    """The sub-commands that take ``option``, nested ones as ``bench render`` (built in full: only an error
    message asks)."""
    def walk(parser, prefix: str):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    if option in sub._option_string_actions:
                        yield f"{prefix}{name}"
                    yield from walk(sub, f"{prefix}{name} ")

    return sorted(set(walk(build_parser(), "")))


class _NoOptions:
    """Stands for the parser of a sub-command this run does not take: it swallows the options added to it (a
    short command builds only its own ~30 of the ~260 options: ~5 ms of start-up). Only the building calls
    ``build_parser`` makes exist; anything else is an AttributeError, as it should be."""

    def _swallow(self, *args, **kwargs) -> _NoOptions:
        return self

    add_argument = add_argument_group = add_mutually_exclusive_group = set_defaults = _swallow
    add_subparsers = add_parser = _swallow


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command line. ``only``: the sub-command this run takes (the first word of its arguments); the others
    are listed with their one-line help but get no options. ``None`` builds every one (``kirikomi --help``)."""
    from . import __version__

    parser = _Parser(
        prog="kirikomi",
        description="Kirikomi (cut-in) anime hair highlights for character assets: find the head and hair, "
                    "fit the highlight sphere, make UV hair masks, attach the setup to USD and glTF, preview it, "
                    "bake it into textures and validate it across view sweeps.",
        epilog="Start with:  kirikomi process -o out   (runs everything on the built-in demo character)\n"
               "Then:        kirikomi process character.vrm -o out --views front,side --set width=0.25\n"
               "             kirikomi validate characters/ --html report.html --jobs 2\n"
               "             kirikomi bake out/kirikomi.usda -o baked --views fibonacci:64 --size 512\n"
               "             kirikomi batch characters/ -o farm_out --steps process,validate --workers 2\n"
               "Each command has --help with an example. " + EXIT_CODES + ".",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"kirikomi_assets {__version__}")
    parser.command_parsers = {}  # the sub-commands' parsers built, by name (main() tells one what it was given)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name, help_text, description, func, example, params=False, parent=sub, exit_codes=EXIT_CODES):
        if isinstance(parent, _NoOptions):
            return parent
        if only is not None and parent is sub and name != only:
            parent.add_parser(name, help=help_text)
            return _NoOptions()
        from .parameters import cli_help

        epilog = f"example:\n  {example}\n\n" + (cli_help() + "\n" if params else "") + exit_codes
        p = parent.add_parser(name, help=help_text, description=description, epilog=epilog,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
        p.set_defaults(func=func, parser=p)
        p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
        if parent is sub:
            parser.command_parsers[name] = p
        return p

    p = add("process", "the whole pipeline: fit, masks, USD layer, previews, summary",
            "Run every step on ASSET (glTF/GLB/VRM/USD/USDZ), or on the built-in demo character when no "
            "asset is given. Writes OUT/kirikomi.usda (the setup, referencing the geometry), OUT/masks/, "
            "OUT/previews/, OUT/contact_sheet.png and OUT/summary.json; for glTF/VRM sources also "
            "OUT/<name>_kirikomi.glb|.vrm carrying the KIRIKOMI_hair_highlight extension.", cmd_process,
            "kirikomi process character.vrm -o out --views front,side --set width=0.25", params=True)
    p.add_argument("asset", nargs="?", help="character asset (default: the built-in demo)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    _add_setup_options(p)
    _add_view_options(p)

    p = add("demo", "write the procedural demo character",
            "Write the built-in toon character (head, face, bumpy hair clumps with UVs, body) as .glb "
            "(glTF conventions: +Y up, faces +Z, metres) or .usda/.usdc. Deterministic for a seed.", cmd_demo,
            "kirikomi demo -o demo.glb --faces 80000 --seed 3")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="output .glb, .usda or .usdc")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--faces", type=int, default=20000, help="approximate triangle count (20000)")
    p.add_argument("--short-hair", action="store_true", help="no clumps hanging below the head")

    p = add("inspect", "list meshes, materials, UVs and detection candidates",
            "Show what kirikomi sees in an asset: units, up axis, head joint, every mesh with its material, "
            "UV state and the role detection gives it, with the reason. Where detection fails, the meshes are "
            "listed by their names alone, 'problem' says why, and the exit code is 1. " + JSON_ERRORS, cmd_inspect,
            "kirikomi inspect character.vrm --json > seen.json", exit_codes=INSPECT_EXIT_CODES)
    p.add_argument("asset")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--detector", default="names", metavar="NAME", help="head/hair detector plugin (names)")

    p = add("fit", "find head and hair and fit the highlight sphere",
            "Find the head and hair meshes and fit the highlight sphere to the head; prints what was chosen "
            "and why (names propose, geometry checks: headwear, eyebrows, strands), what lies over the hair, and "
            "whether the band shows on visible hair from the front, with an offset and limits that put it there "
            "when it does not (--auto-place uses them). The sphere is in the asset's own world coordinates and "
            "units. " + JSON_ERRORS, cmd_fit,
            "kirikomi fit character.glb --hair Hair_front --hair Hair_back --exclude Eyebrows")
    p.add_argument("asset")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_fit_options(p)

    p = add("mask", "make the UV hair masks",
            "Write one hair texture mask per hair material (white = the band may appear, black = never), "
            "unwrapping with xatlas where the hair has no usable UVs (the generated layout is written beside "
            "its mask, to paint on).", cmd_mask, "kirikomi mask character.glb -o masks_out --mask-size 2048")
    p.add_argument("asset")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    _add_fit_options(p)
    _add_mask_options(p)

    p = add("attach", "write the USD layer carrying the highlight setup",
            "Write a USD layer that references the asset's geometry (glTF sources are converted to "
            "geometry.usdc beside it) and carries the setup as KirikomiHighlightAPI / KirikomiHairAPI "
            "attributes, with the masks beside it.", cmd_attach,
            "kirikomi attach character.usdz -o setup/kirikomi.usda --set offset=0.5", params=True)
    p.add_argument("asset")
    p.add_argument("-o", "--output", required=True, metavar="LAYER", help="output .usda or .usdc")
    _add_setup_options(p)

    p = add("preview", "render previews of the composite",
            "Render the kirikomi composite from views of an asset, or of a layer written by attach/process "
            "(its stored setup, with --params/--set on top).", cmd_preview,
            "kirikomi preview out/kirikomi.usda -o shots --sweep yaw=-90:90:45 --size 1024", params=True)
    p.add_argument("asset", help="asset or kirikomi layer (.usda/.usdc)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    _add_setup_options(p)
    _add_view_options(p)

    p = add("bake", "bake the view-dependent band into UV-space textures",
            "For each view of a set and each hair mask, bake the band seen from that view into an RGBA texture in "
            "the hair's UV layout (straight alpha; PNG sRGB + linear alpha, --exr for linear half floats), write "
            "OUT/bake/index.json and OUT/kirikomi_bake.usda (the setup layer with kirikomi:bake:* attributes on "
            "the hair prims), and for glTF sources a GLB whose extension lists the textures. Views are in the "
            "head frame. An unchanged input and setup re-bakes nothing.", cmd_bake,
            "kirikomi bake out/kirikomi.usda -o baked --views fibonacci:64 --size 512", params=True)
    p.add_argument("asset", help="asset or kirikomi layer")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    p.add_argument("--views", default="thesis", help="thesis | fibonacci:N | grid (with --sweep) | comma list of "
                   "view names (thesis)")
    p.add_argument("--sweep", action="append", metavar="AXIS=A:B:S", help="for --views grid: --sweep "
                   "yaw=-180:180:45 --sweep pitch=-30:30:30")
    p.add_argument("--size", type=int, default=1024, metavar="N", help="texture size (1024)")
    p.add_argument("--distance", type=float, default=6.76, metavar="RADII", help="camera distance in sphere radii "
                   "(6.76: the previews' framing)")
    p.add_argument("--fov", type=float, default=30.0, metavar="DEG", help="vertical field of view (30)")
    p.add_argument("--exr", action="store_true", help="also write linear half-float EXR textures")
    _add_time_options(p)
    _add_setup_options(p)

    p = add("validate", "check highlight setups across a view sweep (a gate for asset pipelines)",
            "Render a sweep of views of each asset or kirikomi layer (folders: every asset in them), measure the "
            "band on the pixels and report findings per rule. Raw assets are fitted and masked first. Exit codes: "
            "0 no errors (no warnings with --strict), 1 findings, 2 something could not be checked.", cmd_validate,
            "kirikomi validate characters/ --json report.json --html report.html --jobs 2", params=True)
    p.add_argument("paths", nargs="*", metavar="PATH", help="assets, layers or folders")
    p.add_argument("--sweep", action="append", metavar="AXIS=A:B:S", help="--sweep yaw=-180:180:45 --sweep "
                   "pitch=-30:30:30 (the default); front, back, side, face up and face down are always included")
    p.add_argument("--rules", metavar="ID,...", help="only these rules (see --list-rules)")
    p.add_argument("--list-rules", action="store_true", help="list the rules with their defaults and exit")
    p.add_argument("--config", metavar="FILE", help='JSON: {"rules": {"ID": {"severity": "warning", "thresholds": '
                   '{...}}}, "sweep": ["yaw=-180:180:45", "pitch=-30:30:30"]}')
    p.add_argument("--json", metavar="FILE",
                   help="write the findings as JSON (schemas/kirikomi_validation.schema.json)")
    p.add_argument("--html", metavar="FILE", help="write a self-contained HTML report")
    p.add_argument("--strict", action="store_true", help="warnings fail too")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="validate N assets at once in processes (1)")
    p.add_argument("--size", type=int, default=192, metavar="PX", help="sweep image size (192)")
    _add_backend_option(p)
    p.add_argument("-v", "--verbose", action="store_true", help="also print info findings")
    _add_param_options(p)

    p = add("batch", "run process/validate/bake over many assets on Dask, resumable and fault-tolerant",
            "Run the steps on every asset of the PATHs (assets; folders, searched recursively for every file a loader "
            "reads; JSON or CSV manifests of assets with per-asset parameters) as small units on a Dask cluster: a "
            "local one of --workers processes, or a running scheduler. Each asset's outputs go to OUT/<name>/ as the "
            "single commands write them (process into the folder, validation.json/.html, bake into baked/); "
            "OUT/batch.json (schemas/kirikomi_batch.schema.json) and OUT/batch.html roll them up. A re-run with "
            "unchanged inputs runs nothing; a changed option re-runs only what depends on it. Exit codes: 0 all ok, "
            "1 any findings or errors, 2 the batch could not start.", cmd_batch,
            "kirikomi batch characters/ -o out --steps process,validate --workers 2 --set width=0.25", params=True)
    p.add_argument("paths", nargs="+", metavar="PATH", help="assets, folders or manifests (.json, .csv)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    g = p.add_argument_group("batch")
    g.add_argument("--steps", default="process", metavar="STEPS", help="comma list of process, validate, bake "
                   "(process)")
    g.add_argument("--scheduler", default="local", metavar="local|ADDRESS",
                   help="local: a LocalCluster on this machine; or a Dask scheduler address, tcp://host:8786 (local)")
    g.add_argument("--workers", type=int, metavar="N", help="local worker processes (the machine's cores)")
    g.add_argument("--retries", type=int, default=1, metavar="N",
                   help="times a failed unit, or one whose worker died, is run again (1)")
    g.add_argument("--chunk", type=int, default=5, metavar="N", help="views per render unit (5)")
    g.add_argument("--plan", metavar="FILE", help="write the units as JSON commands with their dependencies (for "
                   "farms without Dask: OpenCue, Deadline, Open Job Description) instead of running them")
    g.add_argument("--plan-command", default="kirikomi", metavar="CMD",
                   help="how the farm's nodes run kirikomi in the plan's commands, split as a shell would (kirikomi, "
                        "on their PATH; e.g. '/opt/kirikomi/bin/kirikomi' or 'python3 -m kirikomi_assets.cli')")
    _add_setup_options(p)
    _add_view_options(p)
    g = p.add_argument_group("validate step (as kirikomi validate)")
    g.add_argument("--validate-sweep", action="append", metavar="AXIS=A:B:S",
                   help="the sweep (yaw=-180:180:45 pitch=-30:30:30)")
    g.add_argument("--validate-size", type=int, default=192, metavar="PX", help="sweep image size (192)")
    g.add_argument("--rules", metavar="ID,...", help="only these rules")
    g.add_argument("--config", metavar="FILE", help="studio rule config (JSON)")
    g.add_argument("--strict", action="store_true", help="warnings count as findings")
    g = p.add_argument_group("bake step (as kirikomi bake, into OUT/<name>/baked/)")
    g.add_argument("--bake-views", default="thesis", metavar="SET", help="thesis | fibonacci:N | grid | names")
    g.add_argument("--bake-sweep", action="append", metavar="AXIS=A:B:S", help="for --bake-views grid")
    g.add_argument("--bake-size", type=int, default=1024, metavar="N", help="texture size (1024)")
    g.add_argument("--bake-distance", type=float, default=6.76, metavar="RADII", help="camera distance (6.76)")
    g.add_argument("--bake-fov", type=float, default=30.0, metavar="DEG", help="vertical field of view (30)")
    g.add_argument("--bake-exr", action="store_true", help="also write EXR textures")

    p = add("batch-unit", "run one unit of a batch plan (the commands kirikomi batch --plan writes)",
            "Run one unit of a plan written by kirikomi batch --plan, on any machine that sees OUT and the assets at "
            "the paths of the plan. Exit codes: 0 the unit ran and recorded its result (an asset's own error is in "
            "its record and in batch.json), 2 a dependency has not run or the plan is unreadable, other: retry it. "
            "The 'report' unit runs at any time: it writes OUT/batch.json and OUT/batch.html of what has run so far "
            "(a unit without a record yet is an error there: 'did not run') and exits 1 when any asset has findings "
            "or errors.", cmd_batch_unit, "kirikomi batch-unit plan.json hero/prepare")
    p.add_argument("plan", help="the plan (JSON) written by kirikomi batch --plan")
    p.add_argument("unit", help="a unit id from the plan's tasks, or 'report'")

    p = add("studio", "live tuning page: the band drawn by WebGL2 while you move the camera or a control",
            "Load, fit and mask ASSET as process does (.vrm, .glb, .gltf, .usd*, or a kirikomi layer), serve the "
            "tuning page on 127.0.0.1 and open it in the default browser. The first line on stdout is "
            "'studio: http://127.0.0.1:PORT/?token=TOKEN'; every request needs the token. The page takes camera=, "
            "view=, size=, set=name=value and ui=0 in its address. Save writes OUT/kirikomi.usda, OUT/masks/, "
            "OUT/params.json and the glTF/VRM copy. Serves until SIGINT or SIGTERM, then exits 0.", cmd_studio,
            "kirikomi studio character.vrm -o tuned --no-browser", params=True)
    p.add_argument("asset", help="character asset or kirikomi layer")
    p.add_argument("-o", "--output", default="tuned", metavar="OUT", help="where Save writes (tuned)")
    p.add_argument("--port", type=int, default=0, metavar="N", help="port on 127.0.0.1 (0: any free one)")
    p.add_argument("--no-browser", action="store_true", help="only print the address")
    _add_setup_options(p)

    bench_help = "measure speed and accuracy (bench render | startup | accuracy | bake | batch | studio)"
    if only in (None, "bench"):
        p = sub.add_parser("bench", help=bench_help,
                           description="Benchmarks: medians and ratios measured side by side in one run. Each has "
                                       "its own options: kirikomi bench render --help.",
                           epilog="example:\n  kirikomi bench render --sizes 512 1024 --json render.json",
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    else:
        sub.add_parser("bench", help=bench_help)
        p = _NoOptions()
    benches = p.add_subparsers(dest="bench", metavar="BENCHMARK", required=True)

    def add_bench(name, help_text, description, example, faces):
        b = add(name, help_text, description, cmd_bench, example, parent=benches)
        if isinstance(faces, list):
            b.add_argument("--faces", type=int, nargs="+", default=faces, metavar="N",
                           help=f"demo character triangle counts ({' '.join(map(str, faces))})")
        else:
            b.add_argument("--faces", type=int, default=faces, help=f"demo character triangle count ({faces})")
        b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
        return b

    b = add_bench("render", "time per view vs embree visibility",
                  "Median time of a whole view and its parts at each size, next to embree's primary visibility "
                  "alone for the same rays (one call, one thread), the rasteriser backend, the numpy passes and an "
                  "OpenGL peer on llvmpipe (when moderngl is installed: pip install -e '.[gl]'), measured side by "
                  "side in one run.",
                  "kirikomi bench render --faces 80000 320000 --sizes 512 1024", [80000])
    b.add_argument("--sizes", type=int, nargs="+", default=[512, 1024], metavar="PX", help="image sizes (512 1024)")
    b.add_argument("--repeat", type=int, default=7, help="timed repetitions per measurement (7)")
    b.add_argument("--no-gl", action="store_true", help="leave out the OpenGL peer")
    b = add("startup", "time of short commands vs importing numpy, Pillow and pxr",
            "Wall time of kirikomi process on the built-in demo and kirikomi validate on its layer (and on the demo "
            "as a GLB), each a fresh process, next to a process that only imports numpy, Pillow and pxr; "
            "interleaved, medians and ratios. Every process reads its bytecode from one private cache the warm-up "
            "runs fill (as an installed package has its .pyc files), whatever PYTHONDONTWRITEBYTECODE says.",
            cmd_bench, "kirikomi bench startup --repeat 7", parent=benches)
    b.add_argument("--repeat", type=int, default=5, help="timed repetitions of each command (5)")
    b.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    b = add_bench("accuracy", "band-edge error of each anti-aliasing setting, and its time",
                  "For each band-edge setting (hard/analytic x rays per pixel), the error of the band against a "
                  "high-sample reference on edge pixels, time per view and ratio to the cheapest.",
                  "kirikomi bench accuracy --plot accuracy.png", 20000)
    b.add_argument("--size", type=int, default=256, metavar="PX", help="image size (256)")
    b.add_argument("--repeat", type=int, default=5, help="timed repetitions per setting and view (5)")
    b.add_argument("--reference-samples", type=int, default=16, metavar="N",
                   help="reference rays per pixel per axis (16)")
    b.add_argument("--plot", metavar="PNG", help="write error vs time as a plot")
    b = add_bench("bake", "run-time look-up error of baked views vs bake cost",
                  "On held-out random views, the error of the run-time look-up (k nearest baked views blended) "
                  "against the exact composite, per view count and texture size, with bake time and bytes.",
                  "kirikomi bench bake --counts 16 64 --sizes 512 --plot bake.png", 20000)
    b.add_argument("--counts", type=int, nargs="+", default=[4, 8, 16, 32, 64], metavar="N",
                   help="numbers of baked views (4 8 16 32 64)")
    b.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024, 2048], metavar="PX",
                   help="texture sizes (256 512 1024 2048)")
    b.add_argument("--k", type=int, default=3, help="nearest baked views blended by the look-up (3)")
    b.add_argument("--plot", metavar="PNG", help="write error vs bake time as a plot")
    b = add_bench("batch", "batch throughput with 1 and 2 workers, and the scheduler's overhead per task",
                  "Assets x views per second of kirikomi batch (process step) on generated demo variants with a "
                  "LocalCluster of 1 and of 2 workers, runs interleaved, medians; and the scheduler's overhead per "
                  "task from no-op tasks and from the batch's own units.",
                  "kirikomi bench batch --assets 6 --views 10 --json batch.json", 20000)
    b.add_argument("--assets", type=int, default=6, help="demo variants (6)")
    b.add_argument("--views", type=int, default=10, help="views per asset, a yaw sweep (10)")
    b.add_argument("--size", type=int, default=256, metavar="PX", help="preview size (256)")
    b.add_argument("--repeat", type=int, default=3, help="runs per worker count (3)")
    b.add_argument("--noop-tasks", type=int, default=2000, metavar="N", help="no-op tasks for the overhead (2000)")
    b = add_bench("studio", "the studio page's ms per frame vs the reference renderer",
                  "Median milliseconds per frame of the studio page (headless Chromium, WebGL2 through SwiftShader, "
                  "draw + GPU finish) next to the reference renderer's time for the same view and size, measured "
                  "interleaved in one run, with the band IoU between the two pictures.",
                  "kirikomi bench studio --sizes 512 1024", 80000)
    b.add_argument("--sizes", type=int, nargs="+", default=[512, 1024], metavar="PX", help="canvas sizes (512 1024)")
    b.add_argument("--repeat", type=int, default=7, help="timed frames per size (7)")
    return parser


def _accepts(parser: argparse.ArgumentParser, option: str) -> bool:
    """Whether a (sub-)command takes ``option``, so that an error message may suggest it."""
    return any(option in action.option_strings for action in parser._actions)


#: control characters (but newline and tab), DEL, C1 controls and bidirectional overrides, as ``\xNN`` /
#: ``\uNNNN``: names come from assets, and a raw CR, NUL, escape sequence or right-to-left override in a mesh
#: name would rewrite the terminal line or what a log shows
_UNPRINTABLE = {c: f"\\x{c:02x}" for c in [*range(0x00, 0x09), *range(0x0b, 0x20), 0x7f, *range(0x80, 0xa0)]}
_UNPRINTABLE.update({c: f"\\u{c:04x}" for c in [*range(0x202a, 0x202f), *range(0x2066, 0x206a), 0x200e, 0x200f,
                                                   0x2028, 0x2029, *range(0xd800, 0xe000)]})  # and lone surrogates


class _Escaping:
    """A text stream that writes what it is given with :data:`_UNPRINTABLE` escaped."""

    def __init__(self, stream):
        self._stream = stream
        self.unescaped = stream  # for the writers of kirikomi's own control characters (a progress bar)

    def write(self, text: str) -> int:
        self._stream.write(text.translate(_UNPRINTABLE))
        return len(text)

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:  # a signal after the run's own handling, while it restores the streams
        print("kirikomi: terminated (SIGTERM)" if isinstance(exc, Terminated) else "kirikomi: interrupted",
              file=sys.stderr)
        return 143 if isinstance(exc, Terminated) else 130


def _main(argv: list[str] | None) -> int:
    from .limits import keep_freed_memory, one_blas_thread

    one_blas_thread()  # before anything imports numpy
    keep_freed_memory()
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(only=argv[0] if argv and not argv[0].startswith("-") else None)
    if argv and argv[0] in parser.command_parsers:
        parser.command_parsers[argv[0]].given = tuple(argv[1:])
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # named by the (sub-)command that refused them, whose --help lists what it takes
        sub = getattr(args, "parser", parser)
        command = getattr(args, "command", None)
        before = argv[:argv.index(command)] if command in argv else []
        early = [w for w in unknown if w in before]
        if early and sub is not parser and not sub.unknown_options(early):  # 'kirikomi -q process': its own option
            sub.error(f"{' '.join(early)} goes after the command: kirikomi {command} {' '.join(early)} ...")
        sub.error(f"unrecognized arguments: {' '.join(unknown)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"kirikomi {args.command}: warning: {' '.join(str(message).splitlines())}", file=sys.stderr)

    warnings.showwarning = show
    streams = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _Escaping(sys.stdout), _Escaping(sys.stderr)
    from .notices import listening

    previous = _stop_on_sigterm()
    try:
        with listening(_notice_printer(getattr(args, "quiet", False))):
            return _run(args)
    finally:
        sys.stdout, sys.stderr = streams
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


def _notice_printer(quiet: bool):
    """What prints the library's notices (:mod:`kirikomi_assets.notices`: a step that will take long) as progress
    lines, unless ``quiet``. They reach it instead of the ``kirikomi_assets`` logger, so a host program's root
    handler does not print them again (nor ignore -q)."""
    start = time.perf_counter()
    _STARTED[:] = [start]

    def show(message: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - start:6.2f}s] {message}", file=sys.stderr, flush=True)

    return show


class Terminated(KeyboardInterrupt):
    """SIGTERM (what a farm, CI or ``timeout`` sends to cancel a job), raised where Ctrl+C would be: the same
    clean stop (staging folders and the lock removed, nothing half-written), exit 143."""


def _stop_on_sigterm():
    """Make SIGTERM stop this run as Ctrl+C does (:class:`Terminated`); returns the handler it replaced, or
    None where it left SIGTERM alone (off the main thread, or a handler someone else installed)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None

    def stop(signum, frame):
        raise Terminated()

    return signal.signal(signal.SIGTERM, stop)


def _json_error(args, message: str, code: int) -> int:
    """A command whose ``--json`` prints its answer on stdout prints its error there too, as JSON (a script
    that parses stdout gets an object, not nothing); returns ``code``."""
    if getattr(args, "json", None) is True:
        print(json.dumps({"source": getattr(args, "asset", None), "error": message, "exit_code": code}, indent=2))
    return code


def _run(args) -> int:
    try:
        return int(args.func(args) or 0)
    except KirikomiError as exc:
        hint = getattr(exc, "cli_hint", None)
        text = exc.with_advice() if hint and _accepts(args.parser, hint[0]) else str(exc)
        message = " ".join(text.replace("\u2028", "\n").replace("\u2029", "\n").split("\n"))  # one line
        print(f"kirikomi {args.command}: error: {message}", file=sys.stderr)
        return _json_error(args, message, exc.exit_code)
    except BrokenPipeError:
        # the reader went away (``kirikomi fit --json | head``): stop quietly, as Unix tools do
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except KeyboardInterrupt as exc:
        if isinstance(exc, Terminated):
            print("kirikomi: terminated (SIGTERM)", file=sys.stderr)
            return 143
        print("kirikomi: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:  # the machine refused (a full disk, a folder made read-only meanwhile): no traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"kirikomi {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return _json_error(args, f"{where}{exc.strerror or exc}", 2)


if __name__ == "__main__":
    sys.exit(main())
