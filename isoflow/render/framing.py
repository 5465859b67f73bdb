"""The live window's image framed beside its panel: one copy kernel (imported on first use)."""
import taichi as ti


@ti.kernel
def frame_beside(dst: ti.template(), src: ti.template(), off: ti.i32, r: ti.f32, g: ti.f32, b: ti.f32):
    """Copy the image ``src`` into ``dst`` from column ``off`` on; the columns before it (under
    the panel) get the background color ``(r, g, b)``."""
    for i, j in dst:
        if i >= off:
            dst[i, j] = src[i - off, j]
        else:
            dst[i, j] = ti.Vector([r, g, b])
