"""One Mitsuba scene per sequence: parameter updates only, no kernel compiled after the first frame,
originals swapped in at keyframes, identical pixels for the same seed."""

import numpy as np
import trimesh

from morph import backend
from morph.lattice import Ellipsoid, ellipsoid_points, lattice_faces
from render.mitsuba_scene import MorphRenderer, OriginalMesh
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
        colors = np.full_like(unit, 0.5)
        renderer.render(unit, unit / 0.3, colors, seed=0, original=0)
        first = dr.kernel_history()
        later = 0
        for f in range(1, 24):
            s = 1.0 + 0.3 * np.sin(f / 4.0)
            shown = 0 if f in (11, 23) else None          # keyframes show the original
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
    noisy = r.render_passes(pos, nor, col, seed=1)
    reference = r.render(pos, nor, col, seed=2, spp=512)[..., :3]
    clean = denoise(noisy["rgba"][..., :3], noisy["albedo"], noisy["normal"])
    err_noisy = float(np.mean((noisy["rgba"][..., :3] - reference) ** 2))
    err_clean = float(np.mean((clean - reference) ** 2))
    assert np.isfinite(clean).all()
    assert err_clean < 0.5 * err_noisy, (err_clean, err_noisy)
