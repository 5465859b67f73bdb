"""The frame on its way to and from GGUI: the live window's image framed beside its panel, and
GGUI's read-back buffer as isoflow's uint8 image (copy kernels, imported on first use)."""
import taichi as ti


@ti.kernel
def frame_beside(dst: ti.template(), src: ti.template(), off: ti.i32, r: ti.u8, g: ti.u8, b: ti.u8):
    """Copy the image ``src`` (uint8, as :attr:`Renderer.image`) into ``dst`` from column ``off`` on;
    the columns before it (under the panel) get the background color ``(r, g, b)`` (0-255)."""
    for i, j in dst:
        if i >= off:
            dst[i, j] = src[i - off, j]
        else:
            dst[i, j] = ti.Vector([r, g, b], dt=ti.u8)


@ti.kernel
def unpack_buffer(buf: ti.types.ndarray(dtype=ti.f32, ndim=3), out: ti.types.ndarray(dtype=ti.u8, ndim=3)):
    """GGUI's float RGBA (W, H, 4) y-up buffer (bytes / 255) -> ``out``, uint8 (H, W, 3) rows
    top-first, rounded, walking 16x16 tiles (the buffer column-major, the image row-major)."""
    W, H = buf.shape[0], buf.shape[1]
    T = 16
    ntx = (W + T - 1) // T
    for t in range(ntx * ((H + T - 1) // T)):
        x0, y0 = (t % ntx) * T, (t // ntx) * T
        for j in range(y0, ti.min(y0 + T, H)):
            for x in range(x0, ti.min(x0 + T, W)):
                for k in ti.static(range(3)):
                    out[H - 1 - j, x, k] = ti.cast(ti.min(ti.max(buf[x, j, k] * 255.0 + 0.5, 0.0), 255.0), ti.u8)
