"""The ``morph`` command: a thin layer over the package's functions.

Exit status: 0 success, 1 failure, 2 bad input (file, scene, argument), 3 no usable backend.
User errors print one line, ``morph: error: ...``, with no traceback.
"""

from __future__ import annotations

import argparse
import sys

from .errors import MorphError, MorphInputError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage + message otherwise)
        raise MorphInputError(message)


def _positive_int(flag):
    def parse(text):
        try:
            return int(text)
        except ValueError:
            raise MorphInputError(f"{flag}: expected an integer, got {text!r}") from None
    return parse


def _frame_args(p) -> None:
    p.add_argument("--frames", metavar="SPEC", help="frames: 7, 1-100, 1-100x5, 1-9:2 (step), 1-3,7,10-20, 10-1 "
                                                   "(see morph/frames.py; default: all)")
    p.add_argument("--start", type=_positive_int("--start"), help="first frame (with --end/--step, instead of --frames)")
    p.add_argument("--end", type=_positive_int("--end"), help="last frame")
    p.add_argument("--step", type=_positive_int("--step"), help="every Nth frame")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="morph", description="Morph 3D models with the oval-spherical lattice method.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    f = sub.add_parser("fit", help="fit the ellipsoid lattice to one mesh")
    f.add_argument("mesh", metavar="MESH", help="OBJ, PLY, GLB/glTF, STL or OFF file")
    f.add_argument("--rows", type=_positive_int("--rows"), help="latitude rings (default 64)")
    f.add_argument("--cols", type=_positive_int("--cols"), help="points per ring (default 128)")
    f.add_argument("--texture", metavar="IMG", help="bind a base-colour texture (for files that do not reference one)")
    f.add_argument("--settings", metavar="FILE", help="TOML file with a [fit] table")
    f.add_argument("--stage", choices=("paper", "refined"),
                   help="'paper': the paper's ray shrink alone; 'refined': followed by the refinement (default)")
    f.add_argument("-o", "--output", metavar="LATTICE", help="lattice file to write (.npz)")
    f.add_argument("--export", metavar="MESH", help="also write the lattice as a mesh (.ply, .obj, .glb)")
    f.add_argument("--report", metavar="REPORT", help="write the fit report (JSON)")
    f.add_argument("--heatmap", metavar="PNG", help="with --report: picture of the lattice coloured by distance")
    f.add_argument("-q", "--quiet", action="store_true", help="no summary on the terminal")
    a = sub.add_parser("animate", help="fit the keyframes of a scene and write per-frame meshes and a glTF")
    a.add_argument("scene", metavar="SCENE", help="scene TOML (format: morph/scene_file.py)")
    _frame_args(a)
    a.add_argument("-o", "--output", metavar="DIR", default="out/animate", help="output folder")
    a.add_argument("--usd", metavar="NAME", help="also write DIR/NAME (.usd, .usda, .usdc) with time-sampled points")
    r = sub.add_parser("render", help="render a scene's frames to multi-channel OpenEXR files")
    r.add_argument("scene", metavar="SCENE", help="scene TOML (format: morph/scene_file.py)")
    _frame_args(r)
    r.add_argument("-o", "--output", metavar="PATTERN", default="out/render/morph.####.exr",
                   help="frame file pattern: a run of # (or %%04d, $F4) is the frame number "
                        "(default out/render/morph.####.exr)")
    r.add_argument("--overwrite", action="store_true", help="render frames that are already complete for this job")
    r.add_argument("--progress", choices=("plain", "deadline", "openjd", "alfred"), default="plain",
                   help="progress lines for the farm manager (default plain)")
    r.add_argument("--log-dir", metavar="DIR", help="per-frame JSON logs (default .morph/logs beside the frames)")
    r.add_argument("--scheduler", metavar="ADDRESS", help="send frame chunks to this Dask scheduler (tcp://HOST:PORT)")
    r.add_argument("--chunk", type=_positive_int("--chunk"), default=4, help="frames per Dask task (default 4)")
    fa = sub.add_parser("farm", help="job templates for farm managers")
    fsub = fa.add_subparsers(dest="farm_command", metavar="KIND", parser_class=_Parser)
    oj = fsub.add_parser("openjd", help="an Open Job Description job bundle (Deadline Cloud, openjd run)")
    oj.add_argument("scene", metavar="SCENE", help="scene TOML")
    oj.add_argument("-o", "--output", metavar="JOBDIR", required=True, help="job bundle folder to write")
    oj.add_argument("--frames", metavar="SPEC", help="frame range in OpenJD syntax (default: the timeline)")
    oj.add_argument("--chunk", type=_positive_int("--chunk"), default=8, help="frames per task (default 8, at most 150)")
    oj.add_argument("--output-root", metavar="DIR", help="where the job writes frames and previews "
                                                          "(default: out/<scene name> beside the job bundle)")
    pv = sub.add_parser("preview", help="H.264 movie and contact sheet of rendered frames (sRGB display transform)")
    pv.add_argument("frames", metavar="PATTERN", help="rendered frames, e.g. out/render/morph.####.exr")
    pv.add_argument("-o", "--output", metavar="MOVIE", default="preview.mp4", help="movie to write (.mp4)")
    pv.add_argument("--sheet", metavar="PNG", help="also write a contact sheet")
    pv.add_argument("--fps", type=float, default=24.0, help="frames per second (default 24)")
    pv.add_argument("--display", choices=("srgb", "aces"), default="srgb",
                    help="display transform: sRGB curve, or OpenColorIO's built-in ACES 2 view (default srgb)")
    d = sub.add_parser("demo", help="fit, morph and render a scene file end to end (the README's main job)")
    d.add_argument("scene", metavar="SCENE", nargs="?", default="scenes/paper_demo.toml", help="scene TOML")
    d.add_argument("--frames", metavar="SPEC", help="frames to render: N, A-B or a comma list (default: all)")
    d.add_argument("-o", "--output", metavar="DIR", default="out/demo", help="output folder (default out/demo)")
    return p


def _render(args) -> int:
    from render.job import StopFlag

    from .frames import select_frames
    from .scene_file import load_scene

    frames = select_frames(load_scene(args.scene).timeline, args.frames, args.start, args.end, args.step)
    if args.scheduler:
        from render.dask_farm import render_on_dask
        res = render_on_dask(args.scheduler, args.scene, args.output, frames, args.chunk, args.overwrite, args.progress)
        print(f"{res['frames']} frames complete through {args.scheduler} ({res['chunks']} chunks) in "
              f"{res['seconds']:.0f} s: {res['pattern']}")
        return 0
    from render.sequence import render_sequence
    flag = StopFlag().install()
    try:
        res = render_sequence(args.scene, args.output, frames=frames, overwrite=args.overwrite,
                              progress=args.progress, log_dir=args.log_dir, stop=flag.check)
    finally:
        flag.uninstall()
    print(f"{res['frames']} frames complete ({len(res['rendered'])} rendered, {res['skipped']} already done) in "
          f"{res['seconds']:.0f} s ({res['mean_frame_s']:.2f} s per rendered frame): {res['pattern']}")
    return 0


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser().parse_args(argv)
        if args.command is None:
            build_parser().print_help()
            return 2
        if args.command == "fit":
            from .fit_file import fit_file
            out = args.output
            if out is None and args.export is None and args.report is None:
                from pathlib import Path
                out = Path(args.mesh).stem + ".lattice.npz"
            _, rep = fit_file(args.mesh, args.rows, args.cols, args.texture, args.settings, out, args.export,
                              args.report, args.heatmap, args.stage)
            for w in rep["warnings"]:
                print(f"morph: warning: {w}", file=sys.stderr)
            if not args.quiet:
                from .report import summary
                print(summary(rep))
                for what, path in (("lattice", out), ("export", args.export), ("report", args.report),
                                   ("heat map", args.heatmap)):
                    if path:
                        print(f"  wrote {what}: {path}")
            return 0
        if args.command == "demo":
            from render.sequence import run_demo
            res = run_demo(args.scene, args.output, args.frames)
            print(f"rendered {res['frames']} frames in {res['seconds']:.0f} s ({res['mean_frame_s']:.2f} s per frame)")
            print(f"  frames (OpenEXR, linear): {res['frames_dir']}/morph.####.exr")
            print(f"  movie (H.264, BT.709, sRGB display transform): {res['movie']}")
            print(f"  contact sheet: {res['contact_sheet']}")
            print(f"  animated glTF (morph targets): {res['gltf']}")
            return 0
        if args.command == "render":
            return _render(args)
        if args.command == "farm":
            if args.farm_command != "openjd":
                raise MorphInputError("farm: say which kind of job to write: morph farm openjd SCENE -o JOBDIR")
            from render.openjd import write_job_bundle
            res = write_job_bundle(args.scene, args.output, args.frames, args.chunk, args.output_root)
            print(f"wrote the OpenJD job bundle {res['bundle']} ({res['tasks']} render tasks of up to {args.chunk} "
                  f"frames, then a preview); run it with: openjd run {res['template']} -p file://{res['params']} "
                  f"--step Preview --run-dependencies")
            return 0
        if args.command == "preview":
            from render.preview import preview
            if not 0 < args.fps <= 240:
                raise MorphInputError(f"--fps: {args.fps} is out of range (0..240]")
            res = preview(args.frames, args.output, args.sheet, args.fps, args.display)
            print(f"wrote {res['movie']} ({res['frames']} frames, H.264, BT.709, {args.display} display transform)"
                  + (f" and {res['sheet']}" if res["sheet"] else ""))
            return 0
        if args.command == "animate":
            from .animate import animate
            from .scene_file import load_scene
            from .frames import select_frames
            scene = load_scene(args.scene)
            res = animate(scene, select_frames(scene.timeline, args.frames, args.start, args.end, args.step),
                          args.output, args.usd)
            print(f"wrote {res['frames']} frames: {res['frames_dir']}/morph.####.ply")
            print(f"  animated glTF (morph targets): {res['gltf']}")
            if "usd" in res:
                print(f"  USD (time-sampled points): {res['usd']}")
            return 0
        return 2
    except MorphError as exc:
        stopped = exc.exit_code > 128        # render.job.Interrupted: a signal, not an error of the input
        print(f"morph: {'' if stopped else 'error: '}{exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("morph: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
