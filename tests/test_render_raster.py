"""The software renderer: orientation, depth, meshes, lines, transparency, robustness."""
import numpy as np
import pytest

from isoflow import Stage
from isoflow.errors import RenderError
from isoflow.render import Camera, DrawList, RenderSettings, Renderer

W, H = 160, 120
BG = (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def renderer():
    return Renderer(W, H)


def settings(**kw):
    kw.setdefault("shader", "constant")
    return RenderSettings(width=W, height=H, background=BG, ambient=1.0, specular=0.0, **kw)


def swarm(points, colors, size=0.05, name="p"):
    st = Stage()
    s = st.swarm(name, max(1, len(points)), space=None)
    s.add_points(np.asarray(points, np.float64), color=np.asarray(colors, np.float64), size=size)
    return s


def front_camera(**kw):
    return Camera(position=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), **kw)


def lit_pixels(img):
    return np.argwhere(img.sum(axis=2) > 0)


def quad(z, half=1.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], np.float32)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def test_image_shapes(renderer):
    renderer.render(DrawList(background=(1.0, 0.0, 0.0)), front_camera(), settings())
    img = renderer.to_numpy()
    assert img.shape == (H, W, 3) and img.dtype == np.uint8
    assert (img == [255, 0, 0]).all()
    assert renderer.image.shape == (W, H)


def test_upper_left_particle_shows_upper_left(renderer):
    cam = front_camera()
    p = [-1.2, 0.8, 0.0]
    dl = DrawList()
    dl.particles(swarm([p], [(1.0, 0.0, 0.0)], size=0.08))
    renderer.render(dl, cam, settings())
    img = renderer.to_numpy()
    px = lit_pixels(img)
    assert len(px) > 4
    rows, cols = px[:, 0], px[:, 1]
    assert rows.mean() < H / 2 and cols.mean() < W / 2
    (x, y), = cam.project([p], W, H)[0]
    assert abs(cols.mean() + 0.5 - x) < 0.75 and abs(rows.mean() + 0.5 - y) < 0.75
    assert (img[px[:, 0], px[:, 1], 0] > 0).all() and (img[..., 1:] == 0).all()


def test_pixel_exact_placement(renderer):
    # orthographic, 1 world unit per pixel: world (x, y) lands at column 80 + x, row 60 - y
    cam = front_camera(projection="orthographic", ortho_size=float(H))
    pts = [(-70.5, 50.5, 0.0), (79.5, -59.5, 0.0), (0.5, 0.5, 0.0)]
    dl = DrawList()
    dl.particles(swarm(pts, [(1, 1, 1)] * 3, size=0.1))     # under a pixel: exactly its centre pixel
    renderer.render(dl, cam, settings())
    got = {tuple(p) for p in lit_pixels(renderer.to_numpy())}
    assert got == {(9, 9), (119, 159), (59, 80)}


def test_nearer_particle_occludes_farther(renderer):
    cam = front_camera()
    red, blue = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)
    for order in (0, 1):
        pts, cols = [(0, 0, 1.0), (0.25, 0, 0.0)], [red, blue]       # red is nearer
        if order:
            pts, cols = pts[::-1], cols[::-1]
        dl = DrawList()
        dl.particles(swarm(pts, cols, size=0.3))
        renderer.render(dl, cam, settings())
        img = renderer.to_numpy()
        assert tuple(img[H // 2, W // 2]) == (255, 0, 0)
        assert (img[..., 2] > 0).any()     # the far one still peeks out around the near one


def test_mesh_occludes_particle_behind_it(renderer):
    cam = front_camera()
    v, f = quad(0.0, 0.5)
    for z, want in ((-1.0, "mesh"), (1.0, "particle")):
        dl = DrawList()
        dl.particles(swarm([(0, 0, z)], [(1.0, 0.0, 0.0)], size=0.2))
        dl.mesh(v, f, color=(0.0, 1.0, 0.0))
        renderer.render(dl, cam, settings())
        c = tuple(renderer.to_numpy()[H // 2, W // 2])
        assert c == ((0, 255, 0) if want == "mesh" else (255, 0, 0))


def test_particles_behind_camera_and_off_screen_are_skipped(renderer):
    cam = front_camera()
    pts = [(0, 0, 6.0), (0, 0, 4.999), (0, 0, 50.0), (1e6, 0, 0), (0, -1e6, 0), (3.0, 0, 4.0),
           (0, 0, -5000.0)]
    dl = DrawList()
    dl.particles(swarm(pts, [(1, 1, 1)] * len(pts), size=0.5))
    renderer.render(dl, cam, settings())
    assert renderer.to_numpy().max() == 0
    # a particle right at the camera would cover the screen; it is clipped, not drawn huge
    cam2 = Camera(position=(0, 0, 5), target=(0, 0, 0), far=100.0)
    dl = DrawList()
    dl.particles(swarm([(0, 0, -200.0)], [(1, 1, 1)], size=0.5))   # beyond far
    renderer.render(dl, cam2, settings())
    assert renderer.to_numpy().max() == 0


def test_mesh_clipped_at_near_plane(renderer):
    # a floor running under and behind the camera still draws in front of it
    cam = Camera(position=(0.0, 1.0, 0.0), target=(0.0, 0.5, -3.0), near=0.05)
    v = np.array([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50]], np.float32)
    dl = DrawList()
    dl.mesh(v, [[0, 1, 2], [0, 2, 3]], color=(1.0, 1.0, 1.0))
    renderer.render(dl, cam, settings())
    img = renderer.to_numpy()
    assert img[-1].min() == 255 and img[0].max() == 0     # bottom rows floor, top rows sky


def test_mesh_has_no_gaps_or_double_hits(renderer):
    # two triangles sharing a diagonal: every covered pixel exactly once (top-left rule)
    cam = front_camera(projection="orthographic", ortho_size=float(H))
    v, f = quad(0.0, 30.0)
    dl = DrawList()
    dl.mesh(v, f, color=(1.0, 1.0, 1.0), mode="transparent", alpha=0.5)
    renderer.render(dl, cam, settings())
    img = renderer.to_numpy()
    inside = img[30:90, 50:110]
    assert (inside == inside[0, 0]).all() and inside[0, 0, 0] == 128
    assert lit_pixels(img).shape[0] == 60 * 60


def test_lines_and_wireframe(renderer):
    cam = front_camera(projection="orthographic", ortho_size=float(H))
    dl = DrawList()
    dl.lines([(-60.0, 0.5, 0.0), (60.0, 0.5, 0.0)], color=(0, 1, 0), width=1)
    renderer.render(dl, cam, settings())
    px = lit_pixels(renderer.to_numpy())
    assert set(px[:, 0]) == {59} and px[:, 1].min() >= 19 and px[:, 1].max() <= 141 and len(px) >= 119
    # a line hidden behind a solid quad does not show; wireframe draws edges only
    v, f = quad(0.0, 20.0)
    dl = DrawList()
    dl.mesh(v, f, color=(0, 0, 1))
    dl.lines([(-10.0, 0.5, -5.0), (10.0, 0.5, -5.0)], color=(0, 1, 0), width=3)
    renderer.render(dl, cam, settings())
    assert renderer.to_numpy()[..., 1].max() == 0
    dl = DrawList()
    dl.mesh(v, f, color=(1, 1, 1), mode="wireframe")
    renderer.render(dl, cam, settings())
    img = renderer.to_numpy()
    assert img[H // 2 + 10, W // 2 - 5].max() == 0 and img[39, 80].max() == 255   # inside empty, edge drawn


def test_transparent_mesh_blends_over_particle(renderer):
    cam = front_camera()
    v, f = quad(2.0, 1.0)
    dl = DrawList()
    dl.particles(swarm([(0, 0, 0)], [(1.0, 0.0, 0.0)], size=0.3))
    dl.mesh(v, f, color=(0.0, 0.0, 1.0), mode="transparent", alpha=0.25)
    renderer.render(dl, cam, settings())
    img = renderer.to_numpy()
    r, g, b = (int(c) for c in img[H // 2, W // 2])
    assert (r, b) == (191, 64) and g == 0
    # transparent behind an opaque particle: no effect there
    v2, _ = quad(-2.0, 1.0)
    dl = DrawList()
    dl.particles(swarm([(0, 0, 0)], [(1.0, 0.0, 0.0)], size=0.3))
    dl.mesh(v2, f, color=(0.0, 0.0, 1.0), mode="transparent", alpha=0.25)
    renderer.render(dl, cam, settings())
    assert tuple(renderer.to_numpy()[H // 2, W // 2]) == (255, 0, 0)


def test_lighting_shades_spheres():
    r = Renderer(W, H)
    cam = front_camera()
    dl = DrawList()
    dl.particles(swarm([(0, 0, 0)], [(1.0, 1.0, 1.0)], size=1.0))
    s = RenderSettings(width=W, height=H, shader="constant", background=BG, light_dir=(0.0, 1.0, 0.0),
                       ambient=0.2, specular=0.0)
    r.render(dl, cam, s)
    img = r.to_numpy().astype(int)
    col = img[:, W // 2, 0]
    lit = np.nonzero(col)[0]
    top, bottom = col[lit[0] + 2], col[lit[-1] - 2]
    assert top > bottom and bottom == pytest.approx(0.2 * 255, abs=2)   # lit from above, ambient below


def test_many_particles_and_point_scale(renderer):
    rng = np.random.default_rng(0)
    n = 120_000
    st = Stage()
    s = st.swarm("many", n, space=None)
    s.add_points(rng.uniform(-2, 2, (n, 3)), size=0.0)                # size 0: render.point_size
    dl = DrawList()
    dl.particles(s, color=(1.0, 1.0, 1.0))
    renderer.render(dl, front_camera(), settings(point_size=0.01))
    a = (renderer.to_numpy().sum(axis=2) > 0).mean()
    renderer.render(dl, front_camera(), settings(point_size=0.01, point_scale=3.0))
    b = (renderer.to_numpy().sum(axis=2) > 0).mean()
    assert 0.05 < a < b


def test_empty_swarm_and_unknown_item(renderer):
    st = Stage()
    s = st.swarm("empty", 10, space=None)
    dl = DrawList()
    dl.particles(s)
    renderer.render(dl, front_camera(), settings())
    assert renderer.to_numpy().max() == 0
    with pytest.raises(RenderError):
        dl.add("not drawable")


def test_a_mesh_of_a_new_size_each_frame_reuses_its_device_arrays():
    """A surface mesh has a new size every frame: its device arrays grow only, and are reused
    while it fits (Taichi 1.7 never frees a vector ndarray: a new one a frame leaked ~1 MB); a
    smaller mesh in a larger array draws exactly as it does alone."""
    cam = front_camera()

    def strip(k):   # k quads side by side (2k triangles)
        vs, fs = [], []
        for i in range(k):
            v, f = quad(0.0, 0.1)
            vs.append(v + np.array([0.25 * i - 1.0, 0.0, 0.0], np.float32))
            fs.append(f + 4 * i)
        return np.concatenate(vs), np.concatenate(fs)

    def draw(r, k):
        dl = DrawList()
        dl.mesh(*strip(k), color=(0.2, 0.9, 0.4))
        r.render(dl, cam, settings())
        return r.to_numpy()

    r = Renderer(W, H)
    draw(r, 8)
    slot = r._slots[("m", 0)]
    arrays = dict(slot.dev)
    cap = arrays["f"].shape[0]
    for k in (3, 7, 5, 1, 8):                     # all fit: the same device arrays
        img = draw(r, k)
        assert all(slot.dev[n] is a for n, a in arrays.items())
        assert np.array_equal(img, draw(Renderer(W, H), k))
    draw(r, 9)                                    # larger: grown by at least half
    assert slot.dev["f"].shape[0] >= cap + cap // 2


@pytest.mark.parametrize("position, walk", [((0.0, 0.5, 5.0), 1), ((0.0, 0.5, -5.0), 0), ((5.0, 0.5, 0.0), 1),
                                            ((0.5, -5.0, 0.2), 0)])
@pytest.mark.parametrize("style", ["spheres", "liquid"])
def test_the_splats_walk_nearest_first_and_the_picture_does_not_depend_on_the_walk(position, walk, style):
    """Agents sorted as a GridSpace sorts them (z, then y, then x) are walked nearest first
    (``front_to_back``); the image is the same for any order of the agents."""
    from isoflow.render.raster import front_to_back
    rng = np.random.default_rng(3)
    n = 3000
    pts = rng.uniform(-1.0, 1.0, (n, 3))
    cells = np.floor((pts + 1.0) / 0.25).astype(int)
    by_cell = np.lexsort((cells[:, 0], cells[:, 1], cells[:, 2]))
    cols = rng.uniform(0.0, 1.0, (n, 3))
    cam = Camera(position=position, target=(0.0, 0.0, 0.0))
    assert front_to_back(cam.view_matrix()) == walk
    images = []
    for order in (by_cell, rng.permutation(n), by_cell[::-1]):
        st = Stage()
        s = st.swarm("p", n, space=None)
        s.add_points(pts[order], color=cols[order], size=0.06)
        dl = DrawList()
        dl.particles(s, style=style)
        r = Renderer(W, H)
        r.render(dl, cam, RenderSettings(width=W, height=H, shader="constant", ambient=0.3, specular=0.2))
        images.append(r.to_numpy())
    assert images[0].any()
    for im in images[1:]:
        np.testing.assert_array_equal(im, images[0])


@pytest.mark.parametrize("size", [(160, 120), (161, 97)])     # word and byte stores of the resolve
def test_a_frame_is_the_same_after_any_other_frame(size):
    """The resolve writes only the tiles that hold something now or did in the last frame: a
    frame drawn after others (moved content, a new background, an empty frame, other looks)
    equals the same frame drawn by a fresh renderer."""
    w, h = size
    rng = np.random.default_rng(5)
    st = Stage()
    s = st.swarm("p", 300, space=None)
    s.add_points(rng.normal(0.0, 0.2, (300, 3)), color=rng.uniform(0.0, 1.0, (300, 3)), size=0.05)
    cam = front_camera()
    base = s.f3.to_numpy()

    def scene(x, bg=None, look=None):
        # from the same positions each time: moving them by x - their mean again would change
        # them in the last bit, and the fresh renderer would draw other agents
        p = base.copy()
        p[0, :s.n, 0] += x - p[0, :s.n, 0].mean()
        s.f3.from_numpy(p)
        dl = DrawList(background=bg)
        look = dict(look or {})
        pane = look.pop("pane", None)
        dl.particles(s, **look)
        if pane is not None:        # a transparent quad beside the agents
            v, f = quad(0.5, half=0.3)
            dl.mesh(v + np.array([pane, 0.0, 0.0], np.float32), f, color=(0.2, 0.9, 0.3), mode="transparent")
        return dl

    seq = [(-1.2, None, None), (1.2, None, None), (1.2, (0.3, 0.2, 0.1), None), (0.0, None, {"style": "liquid"}),
           (-1.0, None, {"blend": "additive"}), (1.0, None, {"blend": "alpha", "pane": -1.0}),
           (-1.0, None, {"pane": 1.0}), (-1.0, None, None), (1.0, None, None)]
    r = Renderer(w, h)
    st_ = RenderSettings(width=w, height=h, shader="constant", background=(0.1, 0.1, 0.15))
    for x, bg, look in seq:
        r.render(scene(x, bg, look), cam, st_)
        fresh = Renderer(w, h)
        fresh.render(scene(x, bg, look), cam, st_)
        assert r.to_numpy().any()
        np.testing.assert_array_equal(r.to_numpy(), fresh.to_numpy())
    # an empty draw list after content: the background everywhere
    r.render(DrawList(), cam, st_)
    assert (r.to_numpy() == np.round(np.array([0.1, 0.1, 0.15]) * 255).astype(np.uint8)).all()
