"""Drawing of robots (trackleg_gym.render) and the model-level CLI.

What is shown here:

* ``trackleg render-robot`` writes a decodable PNG of the requested size for
  every catalog robot, with the robot's shapes where the model puts them
  (wheel/ellipse centres) and touching the drawn ground at the model's contact
  points;
* the drawing follows the paper's kinematics of the track: with ``beta`` fixed,
  lowering ``s`` moves the body right by the same amount (eq. 14, x = beta - s)
  while the tread marks at the contact stay still in the world (no slip);
* ghost, goal and track phase change the picture where they should;
* GIF and PNG writing, the plots, the demo, and clear errors on bad input.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

import trackleg_cli as cli
from trackleg_gym import render, robots
from trackleg_gym.render import DEFAULT_PALETTE as PAL

NAMES = robots.names()
W, H = 400, 240


@pytest.fixture(scope="module")
def catalog():
    return {n: robots.load(n) for n in NAMES}


def _background_mask(img: np.ndarray, tol: int = 12) -> np.ndarray:
    """Pixels that look like sky, grid, ground or the ground line."""
    bg = np.array([PAL.sky, PAL.grid, PAL.ground, PAL.ground_edge], float)
    d = np.abs(img[:, :, None, :].astype(float) - bg[None, None]).max(axis=-1)
    return (d <= tol).any(axis=-1)


def _pixel(view, width, height, p):
    x0, x1, y0 = view
    s = width / (x1 - x0)
    return int(np.floor((p[0] - x0) * s)), int(np.floor(height - (p[1] - y0) * s))


def _support_point(c, theta, a, b, n):
    """Point of an ellipse (centre c, major axis at theta) farthest along -n."""
    R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    m = R.T @ (-np.asarray(n))
    p = np.array([a * a * m[0], b * b * m[1]]) / np.hypot(a * m[0], b * m[1])
    return c + R @ p


def test_help_lists_model_commands(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("robots", "render-robot", "demo"):
        assert cmd in out


def test_robots_command_lists_catalog(capsys, catalog):
    assert cli.main(["robots"]) == 0
    out = capsys.readouterr().out
    for n, r in catalog.items():
        line = next(ln for ln in out.splitlines() if ln.startswith(n + " "))
        assert line.split()[1:3] == [str(r.nq), str(r.nu)]


@pytest.mark.parametrize("name", NAMES)
def test_render_robot_png(tmp_path, name, catalog, capsys):
    out = tmp_path / f"{name}.png"
    rc = cli.main(["render-robot", name, "--out", str(out), "--width", str(W),
                   "--height", str(H)])
    assert rc == 0 and out.exists()
    assert str(out) in capsys.readouterr().out
    img = np.asarray(Image.open(out).convert("RGB"))
    assert img.shape == (H, W, 3)
    colours = np.unique(img.reshape(-1, 3), axis=0)
    assert len(colours) >= 8
    robot_px = ~_background_mask(img)
    assert robot_px.mean() > 0.01  # the robot covers a real part of the picture

    # shapes are drawn where the model puts them, and touch the drawn ground
    robot = catalog[name]
    q, _ = robot.default_state()
    view = render.Renderer(robot, width=W, height=H).view
    poses = robot.link_poses(q)
    dyn = robot.dynamics()
    feats = robot.terrain.features
    mode = dyn.mode.as_dict()
    shapes = [(w.name, w.link, w.radius, w.radius) for w in robot.wheels] + [
        (e.name, e.link, e.a, e.b) for e in robot.ellipses]
    for cname, link, a, b in shapes:
        c, th = poses[link]
        u, v = _pixel(view, W, H, c)
        assert robot_px[v - 3:v + 4, u - 3:u + 4].mean() > 0.5, (
            f"{name}: nothing drawn at the centre of {cname}")
        if cname not in mode:
            continue
        n = feats[mode[cname]].segment.normal_vec
        p = _support_point(c, th, a, b, n)
        scale = W / (view[1] - view[0])
        inside = _pixel(view, W, H, p + 3.0 / scale * n)
        below = _pixel(view, W, H, p - 4.0 / scale * n)
        assert robot_px[inside[1], inside[0]], f"{name}: {cname} does not reach the ground"
        assert not robot_px[below[1], below[0]], f"{name}: {cname} sinks into the ground"


def test_frame_shape_and_dtype(catalog):
    r = catalog["articulated_ugv"]
    q, _ = r.default_state()
    img = render.Renderer(r, width=200, height=120).frame(q, text="t = 0.00 s")
    assert img.shape == (120, 200, 3) and img.dtype == np.uint8


def test_ghost_and_goal_change_the_image_where_they_are(catalog):
    r = catalog["tracked_ellipse"]
    q, _ = r.default_state()
    view = (-1.0, 3.0, -0.3)
    R = render.Renderer(r, width=W, height=H, view=view)
    base = R.frame(q)
    ghost = q.copy()
    ghost[0] += 1.5  # 1.5 m to the right
    g_img = R.frame(q, ghost_q=ghost)
    diff = np.abs(g_img.astype(int) - base).max(axis=-1) > 0
    assert diff.sum() > 100
    cols = np.nonzero(diff.any(axis=0))[0]
    gx = _pixel(view, W, H, (1.5, 0.0))[0]
    assert abs(cols.mean() - gx) < 0.1 * W  # the change is around the ghost
    # translucent: the ghost's centre is a mix, neither background nor the solid body
    u, v = _pixel(view, W, H, (1.5 + 0.2, q[1]))
    assert tuple(g_img[v, u]) != tuple(base[v, u])
    assert np.abs(g_img[v, u].astype(int) - PAL.body).max() > 10

    for goal, where in ((2.5, (2.5, 0.0)), ((2.0, 1.0), (2.0, 1.0))):
        img = R.frame(q, goal=goal)
        d = np.abs(img.astype(int) - base).max(axis=-1) > 0
        assert d.sum() > 30
        cols = np.nonzero(d.any(axis=0))[0]
        assert abs(np.median(cols) - _pixel(view, W, H, where)[0]) < 15


def test_track_phase_moves_only_that_track(catalog):
    r = catalog["tracked_bicycle"]
    q, _ = r.default_state()
    R = render.Renderer(r, width=W, height=H)
    base = R.frame(q)
    q2 = q.copy()
    q2[r.index("s_rear")] += 0.04  # less than a tread pitch
    moved = R.frame(q2)
    diff = np.abs(moved.astype(int) - base).max(axis=-1) > 0
    assert diff.sum() > 20
    poses = r.link_poses(q)
    xr = _pixel(R.view, W, H, poses["rear_ellipse"][0])[0]
    xf = _pixel(R.view, W, H, poses["front_ellipse"][0])[0]
    cols = np.nonzero(diff.any(axis=0))[0]
    assert np.all(np.abs(cols - xr) < np.abs(cols - xf))  # only the rear track changed
    # s enters the picture only through the treads: overriding the phase restores it
    same = R.frame(q2, track_phase=[q[r.index("s_rear")], q[r.index("s_front")]])
    assert np.array_equal(same, base)


def test_track_drive_kinematics_match_eq14(catalog):
    """beta fixed, s lowered by d: the body moves right by d (x = beta - s,
    eq. 14) and the tread marks at the contact stay put (no slip)."""
    r = catalog["tracked_ellipse"]
    q, _ = r.default_state()
    view = (-1.0, 1.0, -0.2)
    Wt, Ht = 800, 480
    scale = Wt / (view[1] - view[0])
    R = render.Renderer(r, width=Wt, height=Ht, view=view, supersample=1)
    d = 0.031
    q2 = q.copy()
    q2[r.index("s")] -= d
    a, b = R.frame(q), R.frame(q2)

    def body_cols(img):
        m = np.all(img == PAL.body, axis=-1)
        return np.nonzero(m)[1].mean()

    assert body_cols(b) - body_cols(a) == pytest.approx(d * scale, abs=1.0)

    def tread_cols(img):
        # rows just above the ground, columns near the contact (x ~ 0 .. d)
        v_ground = _pixel(view, Wt, Ht, (0.0, 0.0))[1]
        band = img[v_ground - 12:v_ground - 2]
        m = np.all(np.abs(band.astype(int) - PAL.tread) <= 2, axis=-1).any(axis=0)
        lo, hi = _pixel(view, Wt, Ht, (-0.06, 0))[0], _pixel(view, Wt, Ht, (0.09, 0))[0]
        cols = np.nonzero(m[lo:hi])[0] + lo
        return cols

    ca_, cb_ = tread_cols(a), tread_cols(b)
    assert len(ca_) > 3 and len(cb_) > 3
    # every tread column near the contact in one frame has a match in the other
    # (the marks did not move), while the body moved by d * scale = 50 px
    dist = np.abs(ca_[:, None] - cb_[None, :]).min(axis=1)
    assert np.median(dist) <= 1


def test_follow_keeps_robot_centred(catalog):
    r = catalog["wheeled_bicycle"]
    q, _ = r.default_state()
    R = render.Renderer(r, width=W, height=H, follow=True)
    q2 = q.copy()
    q2[0] += 2.0
    for qq in (q, q2):
        img = R.frame(qq)
        robot_colours = np.array([PAL.rod, PAL.base_rod, PAL.tyre], float)
        d = np.abs(img[:, :, None, :].astype(float) - robot_colours[None, None]).max(axis=-1)
        cols = np.nonzero((d[:-30] <= 8).any(axis=-1).any(axis=0))[0]  # above the scale bar
        assert abs(0.5 * (cols.min() + cols.max()) - W / 2) < 0.05 * W


def test_save_png_and_gif(tmp_path, catalog):
    r = catalog["tracked_double_pendulum"]
    q, _ = r.default_state()
    p = render.save_png(r, q, tmp_path / "a.png", width=160, height=100, goal=1.0)
    assert Image.open(p).size == (160, 100)
    T = 6
    qs = np.tile(q, (T, 1))
    qs[:, r.index("s")] = -np.linspace(0.0, 0.5, T)
    qs[:, r.index("pivot1")] = np.linspace(0.0, 0.4, T)
    g = render.save_gif(r, qs, tmp_path / "m.gif", fps=10, ghost_qs=q, goal=1.0,
                        times=np.arange(T) * 0.1, width=160, height=100)
    im = Image.open(g)
    assert im.n_frames == T and im.size == (160, 100)
    frames = []
    for k in range(T):
        im.seek(k)
        frames.append(np.asarray(im.convert("RGB")))
    assert not np.array_equal(frames[0], frames[-1])
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.png", "m.gif"]  # no temp files


def test_bad_inputs_raise(tmp_path, catalog):
    r = catalog["wheel_ramp"]
    q, _ = r.default_state()
    R = render.Renderer(r, width=120, height=80)
    with pytest.raises(ValueError, match="shape"):
        R.frame(q[:-1])
    bad = q.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        R.frame(bad)
    with pytest.raises(ValueError, match="ghost_q"):
        R.frame(q, ghost_q=np.zeros(r.nq + 1))
    with pytest.raises(ValueError, match="goal"):
        R.frame(q, goal=(1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="track_phase"):
        R.frame(q, track_phase=[0.0, 1.0])
    with pytest.raises(ValueError, match="view"):
        render.Renderer(r, view=(1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="width"):
        render.Renderer(r, width=0)
    with pytest.raises(ValueError, match="qs"):
        render.save_gif(r, q, tmp_path / "x.gif")
    with pytest.raises(ValueError, match="fps"):
        render.save_gif(r, np.tile(q, (2, 1)), tmp_path / "x.gif", fps=0)
    with pytest.raises(ValueError, match=r"\.png"):
        render.save_png(r, q, tmp_path / "x.jpg")
    with pytest.raises(ValueError, match="keyword"):
        render.save_png(r, q, tmp_path / "x.png", colour="red")
    assert not list(tmp_path.iterdir())
    assert cli.main(["render-robot", "no_such_robot", "--out", str(tmp_path / "y.png")]) == 2


def test_plot_trajectory(tmp_path, catalog):
    r = catalog["wheeled_bicycle"]
    q, _ = r.default_state()
    t = np.linspace(0.0, 1.0, 11)
    Q = np.tile(q, (11, 1))
    Q[:, 0] = t
    U = np.zeros((10, r.nu))
    F = {"rear": np.c_[0 * t, 7 + 0 * t], "front": np.c_[0 * t, 8 + 0 * t]}
    p = render.plot_trajectory(t, Q, U, F, tmp_path / "p.png", robot=r, title="test")
    assert Image.open(p).size[0] > 100
    with pytest.raises(ValueError, match="u has shape"):
        render.plot_trajectory(t, Q, np.zeros((3, r.nu)), None, tmp_path / "q.png", robot=r)
    with pytest.raises(ValueError, match="path"):
        render.plot_trajectory(t, Q)


def test_demo_writes_every_robot(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--out", str(out), "--steps", "robots", "--width", "160",
                     "--height", "100"]) == 0
    text = capsys.readouterr().out
    summary = json.loads((out / "demo_summary.json").read_text())
    written = {p["path"] for p in summary["outputs"]}
    for n in NAMES:
        p = out / f"{n}.png"
        assert str(p) in written and str(p) in text
        assert Image.open(p).size == (160, 100)
        r = robots.load(n)
        for c in r.coordinates:
            assert c in text
    assert cli.main(["demo", "--out", str(out), "--steps", "nope"]) == 2
