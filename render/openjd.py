"""``morph farm openjd SCENE -o JOBDIR``: an Open Job Description job bundle for a scene.

``JOBDIR/template.json`` (``jobtemplate-2023-09`` with the ``TASK_CHUNKING`` extension) is what
``openjd check`` validates, ``openjd run`` executes locally and AWS Deadline Cloud takes as a job
bundle. It has two steps:

* **Render**: the frames as a ``CHUNK[INT]`` task parameter over ``Frames`` (an OpenJD range
  expression; ``:`` is the step there, as in ``morph render --frames``), ``ChunkSize`` frames per task
  (``NONCONTIGUOUS``, so stepped ranges chunk too). Each task runs
  ``morph render SCENE --frames <chunk> -o OUTPUT/frames/morph.####.exr --progress openjd``: resumable,
  so a retried task skips what it finished. Cancellation is ``NOTIFY_THEN_TERMINATE``: SIGTERM, which
  ``morph render`` honours between sample passes, then SIGKILL after the notify period;
* **Preview** (depends on Render): the H.264 movie and contact sheet of the frames.

The scene file, the asset root (``MORPH_ASSETS`` for the scene's ``$MORPH_ASSETS`` paths) and the
output root are ``PATH`` parameters, so a farm's path mapping applies to them. OpenJD only allows PATH
defaults inside the bundle, so their values (absolute, from this machine) are written beside the
template: ``parameter_values.json`` (Deadline Cloud's job-bundle format) and ``job_params.json`` (for
``openjd run -p file://JOBDIR/job_params.json``). ``MorphCommand`` names the ``morph`` executable on
the workers.
"""

from __future__ import annotations

import os
from pathlib import Path

from morph.atomic import atomic_write_json, check_writable
from morph.errors import MorphInputError

NOTIFY_SECONDS = 30


def job_template(scene_name: str, frames: str, chunk: int, name: str) -> dict:
    cancel = {"mode": "NOTIFY_THEN_TERMINATE", "notifyPeriodInSeconds": NOTIFY_SECONDS}
    pattern = "{{Param.OutputRoot}}/frames/morph.####.exr"
    return {
        "specificationVersion": "jobtemplate-2023-09",
        "extensions": ["TASK_CHUNKING"],
        "name": f"morph {name}",
        "description": f"Fit, morph and render {scene_name} with morph, then make a preview movie.",
        "parameterDefinitions": [
            {"name": "SceneFile", "type": "PATH", "objectType": "FILE", "dataFlow": "IN",
             "description": "the morph scene file (TOML)"},
            {"name": "AssetRoot", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "IN",
             "description": "the asset root the scene's $MORPH_ASSETS paths refer to"},
            {"name": "OutputRoot", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "OUT",
             "description": "frames go to OutputRoot/frames, previews beside them"},
            {"name": "Frames", "type": "STRING", "default": frames, "minLength": 1,
             "description": "frames to render, an OpenJD range expression (1-100, 1-100:5, 1-3,7)"},
            {"name": "ChunkSize", "type": "INT", "default": chunk, "minValue": 1, "maxValue": 150,
             "description": "frames per task (one scene load and kernel compile per task)"},
            {"name": "MorphCommand", "type": "STRING", "default": "morph", "minLength": 1,
             "description": "the morph executable on the workers"},
        ],
        "jobEnvironments": [{"name": "MorphAssets", "variables": {"MORPH_ASSETS": "{{Param.AssetRoot}}"}}],
        "steps": [
            {"name": "Render",
             "parameterSpace": {"taskParameterDefinitions": [
                 {"name": "Frame", "type": "CHUNK[INT]", "range": "{{Param.Frames}}",
                  "chunks": {"defaultTaskCount": "{{Param.ChunkSize}}", "rangeConstraint": "NONCONTIGUOUS"}}]},
             "script": {"actions": {"onRun": {
                 "command": "{{Param.MorphCommand}}",
                 "args": ["render", "{{Param.SceneFile}}", "--frames", "{{Task.Param.Frame}}", "-o", pattern,
                          "--progress", "openjd"],
                 "cancelation": cancel}}}},
            {"name": "Preview",
             "dependencies": [{"dependsOn": "Render"}],
             "script": {"actions": {"onRun": {
                 "command": "{{Param.MorphCommand}}",
                 "args": ["preview", pattern, "-o", "{{Param.OutputRoot}}/morph.mp4",
                          "--sheet", "{{Param.OutputRoot}}/contact_sheet.png"],
                 "cancelation": cancel}}}},
        ],
    }


def write_job_bundle(scene_path, out_dir, frames: str | None = None, chunk: int = 8,
                     output_root: str | None = None) -> dict:
    from morph.frames import parse_frame_spec
    from morph.scene_file import load_scene

    scene = load_scene(scene_path)                 # validate it now, not on the farm
    tl = scene.timeline
    if not 1 <= chunk <= 150:
        raise MorphInputError(f"--chunk: {chunk} is out of range (1..150, OpenJD's limit)")
    frames = frames or f"{tl.start}-{tl.last}"
    if "x" in frames:
        raise MorphInputError(f"--frames {frames}: OpenJD range expressions step with ':' (1-100:5), not 'x'")
    listed = parse_frame_spec(frames)
    outside = [f for f in listed if not tl.start <= f <= tl.last]
    if outside:
        raise MorphInputError(f"--frames {frames}: frame {outside[0]} is outside the timeline ({tl.start}-{tl.last})")
    bundle = Path(out_dir)
    template_path = check_writable(bundle / "template.json", "job bundle")
    root = Path(output_root).resolve() if output_root else (bundle / "out").resolve()
    values = {"SceneFile": str(Path(scene_path).resolve()), "AssetRoot": str(Path(os.environ.get("MORPH_ASSETS", ".")).resolve()),
              "OutputRoot": str(root)}
    template = job_template(Path(scene_path).name, frames, chunk, Path(scene_path).stem)
    atomic_write_json(template_path, template)
    # the job's paths: Deadline Cloud reads parameter_values.json, `openjd run -p file://...` job_params.json
    atomic_write_json(bundle / "parameter_values.json",
                      {"parameterValues": [{"name": k, "value": v} for k, v in values.items()]})
    params = bundle / "job_params.json"
    atomic_write_json(params, values)
    return {"bundle": str(bundle), "template": str(template_path), "params": str(params),
            "tasks": -(-len(listed) // chunk), "output_root": str(root)}
