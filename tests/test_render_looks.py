"""Shipped sketches' looks: per-draw styles."""
from isoflow.runner import Runner


def test_fish_in_water_draws_water_as_liquid_and_the_school_as_spheres():
    run = Runner("fish_in_water", overrides={"render.width": 64, "render.height": 48, "fish": 20})
    sk = run.sketch
    items = {it.swarm.name: it for it in run.draw(0).items if hasattr(it, "swarm")}
    assert sk.render.style == "liquid"
    assert (items["water"].style or sk.render.style) == "liquid" and items["fish"].style == "spheres"
    spheres = Runner("fish_in_water", sets=["render.style=spheres"], overrides={"fish": 20})
    items = {it.swarm.name: it for it in spheres.draw(0).items if hasattr(it, "swarm")}
    assert (items["water"].style or spheres.sketch.render.style) == "spheres"
