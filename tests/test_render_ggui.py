"""GGUI paths: off-screen canvas equals the raster image; ggui-scene draws. Skipped without Vulkan."""
import numpy as np
import pytest

from isoflow import Stage
from isoflow.errors import RenderError
from isoflow.render import Camera, DrawList, FrameSource, RenderSettings
from isoflow.render import ggui

W, H = 160, 120


@pytest.fixture(scope="module")
def vulkan():
    st = ggui.vulkan_status()
    if not st.ok:
        pytest.skip(f"no Vulkan: {st.message}")
    return st


def scene():
    rng = np.random.default_rng(2)
    st = Stage()
    s = st.swarm("p", 500, space=None)
    s.add_points(rng.uniform(-1, 1, (500, 3)), rng.normal(0, 1, (500, 3)), size=0.06)
    dl = DrawList(background=(0.1, 0.1, 0.2))
    dl.particles(s)
    dl.mesh(np.array([[-2, -1.2, -2], [2, -1.2, -2], [2, -1.2, 2], [-2, -1.2, 2]], np.float32),
            [[0, 1, 2], [0, 2, 3]], color=(0.7, 0.7, 0.7))
    dl.box((-1, -1, -1), (1, 1, 1), color=(1, 1, 0))
    return dl, Camera(position=(1.0, 1.5, 4.0), target=(0.0, 0.0, 0.0))


def test_status_message_names_packages(monkeypatch):
    monkeypatch.setattr(ggui, "_status", None)
    monkeypatch.setattr(ggui, "_loader_present", lambda: False)
    monkeypatch.setattr(ggui.sys, "platform", "linux")
    st = ggui.vulkan_status()
    assert not st.ok and "apt-get install -y mesa-vulkan-drivers libvulkan1" in st.message
    with pytest.raises(RenderError, match="mesa-vulkan-drivers libvulkan1"):
        ggui.require_vulkan()
    assert ggui.vulkan_problem() == st.message
    monkeypatch.setattr(ggui, "_loader_present", lambda: True)
    monkeypatch.setattr(ggui, "_driver_present", lambda: False)
    assert "mesa-vulkan-drivers" in ggui.vulkan_status(refresh=True).message
    monkeypatch.setattr(ggui, "_status", None)


def test_canvas_equals_raster(vulkan):
    dl, cam = scene()
    a = FrameSource(RenderSettings(width=W, height=H, backend="raster")).frame(dl, cam)
    src = FrameSource(RenderSettings(width=W, height=H, backend="ggui"))
    try:
        for _ in range(2):                      # every frame, not just the first
            b = src.frame(dl, cam)
            assert b.shape == (H, W, 3) and b.dtype == np.uint8
            assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
        dl.background = (1.0, 0.0, 0.0)       # the canvas shows the new frame, not a stale one
        c = src.frame(dl, cam)
        assert tuple(c[0, -1]) == (255, 0, 0)
    finally:
        src.close()


def test_ggui_scene_backend_draws(vulkan):
    dl, cam = scene()
    src = FrameSource(RenderSettings(width=W, height=H, backend="ggui-scene"))
    try:
        img = src.frame(dl, cam)
    finally:
        src.close()
    assert img.shape == (H, W, 3)
    bg = np.array([26, 26, 51])
    assert (np.abs(img.astype(int) - bg).sum(axis=2) > 30).mean() > 0.05


def test_missing_vulkan_errors_or_falls_back(monkeypatch):
    monkeypatch.setattr(ggui, "_status", ggui.VulkanStatus(False, f"no Vulkan; install with: {ggui.INSTALL}"))
    s = RenderSettings(width=W, height=H, backend="ggui")
    with pytest.raises(RenderError, match="mesa-vulkan-drivers libvulkan1"):
        FrameSource(s)
    src = FrameSource(s, fallback=True)
    assert src.backend == "raster" and "mesa-vulkan-drivers" in src.note
    dl, cam = scene()
    assert src.frame(dl, cam).shape == (H, W, 3)


def test_canvas_path_memory_stays_flat(vulkan):
    from isoflow.render import rss_mb
    dl, cam = scene()
    src = FrameSource(RenderSettings(width=W, height=H, backend="ggui"))
    try:
        for _ in range(20):
            src.frame(dl, cam)
        r0 = rss_mb()
        for _ in range(300):
            src.frame(dl, cam)
        grow = rss_mb() - r0
    finally:
        src.close()
    assert grow < 15.0, f"RSS grew {grow:.1f} MB over 300 frames"
