"""One Mitsuba scene per sequence: parameter updates only, no kernel compiled after the first frame,
originals swapped in at keyframes, identical pixels for the same seed."""

import numpy as np
import trimesh

from morph import backend
from morph.lattice import Ellipsoid, ellipsoid_points, lattice_faces
from morph.render_settings import CameraSpec, camera_at
from render.mitsuba_scene import MorphRenderer, OriginalMesh, ShownState
from render.scene_dict import look_at_camera


def _setup():
    rows, cols = 12, 24
    faces = lattice_faces(rows, cols)
    unit = ellipsoid_points(Ellipsoid(np.zeros(3), np.full(3, 0.3)), rows, cols)
    box = trimesh.creation.box([0.4, 0.4, 0.4])
    original = OriginalMesh(np.asarray(box.vertices), np.asarray(box.faces), np.asarray(box.vertex_normals),
                            colors=np.tile([0.8, 0.2, 0.1], (len(box.vertices), 1)))
    cam = look_at_camera((0, 0.2, 1.5), (0, 0, 0), width=48, height=36, spp=4)
    return MorphRenderer(faces, len(unit), cam, -0.35, [original]), unit


def _compiled(history):
    return sum(1 for k in history if "cache_hit" in k and not k["cache_hit"] and not k.get("cache_disk"))


def test_no_kernel_compiled_after_the_first_frame():
    mi, dr = backend.load()
    renderer, unit = _setup()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        orbit = CameraSpec(eye=(0, 0.2, 1.5), target=(0, 0, 0), orbit=90.0)
        colors = np.full_like(unit, 0.5)
        renderer.set_camera(camera_at(orbit, 0, 24))      # as the sequence does: the camera is set every frame
        renderer.render(unit, unit / 0.3, colors, seed=0, original=0)
        first = dr.kernel_history()
        later = 0
        for f in range(1, 24):
            s = 1.0 + 0.3 * np.sin(f / 4.0)
            shown = 0 if f in (11, 23) else None          # keyframes show the original
            renderer.set_camera(camera_at(orbit, f, 24))   # the camera moves too (a turntable)
            renderer.render(unit * [s, 1.0, 1.0 / s], unit / 0.3, colors * (f / 24), seed=f, original=shown)
            later += _compiled(dr.kernel_history())
        assert len(first) > 0
        assert later == 0
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)


def test_original_swap_and_determinism():
    renderer, unit = _setup()
    colors = np.full_like(unit, 0.5)
    lattice = renderer.render(unit, unit / 0.3, colors, seed=3)
    original = renderer.render(unit, unit / 0.3, colors, seed=3, original=0)
    again = renderer.render(unit, unit / 0.3, colors, seed=3)
    assert np.isfinite(lattice).all() and lattice[..., :3].std() > 0.01
    assert np.array_equal(lattice, again)           # box filter: same seed, same frame, same pixels
    # the red box is visible instead of the grey ellipsoid
    red = (original[..., 0] > 1.5 * original[..., 1]).mean()
    assert red > 0.02 and (lattice[..., 0] > 1.5 * lattice[..., 1]).mean() < 0.001


def test_denoised_frame_is_closer_to_a_high_sample_reference(assets):
    from morph.animate import fit_scene, frame_state
    from morph.scene_file import load_scene
    from render.denoise import denoise
    from render.sequence import original_in_render_frame
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        scene_file = Path(tmp) / "s.toml"
        scene_file.write_text(f'[fit]\nrows = 32\ncols = 64\n[[keyframe]]\nmesh = "{assets}/khronos_duck/Duck.glb"\n'
                              f'[[keyframe]]\nmesh = "{assets}/keenan_crane/spot/spot_control_mesh.obj"\n')
        fs = fit_scene(load_scene(scene_file))
    cam = look_at_camera((0, 0.25, 1.5), (0, -0.02, 0), width=96, height=72, spp=4)
    r = MorphRenderer(fs.faces, len(fs.keys[0].local), cam, min(float(k.local[:, 1].min()) for k in fs.keys),
                      [original_in_render_frame(m, k) for m, k in zip(fs.meshes, fs.keys)])
    pos, col, nor, _ = frame_state(fs, 5)
    noisy = r.render_passes([ShownState(pos, nor, col)], seed=1, spp=4)
    reference = r.render(pos, nor, col, seed=2, spp=512)[..., :3]
    clean = denoise(noisy["rgba"][..., :3], noisy["albedo"], noisy["normal"])
    err_noisy = float(np.mean((noisy["rgba"][..., :3] - reference) ** 2))
    err_clean = float(np.mean((clean - reference) ** 2))
    assert np.isfinite(clean).all()
    assert err_clean < 0.5 * err_noisy, (err_clean, err_noisy)


def test_motion_blur_smears_a_moving_model():
    """Sub-frames along a sideways move: more pixels partly covered by the (red) model than in a still
    frame, the same mean coverage, and the samples split over the sub-frames with distinct seeds."""
    renderer, unit = _setup()
    colors = np.tile([0.9, 0.1, 0.1], (len(unit), 1))
    nor = unit / 0.3
    still = renderer.render_frame([ShownState(unit, nor, colors)], seed=5, spp=8)
    moving = [ShownState(unit + [dx, 0.0, 0.0], nor, colors) for dx in np.linspace(-0.08, 0.08, 8)]
    blurred = renderer.render_frame(moving, seed=5, spp=8)
    def cover(img):     # share of the red model in each pixel, from the (pixel-filtered) albedo AOV
        return np.clip((img[..., 4] - img[..., 5]) / 0.8, 0, 1)

    def partial(img):
        return ((cover(img) > 0.1) & (cover(img) < 0.9)).mean()
    assert np.isfinite(blurred).all()
    assert partial(blurred) > 2 * partial(still), (partial(blurred), partial(still))
    assert abs(cover(blurred).mean() - cover(still).mean()) < 0.1 * cover(still).mean()
    # deterministic: the same sub-frames and seed give the same pixels
    assert np.array_equal(blurred, renderer.render_frame(moving, seed=5, spp=8))


def test_sunsky_is_y_up_and_the_sun_is_where_the_scene_file_puts_it():
    from morph.render_settings import LightSpec
    from render.mitsuba_scene import _transforms
    from render.scene_dict import light_dicts

    mi, _ = backend.load()
    light = LightSpec(type="sunsky", sun_elevation=50.0, sun_azimuth=-30.0)

    def look(direction, fov):
        up = (1, 0, 0) if abs(direction[1]) > 0.9 else (0, 1, 0)
        d = {"type": "scene", "integrator": {"type": "path"}, **_transforms(mi, light_dicts((light,))),
             "sensor": _transforms(mi, look_at_camera((0, 0, 0), direction, up, fov, 8, 8, 16))}
        return np.array(mi.render(mi.load_dict(d)))[..., :3]

    sun = light.sun_direction()
    assert np.isclose(np.degrees(np.arcsin(sun[1])), 50.0)
    assert look(tuple(sun), 1.0).max() > 1000.0              # the sun's disc
    for horizontal in ((0, 0.1, -1), (1, 0.1, 0), (0, 0.1, 1), (-1, 0.1, 0)):
        assert look(horizontal, 20.0).mean() > 0.01, horizontal   # sky all around above the horizon
    assert look((0, 1, 0), 20.0).mean() > look((0, -1, 0), 20.0).mean()
