"""Regenerate the small meshes shipped in assets/ (run: python assets/make_assets.py).

bowl.obj -- a solid, watertight bowl (a thick-walled hemispherical shell with a
small flat foot), 3168 triangles, 1586 vertices, y up:

* outer sphere radius 1.0 and inner radius 0.9, both centred at (0, 1, 0), so
  the rim is the flat annulus 0.9 <= r <= 1.0 at y = 1.0;
* the outer sphere is cut flat at y = 0.05 (a foot of radius ~0.31), so the
  bowl stands on a floor at y = 0.05 (translate by -0.05 to stand on y = 0);
* the cavity bottom is at y = 0.1.

The mesh is the *solid* of the bowl: use it as a **collider** (the fluid is kept
outside the solid, i.e. it can rest in the cavity), usually together with a
container around the scene::

    Boundaries(containers=[Box(4, (0, 1, 0))], colliders=[Mesh("assets/bowl.obj")])
"""
import os

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))


def bowl(outer=1.0, inner=0.9, foot=0.05, arc_segments=16, sections=48) -> trimesh.Trimesh:
    c = outer  # sphere centre height
    a0 = np.arccos((c - foot) / outer)  # polar angle (from straight down) where the foot cuts the outer sphere
    th_out = np.linspace(a0, np.pi / 2, arc_segments + 1)
    th_in = np.linspace(np.pi / 2, 0.0, arc_segments + 1)
    prof = np.vstack([
        [[0.0, foot]],                                                    # foot centre, on the axis
        np.c_[outer * np.sin(th_out), c - outer * np.cos(th_out)],       # outer arc up to the rim
        np.c_[inner * np.sin(th_in), c - inner * np.cos(th_in)],         # inner arc down to the axis
    ])
    m = trimesh.creation.revolve(prof, sections=sections)  # about +z, profile in (radius, z)
    m.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # z up -> y up
    m.merge_vertices()
    if m.volume < 0:
        m.invert()
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    return m


if __name__ == "__main__":
    m = bowl()
    path = os.path.join(HERE, "bowl.obj")
    m.export(path, digits=7, include_normals=False, include_texture=False)
    back = trimesh.load(path, force="mesh")
    print(f"{path}: {len(back.vertices)} vertices, {len(back.faces)} faces, watertight={back.is_watertight}, "
          f"volume={back.volume:.5f}, bounds={back.bounds.tolist()}")
