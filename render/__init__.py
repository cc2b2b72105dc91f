"""Rendering fitted and morphing lattices with Mitsuba 3. ``render.mitsuba_scene`` is the one module
of this package that talks to Mitsuba (through :func:`morph.backend.load`, which sets up LLVM first).

Modules: ``scene_dict`` (the scene as a pure dict: camera, lights, ground, materials), ``mitsuba_scene``
(one loaded scene, per-frame parameter updates, sample passes), ``shots`` (what each frame and
sub-frame shows; camera checks), ``passes`` (EXR channels and header), ``denoise``, ``preview`` (display
transforms, movie), ``sequence`` (a sequence as a resumable job), ``job`` (farm conventions: fingerprint,
resume, progress, signals, logs), ``openjd`` (job bundles), ``dask_farm`` (chunks on a Dask cluster).
"""
