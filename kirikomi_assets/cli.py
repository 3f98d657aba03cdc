"""The ``kirikomi`` command line: parses options, calls the library, maps errors to exit codes.

Exit codes: 0 ok; 1 findings (validation failed); 2 bad input or usage (the message names the file,
mesh or parameter). Progress goes to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .errors import KirikomiError

EPILOG_PARAMS = """\
band parameters (--set NAME=VALUE, or a JSON file with --params; thesis symbols in brackets):
  width [e]            maximum vertical width of the band, units of A.N      (default 0.30)
  offset [h]           band position along the head-up axis A               (default 0.45)
  upper_limit [i]      highest band position as the camera pitches          (default 0.60)
  lower_limit [j]      lowest band position                                 (default 0.20)
  cut [n]              where the cut-in ends; larger = shorter band          (default 0.05)
  profile_length [r]   length kept when seen from the side, 0..1            (default 0.5)
  color                linear r,g,b in 0..1, or #rrggbb (sRGB)              (default 0.62,0.74,1)
  opacity              0..1                                                 (default 0.8)
  width_mode           paper (eq 2.9 as printed) | mirrored (back = front)  (default paper)
  cut_side             right (thesis: widest at screen right) | left        (default right)
  effects              comma list of render effects: base,highlight,mask    (default all)
"""


class _Progress:
    """One line per step on stderr; quiet with --quiet."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.start = time.perf_counter()

    def __call__(self, message: str, step: int, total: int) -> None:
        if not self.quiet:
            print(f"[{time.perf_counter() - self.start:6.2f}s] {message}", file=sys.stderr, flush=True)


def _add_param_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("highlight parameters")
    g.add_argument("--params", metavar="FILE", help="JSON file of band parameters (schema: "
                   "schemas/kirikomi_params.schema.json)")
    g.add_argument("--set", dest="sets", action="append", metavar="NAME=VALUE", default=[],
                   help="override one parameter, e.g. --set width=0.25 --set color=#ffeedd (repeatable)")


def _add_fit_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("head and hair detection")
    g.add_argument("--head", metavar="MESH", help="mesh (name or path) to fit the sphere to")
    g.add_argument("--hair", nargs="+", metavar="MESH", default=[], help="the hair meshes (names or paths)")
    g.add_argument("--exclude", nargs="+", metavar="MESH", default=[], help="meshes never to treat as hair")
    g.add_argument("--sphere", metavar="X,Y,Z,R", help="set the highlight sphere by hand (world coordinates and "
                   "units of the asset) instead of the fitted one")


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
    g.add_argument("--sweep", nargs="+", metavar="AXIS=A:B:S", help="orbit sweep in the head frame, degrees: "
                   "yaw=-90:90:45 pitch=-30:30:30")
    g.add_argument("--camera", nargs="+", action="append", metavar="KEY=VALUE", default=[],
                   help="explicit camera in the asset's world coordinates: eye=x,y,z target=x,y,z "
                        "[up=x,y,z] [fov=deg] [name=label] (repeatable)")
    g = p.add_argument_group("rendering")
    g.add_argument("--size", type=int, default=512, metavar="PX", help="image width and height (512)")
    g.add_argument("--samples", type=int, default=1, metavar="N", help="rays per pixel per axis; 2 = 4 rays (1)")
    g.add_argument("--band-edge", choices=("analytic", "hard"), default="analytic",
                   help="analytic: anti-aliased band edge from its screen derivative; hard: thesis test")
    g.add_argument("--exr", action="store_true", help="also write linear half-float EXR previews")
    _add_time_options(p)


def _add_time_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("animation (glTF animations, USD time samples)")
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
        if len(sphere) != 4:
            raise ParameterError(f"--sphere '{args.sphere}' needs four numbers X,Y,Z,R")
    return FitOptions(head=args.head, hair=tuple(args.hair), exclude=tuple(args.exclude), sphere=sphere)


def _overrides(args) -> dict:
    from .parameters import gather_overrides

    return gather_overrides(args.params, args.sets)


def _render_options(args):
    from .render.renderer import RenderOptions

    return RenderOptions(width=args.size, height=args.size, samples=args.samples, band_edge=args.band_edge)


def _time(args) -> float | None:
    if args.time is not None and args.frame is not None:
        raise KirikomiError("give --time or --frame, not both")
    if args.frame is not None:
        if args.fps <= 0:
            raise KirikomiError(f"--fps must be > 0, got {args.fps}")
        return args.frame / args.fps
    return args.time


def _view_spec(args):
    from .pipeline import ViewSpec

    names = tuple(v.strip() for v in args.views.split(",") if v.strip()) if args.views else ()
    return ViewSpec(names=names, sweep=tuple(args.sweep or ()), cameras=tuple(tuple(c) for c in args.camera))


# ---------------------------------------------------------------------------------------------------
def cmd_demo(args) -> int:
    from .demo import DemoOptions, generate_demo
    from .io.gltf import write_glb
    from .io.usd import write_usd_geometry

    out = Path(args.output)
    ext = out.suffix.lower()
    if ext not in (".glb", ".usda", ".usdc", ".usd"):
        raise KirikomiError(f"{out}: demo output must end in .glb, .usda, .usdc or .usd")
    character = generate_demo(DemoOptions(seed=args.seed, faces=args.faces, long_hair=not args.short_hair))
    if ext == ".glb":
        write_glb(character, out)
    else:
        write_usd_geometry(character, out)
    print(f"wrote {out}: {character.face_count} triangles, meshes "
          + ", ".join(f"{p.name} ({len(p.faces)})" for p in character.parts))
    return 0


def cmd_inspect(args) -> int:
    from .errors import DetectionError
    from .fit import NameDetector, detect_and_fit
    from .masks import uv_problem
    from .pipeline import load_character

    character = load_character(args.asset)
    lo, hi = character.bounds()
    problem = ""
    try:  # the same detection as fit/process, which may split hair out of shared meshes
        candidate_list = detect_and_fit(character).candidates
    except DetectionError as exc:
        candidate_list = NameDetector().classify(character)
        problem = str(exc)
    candidates = {c.part: c for c in candidate_list}
    hint = character.head_hint
    info = {
        "source": character.source, "format": character.format,
        "units": {"meters_per_unit": character.meters_per_unit, "world_up": character.world_up.tolist()},
        "bounds": {"min": lo.tolist(), "max": hi.tolist()},
        "head_joint": {"name": hint.joint_name, "reason": hint.joint_reason,
                       "position": None if hint.joint_position is None else hint.joint_position.tolist(),
                       "forward": hint.forward.tolist()},
        "joints": len(character.joints),
        "spring_groups": sorted({j.spring_group for j in character.joints if j.spring_group}),
        "meshes": [{"name": p.name, "path": p.path, "triangles": int(len(p.faces)),
                    "material": character.material_name(p), "uvs": uv_problem(p) or "usable",
                    "skinned": p.skin_joints is not None,
                    "role": candidates[p.name].role, "taken": candidates[p.name].taken,
                    "reason": candidates[p.name].reason} for p in character.parts],
        "warnings": character.warnings,
        "problem": problem,
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['source']}  [{info['format']}]  up {info['units']['world_up']}  "
          f"{info['units']['meters_per_unit']} m/unit")
    print(f"bounds {[round(float(x), 4) for x in lo]} .. {[round(float(x), 4) for x in hi]}")
    hj = info["head_joint"]
    where = [round(float(x), 4) for x in hj["position"]] if hj["position"] else ""
    why = f"({hj['reason']})" if hj["reason"] else ""
    print(f"head joint: {hj['name'] or '(none)'} {where} {why}  forward {hj['forward']}")
    if info["joints"]:
        print(f"{info['joints']} joints; spring-bone groups: {', '.join(info['spring_groups']) or '(none)'}")
    print(f"{len(character.parts)} meshes:")
    for m in info["meshes"]:
        mark = "+" if m["taken"] else "-"
        print(f"  {mark} {m['name']:<24} {m['triangles']:>7} tris  role={m['role']:<5} uvs: {m['uvs']}")
        print(f"      {m['reason']}")
    if problem:
        print(f"problem: {problem}")
    return 0


def cmd_fit(args) -> int:
    from .fit import detect_and_fit
    from .pipeline import apply_sphere_override, load_character

    character = load_character(args.asset)
    fit = detect_and_fit(character, head=args.head, hair=args.hair or None, exclude=args.exclude)
    apply_sphere_override(fit, _fit_options(args).sphere)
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
    print("why:")
    for cand in fit.candidates:
        print(f"  {'+' if cand.taken else '-'} {cand.part}: {cand.role}; {cand.reason}")
    return 0


def cmd_mask(args) -> int:
    from .files import staged_directory
    from .pipeline import build_setup, load_character, write_masks
    from .render.images import write_png

    character = load_character(args.asset)
    from .highlight import HighlightParams

    _, setup = build_setup(character, HighlightParams(), _fit_options(args), _mask_options(args))
    with staged_directory(args.output) as stage:
        files = write_masks(setup, stage)
        for hair in setup.hair:
            if hair.uv_source == "xatlas":
                from .masks import rasterize_uv_triangles

                layout = rasterize_uv_triangles(hair.uvs, character.part(hair.part).faces, args.mask_size)
                files.append(str(write_png(stage / "masks" / f"{hair.part}_xatlas_layout.png", layout)
                                 .relative_to(stage)))
    for hair in setup.hair:
        print(f"{hair.part}: {hair.mask_file}  ({hair.uv_reason}; {100 * float((hair.mask > 0).mean()):.1f}% "
              f"of texels allowed)")
    return 0


def cmd_attach(args) -> int:
    from .files import staged_directory
    from .pipeline import attach, load_setup

    out = Path(args.output)
    if out.suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise KirikomiError(f"{out}: the layer must end in .usda, .usdc or .usd")
    character, setup, _ = load_setup(args.asset, None, _overrides(args), _fit_options(args), _mask_options(args))
    with staged_directory(out.parent) as stage:
        files = attach(character, setup, stage / out.name)
    print(f"wrote {out} referencing {files.get('geometry', character.source)}; masks: {', '.join(files['masks'])}")
    return 0


def cmd_preview(args) -> int:
    from .files import staged_directory
    from .pipeline import load_setup, render_setup, render_views, write_previews

    progress = _Progress(args.quiet)
    character, setup, _ = load_setup(args.asset, None, _overrides(args), _fit_options(args), _mask_options(args),
                                     time=_time(args))
    setup = render_setup(character, setup)
    cams = _view_spec(args).resolve(setup)
    options = _render_options(args)
    results = render_views(character, setup, cams, options, progress=progress)
    with staged_directory(args.output) as stage:
        files = write_previews(results, stage, exr=args.exr, title=f"kirikomi - {Path(args.asset).name}")
    print(f"wrote {len(results)} previews and {Path(args.output) / files['contact_sheet']}")
    return 0


def cmd_process(args) -> int:
    from .pipeline import ProcessOptions, process

    progress = _Progress(args.quiet)
    overrides = _overrides(args)
    options = ProcessOptions(fit=_fit_options(args), mask=_mask_options(args), render=_render_options(args),
                             views=_view_spec(args), exr=args.exr, time=_time(args))
    summary = process(args.asset, args.output, options, overrides=overrides, progress=progress)
    out = Path(args.output)
    c = summary["sphere"]["center"]
    print(f"head {', '.join(summary['head']['parts']) or '-'}; hair {', '.join(h['part'] for h in summary['hair'])}")
    print(f"sphere centre ({c[0]:.5g}, {c[1]:.5g}, {c[2]:.5g}) radius {summary['sphere']['radius']:.5g}")
    print(f"wrote {out / summary['files']['layer']}, {out / summary['files']['contact_sheet']}, "
          f"{out / 'summary.json'}")
    return 0


def cmd_bake(args) -> int:
    from .bake import bake_to_dir, parse_view_set, write_bake_layer
    from .files import staged_directory
    from .pipeline import GLTF_FORMATS, attach, attach_gltf, is_kirikomi_layer, load_setup, render_setup

    if not 16 <= args.size <= 8192:
        raise KirikomiError(f"--size must be in 16..8192, got {args.size}")
    views = parse_view_set(args.views, distance=args.distance, fov_y=args.fov, sweep=tuple(args.sweep or ()))
    progress = _Progress(args.quiet)
    progress("loading and preparing the setup", 0, 1)
    character, setup, _ = load_setup(args.asset, None, _overrides(args), _fit_options(args), _mask_options(args),
                                     time=_time(args))
    posed = render_setup(character, setup)
    out = Path(args.output)
    layer_input = is_kirikomi_layer(args.asset)
    with staged_directory(out) as stage:
        base_layer = Path(args.asset) if layer_input else stage / "kirikomi.usda"
        if not layer_input:
            attach(character, setup, base_layer)
        index = bake_to_dir(character, posed, views, args.size, stage, exr=args.exr, progress=progress, existing=out)
        write_bake_layer(stage / "kirikomi_bake.usda", base_layer, index, setup)
        if not layer_input and character.format in GLTF_FORMATS:
            by_mask: dict[str, list[bytes]] = {}
            for t in index["textures"]:  # unchanged textures stay in OUT, new ones are in the stage
                src = stage / t["file"] if (stage / t["file"]).is_file() else out / t["file"]
                by_mask.setdefault(t["mask"], []).append(src.read_bytes())
            attach_gltf(character, setup, stage, bake={"views": index["views"], "png": by_mask})
    print(f"baked {index['baked_now']} textures ({len(index['textures']) - index['baked_now']} unchanged) for "
          f"{len(views)} views at {args.size}^2 into {out / 'bake'}; layer {out / 'kirikomi_bake.usda'}")
    return 0


def cmd_validate(args) -> int:
    from . import plugins
    from .validate import DEFAULT_SWEEP, ValidateOptions, exit_code, report_json, validate_paths, write_json_report

    if args.list_rules:
        for name in plugins.names("rules"):
            rule = plugins.load("rules", name)
            limits = ", ".join(f"{k}={v}" for k, v in rule.thresholds.items())
            print(f"{name:<26} {rule.severity:<8} {rule.description}" + (f"  [{limits}]" if limits else ""))
        return 0
    if not args.paths:
        raise KirikomiError("give one or more assets, layers or folders to validate (or --list-rules)")
    config = None
    if args.config:
        try:
            config = json.loads(Path(args.config).read_text())
        except (OSError, ValueError) as exc:
            raise KirikomiError(f"{args.config}: not a readable JSON config ({exc})") from exc
    rules = tuple(r.strip() for r in args.rules.split(",") if r.strip()) if args.rules else ()
    known = plugins.names("rules")
    for r in rules:
        if r not in known:
            raise KirikomiError(f"unknown rule '{r}'; see kirikomi validate --list-rules")
    from .parameters import gather_overrides

    overrides = gather_overrides(args.params, args.sets) or None
    sweep = tuple(args.sweep) if args.sweep else tuple((config or {}).get("sweep", DEFAULT_SWEEP))
    options = ValidateOptions(sweep=sweep, rules=rules, size=args.size, overrides=overrides, config=config,
                              keep_images=bool(args.html))
    results = validate_paths(args.paths, options, jobs=args.jobs, progress=_Progress(args.quiet))
    if not results:
        raise KirikomiError(f"no assets found in {', '.join(args.paths)}")
    report = report_json(results)
    if args.json:
        write_json_report(args.json, results)
    if args.html:
        from .report import write_html_report

        write_html_report(args.html, results, report)
    for r in results:
        errors = sum(f["severity"] == "error" for f in r["findings"])
        warnings = sum(f["severity"] == "warning" for f in r["findings"])
        why = f"  {r['error']}" if r["error"] else ""
        print(f"{r['status']:<9} {r['path']}  ({errors} errors, {warnings} warnings){why}")
        for f in r["findings"]:
            if f["severity"] != "info" or args.verbose:
                views = f" [{', '.join(f['views'])}]" if f["views"] else ""
                print(f"    {f['severity']:<7} {f['rule']}: {f['message']}{views}")
    s = report["summary"]
    if len(results) > 1:
        print(f"{s['assets']} assets: {s['passed']} passed, {s['warnings']} with warnings, {s['failed']} failed, "
              f"{s['errors']} could not be checked")
    return exit_code(results, args.strict)


def cmd_bench(args) -> int:
    from .bench import bench_accuracy, bench_bake, bench_render

    progress = _Progress(args.quiet)
    if args.what == "bake":
        report = bench_bake(sizes=tuple(args.sizes or (256, 512, 1024, 2048)), counts=tuple(args.counts),
                            faces=args.faces or 20000, plot=args.plot, k=args.k, progress=progress)
    elif args.what == "accuracy":
        report = bench_accuracy(size=(args.sizes or [256])[0], repeat=args.repeat,
                                reference_samples=args.reference_samples, faces=args.faces or 20000,
                                plot=args.plot, progress=progress)
    else:
        report = bench_render(faces=args.faces or 80000, sizes=tuple(args.sizes or (512, 1024)), repeat=args.repeat,
                              progress=progress)
    print(report.text)
    if args.json:
        Path(args.json).write_text(json.dumps(report.data, indent=2) + "\n")
    return 0


# ---------------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kirikomi",
        description="Kirikomi (cut-in) anime hair highlights for character assets: find the head and hair, "
                    "fit the highlight sphere, make UV hair masks, attach the setup to USD and glTF, preview it, "
                    "bake it into textures and validate it across view sweeps.",
        epilog="Start with:  kirikomi process -o out   (runs everything on the built-in demo character)\n"
               "Then:        kirikomi process character.vrm -o out --views front,side --set width=0.25\n"
               "             kirikomi validate characters/ --html report.html --jobs 2\n"
               "             kirikomi bake out/kirikomi.usda -o baked --views fibonacci:64 --size 512\n"
               "Each command has --help. Exit codes: 0 ok, 1 findings, 2 bad input.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version="kirikomi_assets 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def add(name, help_text, description, func):
        p = sub.add_parser(name, help=help_text, description=description, epilog=EPILOG_PARAMS,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.set_defaults(func=func)
        p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
        return p

    p = add("process", "the whole pipeline: fit, masks, USD layer, previews, summary",
            "Run every step on ASSET (glTF/GLB/VRM/USD/USDZ), or on the built-in demo character when no "
            "asset is given. Writes OUT/kirikomi.usda (the setup, referencing the geometry), OUT/masks/, "
            "OUT/previews/, OUT/contact_sheet.png and OUT/summary.json; for glTF/VRM sources also "
            "OUT/<name>_kirikomi.glb|.vrm carrying the KIRIKOMI_hair_highlight extension.", cmd_process)
    p.add_argument("asset", nargs="?", help="character asset (default: the built-in demo)")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    _add_setup_options(p)
    _add_view_options(p)

    p = add("demo", "write the procedural demo character",
            "Write the built-in toon character (head, face, bumpy hair clumps with UVs, body) as .glb "
            "(glTF conventions: +Y up, faces +Z, metres) or .usda/.usdc. Deterministic for a seed.", cmd_demo)
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="output .glb, .usda or .usdc")
    p.add_argument("--seed", type=int, default=0, help="random seed (0)")
    p.add_argument("--faces", type=int, default=20000, help="approximate triangle count (20000)")
    p.add_argument("--short-hair", action="store_true", help="no clumps hanging below the head")

    p = add("inspect", "list meshes, materials, UVs and detection candidates",
            "Show what kirikomi sees in an asset: units, up axis, head joint, every mesh with its material, "
            "UV state and the role detection gives it, with the reason.", cmd_inspect)
    p.add_argument("asset")
    p.add_argument("--json", action="store_true", help="machine-readable output")

    p = add("fit", "find head and hair and fit the highlight sphere",
            "Find the head and hair meshes and fit the highlight sphere to the head; prints what was chosen "
            "and why. The sphere is in the asset's own world coordinates and units.", cmd_fit)
    p.add_argument("asset")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    _add_fit_options(p)

    p = add("mask", "make the UV hair masks",
            "Write one hair texture mask per hair material (white = the band may appear, black = never), "
            "unwrapping with xatlas where the hair has no usable UVs.", cmd_mask)
    p.add_argument("asset")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    _add_fit_options(p)
    _add_mask_options(p)

    p = add("attach", "write the USD layer carrying the highlight setup",
            "Write a USD layer that references the asset's geometry (glTF sources are converted to "
            "geometry.usdc beside it) and carries the setup as KirikomiHighlightAPI / KirikomiHairAPI "
            "attributes, with the masks beside it.", cmd_attach)
    p.add_argument("asset")
    p.add_argument("-o", "--output", required=True, metavar="LAYER", help="output .usda or .usdc")
    _add_setup_options(p)

    p = add("preview", "render previews of the composite",
            "Render the kirikomi composite from views of an asset, or of a layer written by attach/process "
            "(its stored setup, with --params/--set on top).", cmd_preview)
    p.add_argument("asset", help="asset or kirikomi layer (.usda/.usdc)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    _add_setup_options(p)
    _add_view_options(p)

    p = add("bake", "bake the view-dependent band into UV-space textures",
            "For each view of a set and each hair mask, bake the band seen from that view into an RGBA texture in "
            "the hair's UV layout (straight alpha; PNG sRGB + linear alpha, --exr for linear half floats), write "
            "OUT/bake/index.json and OUT/kirikomi_bake.usda (the setup layer with kirikomi:bake:* attributes on "
            "the hair prims), and for glTF sources a GLB whose extension lists the textures. Views are in the "
            "head frame. An unchanged input and setup re-bakes nothing.", cmd_bake)
    p.add_argument("asset", help="asset or kirikomi layer")
    p.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    p.add_argument("--views", default="thesis", help="thesis | fibonacci:N | grid (with --sweep) | comma list of "
                   "view names (thesis)")
    p.add_argument("--sweep", nargs="+", metavar="AXIS=A:B:S", help="for --views grid: yaw=-180:180:45 "
                   "pitch=-30:30:30")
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
            "0 no errors (no warnings with --strict), 1 findings, 2 something could not be checked.", cmd_validate)
    p.add_argument("paths", nargs="*", metavar="PATH", help="assets, layers or folders")
    p.add_argument("--sweep", nargs="+", metavar="AXIS=A:B:S", help="yaw=-180:180:45 pitch=-30:30:30 (default); "
                   "front, back, side, face up and face down are always included")
    p.add_argument("--rules", metavar="ID,...", help="only these rules (see --list-rules)")
    p.add_argument("--list-rules", action="store_true", help="list the rules with their defaults and exit")
    p.add_argument("--config", metavar="FILE", help='JSON: {"rules": {ID: {"severity": ..., "thresholds": {...}}}, '
                   '"sweep": [...]}')
    p.add_argument("--json", metavar="FILE",
                   help="write the findings as JSON (schemas/kirikomi_validation.schema.json)")
    p.add_argument("--html", metavar="FILE", help="write a self-contained HTML report")
    p.add_argument("--strict", action="store_true", help="warnings fail too")
    p.add_argument("--jobs", type=int, default=1, metavar="N", help="validate N assets at once in processes (1)")
    p.add_argument("--size", type=int, default=192, metavar="PX", help="sweep image size (192)")
    p.add_argument("-v", "--verbose", action="store_true", help="also print info findings")
    _add_param_options(p)

    p = add("bench", "measure speed and accuracy",
            "bench render: median time per view and its parts at each size, next to embree's primary "
            "visibility alone for the same rays, measured side by side in one run.\n"
            "bench accuracy: for each band-edge setting (hard/analytic x rays per pixel), the error of the "
            "band against a high-sample reference on edge pixels, time per view and ratio to the cheapest; "
            "with --plot, error vs time as a PNG.\n"
            "bench bake: on held-out random views, the error of the run-time look-up (k nearest baked views "
            "blended) against the exact composite, per view count and texture size, with bake time and bytes; "
            "with --plot, error vs bake time per texture size.", cmd_bench)
    p.add_argument("what", choices=("render", "accuracy", "bake"))
    p.add_argument("--counts", type=int, nargs="+", default=[4, 8, 16, 32, 64],
                   help="bake: numbers of baked views (4 8 16 32 64)")
    p.add_argument("--k", type=int, default=3, help="bake: nearest baked views blended by the look-up (3)")
    p.add_argument("--faces", type=int, help="demo character triangle count (render 80000, accuracy 20000)")
    p.add_argument("--sizes", type=int, nargs="+", help="image sizes (render: 512 1024; accuracy: 256)")
    p.add_argument("--repeat", type=int, default=7, help="timed repetitions per measurement (7)")
    p.add_argument("--reference-samples", type=int, default=16, help="accuracy reference rays per pixel "
                   "per axis (16)")
    p.add_argument("--plot", metavar="PNG", help="accuracy: write error vs time plot here")
    p.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"kirikomi {args.command}: warning: {message}", file=sys.stderr)

    warnings.showwarning = show
    try:
        return int(args.func(args) or 0)
    except KirikomiError as exc:
        print(f"kirikomi {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("kirikomi: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
