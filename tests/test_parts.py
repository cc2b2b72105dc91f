"""Parts: quaternion slerp, part frames, the paper's Fig. 9, part scenarios, unequal part counts,
pairing, and a real multi-part scene."""

import numpy as np
import pytest
import trimesh

from morph.lattice import Ellipsoid, ellipsoid_points, lattice_faces
from morph.part_morph import PartTrack, part_time, tracks_state
from morph.parts import (PartFrame, interpolate_frame, matrix_from_quat, principal_frame, quat_from_matrix, slerp)
from morph.winding import winding_number

ROWS, COLS = 24, 48
FACES = lattice_faces(ROWS, COLS)


def rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.radians(deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def test_slerp_takes_the_shortest_arc_and_keeps_unit_length():
    q0 = quat_from_matrix(np.eye(3))
    q1 = quat_from_matrix(rot([0, 1, 0], 100.0))
    for t in np.linspace(0, 1, 11):
        q = slerp(q0, q1, t)
        assert abs(np.linalg.norm(q) - 1) < 1e-12
        angle = np.degrees(2 * np.arccos(min(abs(q[0]), 1.0)))
        assert abs(angle - 100.0 * t) < 1e-6               # constant angular speed
    # -q1 is the same rotation: slerp still goes the short way (100 degrees, not 260)
    mid = matrix_from_quat(slerp(q0, -q1, 0.5))
    assert np.allclose(mid, rot([0, 1, 0], 50.0), atol=1e-9)
    for r in (rot([1, 2, 3], 170.0), rot([0, 0, 1], 180.0), rot([1, 0, 0], -30.0)):
        assert np.allclose(matrix_from_quat(quat_from_matrix(r)), r, atol=1e-9)


def test_principal_frame_is_deterministic_and_follows_the_shape():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(4000, 3)) * [3.0, 1.0, 0.3]
    pts[:, 0] += 0.5 * pts[:, 0] ** 2 / 3.0               # skewed along its long axis
    a = principal_frame(pts)
    assert np.allclose(a.rotation.T @ a.rotation, np.eye(3), atol=1e-9) and np.linalg.det(a.rotation) > 0
    r = rot([0.3, 1, 0.2], 70.0)
    b = principal_frame(pts @ r.T + [1, 2, 3])
    assert np.allclose(b.rotation, r @ a.rotation, atol=1e-6)      # the frame turns with the shape
    assert np.allclose(b.origin, r @ a.origin + [1, 2, 3]) and np.isclose(a.scale, b.scale)
    assert np.allclose(principal_frame(pts[::-1]).rotation, a.rotation)   # point order does not matter


def _track(name, shapes, kind="principal", present=None, start=0.0, end=1.0, parent=None, frames=None):
    """A track from world-space lattice positions per keyframe."""
    from morph.parts import frame_of

    local, colors, normals, fr = [], [], [], []
    for k, p in enumerate(shapes):
        f = frames[k] if frames is not None else frame_of(p, kind)
        fr.append(f)
        local.append(f.to_local(p) if f.scale > 0 else np.zeros_like(p))
        colors.append(np.full((len(p), 3), 0.5))
        normals.append(np.tile([0.0, 0.0, 1.0], (len(p), 1)))
    return PartTrack(name, FACES, tuple(local), tuple(colors), tuple(normals), tuple(fr),
                     tuple(present or [True] * len(shapes)), start, end, parent)


def _crescent(turn_deg):
    """A thick C-shaped body (an arc of 240 degrees of a tube around the origin, opening toward -x),
    as a lattice, turned by ``turn_deg`` about +Y; its centroid lies in the empty middle of the C."""
    p = ellipsoid_points(Ellipsoid(np.zeros(3), np.array([1.0, 0.12, 0.12])), ROWS, COLS)
    ang = np.radians(120.0) * p[:, 0]                     # x in [-1, 1] -> angle along the arc
    r = 1.0 + p[:, 2]
    bent = np.stack([r * np.cos(ang), p[:, 1], r * np.sin(ang)], axis=1)
    return bent @ rot([0, 1, 0], turn_deg).T


def _eye(turn_deg):
    """A small ball inside the C, at the middle of its arc (angle 0, radius 1)."""
    p = ellipsoid_points(Ellipsoid(np.array([1.0, 0.0, 0.0]), np.full(3, 0.05)), ROWS, COLS)
    return p @ rot([0, 1, 0], turn_deg).T


def test_fig9_a_part_inside_its_parent_stays_inside_with_frame_interpolation():
    """Paper Fig. 9: the C (the "face") turns 150 degrees between keyframes; the ball (the "eye") sits
    inside it. With the eye's frame interpolated relative to the face's, it stays inside at every
    in-between; interpolating the eye on its own (its centre goes along the chord) it leaves the face."""
    head = _track("face", [_crescent(0.0), _crescent(150.0)])
    eye_alone = _track("eye", [_eye(0.0), _eye(150.0)], kind="bbox")
    eye_child = _track("eye", [_eye(0.0), _eye(150.0)], kind="bbox", parent=0)
    for t in (0.0, 1.0):
        pos, _, _ = tracks_state([head, eye_child], 0, t)
        n = len(head.local[0])
        want = _crescent(150.0 * t)
        assert np.allclose(pos[:n], want, atol=1e-9)       # the keyframes are reproduced
        assert np.allclose(pos[n:], _eye(150.0 * t), atol=1e-9)
    inside_child, inside_alone = [], []
    for t in np.linspace(0, 1, 21):
        for eye, out in ((eye_child, inside_child), (eye_alone, inside_alone)):
            pos, _, _ = tracks_state([head, eye], 0, float(t))
            n = len(head.local[0])
            centre = pos[n:].mean(axis=0)
            out.append(abs(winding_number(centre, pos[:n], FACES)) > 0.5)
    assert all(inside_child)
    assert not all(inside_alone) and sum(inside_alone) < 15


def test_part_scenario_delays_one_part_while_another_morphs():
    a = ellipsoid_points(Ellipsoid(np.zeros(3), np.array([0.5, 0.5, 0.5])), ROWS, COLS)
    b = ellipsoid_points(Ellipsoid(np.zeros(3), np.array([1.0, 0.3, 0.5])), ROWS, COLS)
    first = _track("beak", [a, b], kind="bbox", start=0.0, end=0.5)
    last = _track("eyes", [a + 3, b + 3], kind="bbox", start=0.5, end=1.0)
    n = len(a)
    for u in (0.0, 0.25, 0.5, 0.75, 1.0):
        pos, _, _ = tracks_state([first, last], 0, u)
        beak = np.linalg.norm(pos[:n] - b, axis=1).max()
        eyes = np.linalg.norm(pos[n:] - (a + 3), axis=1).max()
        if u <= 0.5:
            assert eyes < 1e-9                         # the eyes wait
        if u >= 0.5:
            assert beak < 1e-9                         # the beak is done
    pos, _, _ = tracks_state([first, last], 0, 0.25)
    assert np.linalg.norm(pos[:n] - a, axis=1).max() > 0.1     # the beak is on its way
    assert part_time(first, 0.25) == 0.5 and part_time(last, 0.75) == 0.5


def test_an_unpaired_part_grows_from_a_point():
    body = ellipsoid_points(Ellipsoid(np.zeros(3), np.full(3, 0.5)), ROWS, COLS)
    horn = ellipsoid_points(Ellipsoid(np.array([0.0, 0.8, 0.0]), np.array([0.05, 0.3, 0.05])), ROWS, COLS)
    point = PartFrame(np.array([0.0, 0.8, 0.0]), np.eye(3), 0.0)      # absent in keyframe 0
    grown = _track("horn", [horn, horn], kind="bbox", present=[False, True],
                   frames=[point, principal_frame(horn)])
    grown = PartTrack(grown.name, grown.faces, (grown.local[1], grown.local[1]), grown.colors, grown.normals,
                      grown.frames, grown.present)
    tracks = [_track("body", [body, body], kind="bbox"), grown]
    n = len(body)
    sizes = []
    for u in np.linspace(0, 1, 6):
        pos, _, _ = tracks_state(tracks, 0, float(u))
        h = pos[n:]
        sizes.append(np.ptp(h, axis=0).max())
        if u == 0:
            assert np.allclose(h, [0.0, 0.8, 0.0])          # a point
    assert sizes == sorted(sizes) and np.isclose(sizes[-1], np.ptp(horn, axis=0).max())
    pos, _, _ = tracks_state(tracks, 0, 1.0)
    assert np.allclose(pos[n:], horn, atol=1e-9)


def test_interpolated_frames_keep_unit_quaternions_and_geometric_scale():
    a = PartFrame(np.zeros(3), np.eye(3), 1.0)
    b = PartFrame(np.array([2.0, 0, 0]), rot([0, 0, 1], 90.0), 4.0)
    m = interpolate_frame(a, b, 0.5)
    assert np.allclose(m.origin, [1, 0, 0]) and np.isclose(m.scale, 2.0)
    assert np.allclose(m.rotation, rot([0, 0, 1], 45.0), atol=1e-9)


MULTI = """
[fit]
rows = 16
cols = 32
[timeline]
frames_per_segment = 4
{parts}
[[keyframe]]
mesh = "$MORPH_ASSETS/quaternius/Male_Casual/Male_Casual.obj"
parts = "materials"
{rename}
[[keyframe]]
mesh = "$MORPH_ASSETS/quaternius/Triceratops/Triceratops.obj"
parts = "materials"
"""


def test_multi_part_scene_pairs_fits_and_grows(tmp_path, assets):
    from morph.animate import fit_scene, frame_state
    import os

    os.environ.setdefault("MORPH_ASSETS", str(assets))
    from morph.scene_file import load_scene

    scene = tmp_path / "s.toml"
    scene.write_text(MULTI.format(parts='[parts]\npairing = "auto"\n[[part]]\nname = "Eyes"\nparent = "Skin"\nstart = 0.5',
                                  rename=""))
    fs = fit_scene(load_scene(scene))
    names = [t.name for t in fs.tracks]
    assert names == ["Hair", "Socks", "Eyes", "Pants", "Skin", "Shirt"]     # the man's six parts
    present = {t.name: t.present for t in fs.tracks}
    assert sum(p[1] for p in present.values()) == 3                        # the triceratops' three, paired
    assert all(p[0] for p in present.values())
    n_each = 16 * 32 + 2
    assert fs.faces.shape == (6 * 2 * 16 * 32, 3) and len(fs.keys[0].local) == 6 * n_each
    # t = 0 and t = 1 reproduce the keyframes' lattices, part by part, in normalised coordinates
    last = fs.scene.timeline.last
    for frame, k in ((1, 0), (last, 1)):
        pos, _, _, _ = frame_state(fs, frame)
        assert np.allclose(pos, fs.keys[k].local, atol=1e-9)
    # an unpaired part of the man has shrunk into a point on the triceratops
    pos, _, _, _ = frame_state(fs, last)
    gone = [i for i, t in enumerate(fs.tracks) if not t.present[1]]
    assert len(gone) == 3
    for i in gone:
        assert np.ptp(pos[i * n_each:(i + 1) * n_each], axis=0).max() < 1e-12


@pytest.mark.parametrize("parts,rename,message", [
    ('[[part]]\nname = "Tail"', "", "part[0].name: no keyframe has a part 'Tail'"),
    ('[[part]]\nname = "Eyes"\nparent = "Nose"', "", "part[0].parent: no keyframe has a part 'Nose'"),
    ("", "[keyframe.rename]\nBeard = \"Hair\"", "keyframe[0].rename.Beard: Male_Casual.obj has no part 'Beard'"),
    ('[[part]]\nname = "Eyes"\nparent = "Skin"\n[[part]]\nname = "Skin"\nparent = "Eyes"', "", "parents form a cycle"),
    ('[[part]]\nname = "Eyes"\nstart = 0.8\nend = 0.2', "", "part[0].end: 0.2 comes before start 0.8"),
])
def test_bad_part_settings(tmp_path, assets, morph_cli, parts, rename, message):
    scene = tmp_path / "s.toml"
    scene.write_text(MULTI.format(parts=parts, rename=rename))
    r = morph_cli("animate", scene, "-o", tmp_path / "out", env={"MORPH_ASSETS": str(assets)})
    assert r.returncode == 2, r.stderr
    assert message in r.stderr.strip().splitlines()[-1], r.stderr
    assert not list((tmp_path / "out").glob("frames/*.ply"))


def test_level_of_detail_is_the_same_fit_on_a_coarser_lattice(tmp_path, assets):
    import os

    from morph.animate import fit_scene
    from morph.lattice import lod_indices
    from morph.scene_file import load_scene

    os.environ.setdefault("MORPH_ASSETS", str(assets))
    text = ('[fit]\nrows = 32\ncols = 64\n[timeline]\nframes_per_segment = 4\n[render]\nlod = {lod}\n'
            f'[[keyframe]]\nmesh = "{assets}/keenan_crane/spot/spot_control_mesh.obj"\n'
            f'[[keyframe]]\nmesh = "{assets}/odedstein_meshes/penguin/penguin_control_mesh.obj"\n')
    full, coarse = tmp_path / "full.toml", tmp_path / "coarse.toml"
    full.write_text(text.format(lod=1))
    coarse.write_text(text.format(lod=2))
    a, b = fit_scene(load_scene(full)), fit_scene(load_scene(coarse))
    idx, rows, cols = lod_indices(32, 64, 2)
    assert (rows, cols) == (17, 32) and len(b.faces) == 2 * rows * cols
    assert len(b.keys[0].local) == rows * cols + 2
    for k in range(2):                                     # the same points, fewer of them
        assert np.allclose(b.keys[k].local, a.keys[k].local[idx], atol=1e-12)
    tri = b.keys[0].local[b.faces]
    assert (np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 0).mean() > 0.99


def test_dissolve_weights_and_blend():
    from morph.timeline import Timeline
    from render.shots import blend_passes, dissolve_weight

    tl = Timeline(3, 8, 2)                 # holds 1-2, 10-11, 19-20
    got = {f: dissolve_weight(tl, f, 2) for f in range(1, tl.last + 1)}
    assert got[1] == (0, 1.0) and got[2] == (0, 1.0)
    assert got[3][0] == 0 and np.isclose(got[3][1], 2 / 3) and np.isclose(got[4][1], 1 / 3)
    assert got[5] == (None, 0.0) and got[7] == (None, 0.0)
    assert got[8][0] == 1 and np.isclose(got[8][1], 1 / 3) and np.isclose(got[9][1], 2 / 3)
    assert got[10] == (1, 1.0) and np.isclose(got[12][1], 2 / 3) and np.isclose(got[13][1], 1 / 3)
    assert dissolve_weight(tl, 4, 0) == (None, 0.0)
    a = {k: np.zeros((2, 2, 4 if k == "rgba" else 3)) for k in ("rgba", "albedo", "normal", "position")}
    b = {k: np.ones_like(v) for k, v in a.items()}
    a.update(id=np.zeros((2, 2)), Z=np.full((2, 2), 5.0))
    b.update(id=np.ones((2, 2)), Z=np.full((2, 2), 2.0))
    m = blend_passes(a, b, 0.25)
    assert np.allclose(m["rgba"], 0.25) and (m["id"] == 0).all() and (m["Z"] == 5.0).all()
    assert (blend_passes(a, b, 0.75)["id"] == 1).all()


def test_node_frames_from_the_file_turn_a_part_rigidly(tmp_path):
    """A glTF whose "arm" node turns 90 degrees between two files: with ``frame = "node"`` the arm's
    shape stays the same in its node frame and the frame is slerped, so half-way the arm is the same
    length, turned 45 degrees."""
    from morph.animate import fit_scene
    from morph.parts import node_frame
    from morph.scene_file import load_scene

    def glb(path, degrees):
        scene = trimesh.Scene()
        scene.add_geometry(trimesh.creation.icosphere(3, radius=0.3), node_name="body", geom_name="body_mesh")
        arm = trimesh.creation.capsule(height=0.8, radius=0.08)        # along its local z
        arm.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))   # now along x
        t = trimesh.transformations.rotation_matrix(np.radians(degrees), [0, 1, 0])
        t[:3, 3] = [0.0, 0.45, 0.0]
        scene.add_geometry(arm, node_name="arm", geom_name="arm_mesh", transform=t)
        scene.export(str(path))

    glb(tmp_path / "a.glb", 0.0)
    glb(tmp_path / "b.glb", 90.0)
    base = ('[fit]\nrows = 16\ncols = 32\n[timeline]\nframes_per_segment = 4\n'
            '[[part]]\nname = "arm"\nframe = "{frame}"\n'
            '[[keyframe]]\nmesh = "a.glb"\nparts = "objects"\n[[keyframe]]\nmesh = "b.glb"\nparts = "objects"\n')
    lengths = {}
    for frame in ("node", "bbox"):
        (tmp_path / f"{frame}.toml").write_text(base.format(frame=frame))
        fs = fit_scene(load_scene(tmp_path / f"{frame}.toml"))
        arm = [t.name for t in fs.tracks].index("arm")
        tr = fs.tracks[arm]
        if frame == "node":
            assert np.allclose(tr.frames[1].rotation, trimesh.transformations.rotation_matrix(
                np.pi / 2, [0, 1, 0])[:3, :3], atol=1e-9)
        n = len(tr.local[0])
        ends, mid = [], None
        for u in (0.0, 0.5, 1.0):
            pos, _, _ = tracks_state(fs.tracks, 0, u)
            a = pos[arm * n:(arm + 1) * n]
            horizontal = a[:, [0, 2]] - a[:, [0, 2]].mean(axis=0)
            w, v = np.linalg.eigh(horizontal.T @ horizontal)
            axis = v[:, -1]
            length = np.ptp(horizontal @ axis)
            if u == 0.5:
                mid = (length, abs(np.degrees(np.arctan2(axis[1], axis[0]))) % 180)
            else:
                ends.append(length)
        lengths[frame] = (np.mean(ends), mid)
    full, (mid_len, angle) = lengths["node"]
    assert abs(mid_len - full) < 0.03 * full and abs(min(angle, 180 - angle) - 45.0) < 3.0
    assert lengths["bbox"][1][0] < 0.9 * lengths["bbox"][0]      # without the node frame it shrinks
    with pytest.raises(Exception, match="needs a part that is a node"):
        (tmp_path / "bad.toml").write_text(base.format(frame="node").replace('"objects"', '"components"'))
        (tmp_path / "bad.toml").write_text((tmp_path / "bad.toml").read_text().replace('name = "arm"', 'name = "component0"'))
        fit_scene(load_scene(tmp_path / "bad.toml"))
    f = node_frame(np.diag([2.0, 2.0, 2.0, 1.0]), np.zeros(3), 4.0)
    assert np.isclose(f.scale, 0.5) and np.allclose(f.rotation, np.eye(3))


def test_blended_normals_follow_the_in_between_lattice_and_keep_the_keyframes():
    """Keyframe normals that point one way (+z) on a ball: interpolated, they stand against the in-between
    lattice on its lower half; ``blend`` turns them into the lattice's own vertex normals by sin^2(pi t):
    mid-morph no triangle faces against its shading normals, the normals stay unit length, and at the
    keyframes they are the keyframes' exactly."""
    from morph.lattice import vertex_normals
    from morph.part_morph import TrackPlayer

    ball = ellipsoid_points(Ellipsoid(np.zeros(3), np.ones(3)), ROWS, COLS)
    player = TrackPlayer([_track("ball", [ball, 1.5 * ball], kind="bbox")])

    def against(pos, nor):
        t = pos[FACES]
        g = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        return int((np.einsum("ij,ij->i", g, nor[FACES].mean(axis=1)) < 0).sum())

    pos, _, nor = player.state(0, 0.5)
    assert against(pos, nor) > 0.3 * len(FACES)                 # the +z normals on the lower half
    blended = player.blend_geometric_normals().copy()
    assert against(pos, blended) == 0
    assert np.allclose(blended, vertex_normals(pos, FACES), atol=1e-6)    # sin^2(pi / 2) = 1
    pos, _, nor = player.state(0, 0.25)
    interp = nor.astype(np.float64)
    x = 0.5 * interp + 0.5 * vertex_normals(pos, FACES)
    assert np.allclose(player.blend_geometric_normals(), x / np.linalg.norm(x, axis=1, keepdims=True), atol=1e-6)
    for u in (0.0, 1.0):
        _, _, nor = player.state(0, u)
        keep = nor.copy()
        assert np.array_equal(player.blend_geometric_normals(), keep)
    assert np.allclose(np.linalg.norm(blended, axis=1), 1.0, atol=1e-6)
