"""isoflow sweep: grids x seeds through local processes and Ray, the index, the contact sheet, the
tiled video, validation before any run, failed runs, resuming and Ctrl-C."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from isoflow import sweep as swp
from isoflow.cli import main
from isoflow.errors import IsoflowError, PresetError

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "ISOFLOW_ARCH": "cpu"}

DOTS = '''"""Random dots (a sweep test sketch)."""
import time
from pathlib import Path

import numpy as np
from isoflow import Param, Sketch


class Dots(Sketch):
    """Random dots."""
    count = Param(40, min=1, max=1000, doc="number of dots")
    spread = Param(1.0, min=0.1, max=10.0, doc="half the side of the cube they fill")
    fail = Param(0, min=0, max=1, doc="1: draw(1) raises")
    slow = Param(0, min=0, max=2, doc="1: each frame takes 0.3 s and touches a marker file; 2: Ctrl-C in draw(1)")
    defaults = {"render.frames": 3, "render.backend": "raster",
                "camera.position": (0.0, 0.0, 4.0), "camera.target": (0.0, 0.0, 0.0)}

    def setup(self):
        n = int(self.count)
        self.dots = self.swarm("dots", capacity=n, size=0.08, space=None)
        pts = self.rng.uniform(-1.0, 1.0, (n, 3)) * float(self.spread)
        self.dots.add_points(pts.astype(np.float32), np.zeros((n, 3), np.float32))

    def draw(self, frame):
        if self.fail and frame == 1:
            raise ValueError("the dots refuse frame 1")
        if self.slow == 1:
            Path(__file__).with_name("slow.marker").touch()
            time.sleep(0.3)
        if self.slow == 2 and frame == 1:
            raise KeyboardInterrupt
        self.particles(self.dots)
'''


def isoflow(*args, cwd=None, timeout=300):
    r = subprocess.run([sys.executable, "-m", "isoflow", *args], capture_output=True, text=True,
                       cwd=cwd, env=ENV, timeout=timeout)
    return r.returncode, r.stdout, r.stderr


def last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def leftovers(folder: Path) -> list[str]:
    return [p.name for p in Path(folder).rglob("*") if ".partial" in p.name or p.name.endswith(".tmp")]


@pytest.fixture(scope="module")
def sketch(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sketch") / "dots.py"
    p.write_text(DOTS)
    return p


GRID = ["--grid", "spread=0.5,1.5", "--grid", "count=20,60", "--seeds", "0..1", "--size", "160x120",
        "--frames", "3"]


@pytest.fixture(scope="module")
def local(sketch, tmp_path_factory):
    """The 2x2 grid with 2 seeds at 160x120, 3 frames, on 2 local processes."""
    out = tmp_path_factory.mktemp("local") / "sweep"
    rc, stdout, stderr = isoflow("sweep", str(sketch), *GRID, "--jobs", "2", "-o", str(out))
    assert rc == 0, stderr
    return out, stdout


def test_local_grid_index_contact_sheet_and_grid_video(local):
    out, stdout = local
    assert last_line(stdout) == (f"wrote {out / 'index.csv'}, {out / 'contact_sheet.png'}, {out / 'grid.mp4'} "
                                 f"(8 of 8 runs done)")
    rows = read_csv(out / "index.csv")
    assert list(rows[0]) == ["run", "spread", "count", "seed", "status", "wall_s", "frames", "output", "error"]
    assert [(r["spread"], r["count"], r["seed"]) for r in rows] == \
        [(s, c, d) for s in ("0.5", "1.5") for c in ("20", "60") for d in ("0", "1")]
    assert all(r["status"] == "done" and r["frames"] == "3" and r["error"] == "" for r in rows)
    assert all(float(r["wall_s"]) > 0 for r in rows)
    for r in rows:
        assert r["run"] == f"spread-{r['spread']}_count-{r['count']}_seed-{r['seed']}"
        assert r["output"] == f"runs/{r['run']}.mp4"
        assert iio.imread(out / r["output"], index=None).shape == (3, 120, 160, 3)
    data = json.loads((out / "index.json").read_text())
    assert data["grid"] == {"spread": ["0.5", "1.5"], "count": ["20", "60"]} and data["seeds"] == [0, 1]
    assert [r["run"] for r in data["runs"]] == [r["run"] for r in rows]
    assert all(r["width"] == 160 and r["height"] == 120 and r["fps"] == 30 for r in data["runs"])

    # the contact sheet: 2 columns (the seeds) x 4 rows of 160x120 tiles, each with a label band below
    sheet = iio.imread(out / "contact_sheet.png")
    assert sheet.shape[1] == 2 * 160 and sheet.shape[0] % 4 == 0
    band = sheet.shape[0] // 4 - 120
    assert 20 < band < 80                                   # the labels: two keys and the seed
    tiles = [sheet[r * (120 + band):r * (120 + band) + 120, c * 160:(c + 1) * 160].astype(int)
             for r in range(4) for c in range(2)]
    for i, r in enumerate(rows):                            # the tiles are the runs' last frames, in order
        last = iio.imread(out / r["output"], index=None)[-1].astype(int)
        assert np.abs(tiles[i] - last).mean() < 3
        assert np.array_equal(tiles[i], iio.imread(out / "frames" / f"{r['run']}.png").astype(int))
    for i in range(8):                                      # and all differ
        for j in range(i):
            assert np.abs(tiles[i] - tiles[j]).mean() > 0.3, (rows[i]["run"], rows[j]["run"])
    labels = sheet[120:120 + band, :160]
    assert labels.std() > 5                                 # text drawn in the band

    grid = iio.imread(out / "grid.mp4", index=None)
    assert grid.shape == (3, sheet.shape[0], 320, 3)
    assert np.abs(grid[-1].astype(int) - sheet.astype(int)).mean() < 3
    assert leftovers(out) == []


def test_second_invocation_skips_finished_runs(local, sketch):
    out, _ = local
    before = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    rc, stdout, stderr = isoflow("sweep", str(sketch), *GRID, "--jobs", "2", "-o", str(out))
    assert rc == 0, stderr
    assert "8 runs, 8 already done (skipped)" in stdout and "[1/" not in stdout
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == before
    assert all(r["status"] == "done" for r in read_csv(out / "index.csv"))


def _strip(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray", reason="the cluster extra (pip install -e '.[cluster]')")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_ray_executor_gives_the_same_index_and_images(local, sketch, ray_local, tmp_path):
    out_local, _ = local
    sw = swp.Sweep(sketch=str(sketch), axes=[swp.parse_grid("spread=0.5,1.5"), swp.parse_grid("count=20,60")],
                   seeds=swp.parse_seeds("0..1"), overrides={"render.width": 160, "render.height": 120,
                                                             "render.frames": 3},
                   output=tmp_path / "ray")
    res = swp.run_sweep(sw, swp.RayExecutor(), log=None)
    assert not res.interrupted and len(res.done) == 8
    out = tmp_path / "ray"
    assert _strip(read_csv(out / "index.csv")) == _strip(read_csv(out_local / "index.csv"))
    for r in read_csv(out / "index.csv"):      # the files came back as bytes: the same pixels
        assert np.array_equal(iio.imread(out / "frames" / f"{r['run']}.png"),
                              iio.imread(out_local / "frames" / f"{r['run']}.png"))
    assert iio.imread(out / "contact_sheet.png").shape == iio.imread(out_local / "contact_sheet.png").shape
    assert leftovers(out) == []

    # --shared-output: the workers write into the folder themselves; a still per run
    sw.output, sw.still, sw.axes = tmp_path / "shared", 2, sw.axes[:1]
    res = swp.run_sweep(sw, swp.RayExecutor(shared_output=True), log=None)
    rows = read_csv(tmp_path / "shared" / "index.csv")
    assert [r["status"] for r in rows] == ["done"] * 4 and all(r["output"].endswith(".png") for r in rows)
    assert iio.imread(tmp_path / "shared" / rows[0]["output"]).shape == (120, 160, 3)
    assert res.grid is None and not (tmp_path / "shared" / "grid.mp4").exists()


def test_ray_ctrl_c_cancels_the_runs_in_flight(sketch, ray_local, tmp_path):
    """Ctrl-C in the driver (here: raised by the first finished run's callback) cancels the rest."""
    sw = swp.Sweep(sketch=str(sketch), axes=[swp.parse_grid("slow=0,1")], output=tmp_path / "rc",
                   overrides={"render.width": 160, "render.height": 120, "render.frames": 30})
    calls = []

    def done(task, row):
        calls.append((task["id"], row["status"]))
        raise KeyboardInterrupt

    assert swp.RayExecutor().map([r.task for r in swp.plan(sw)], tmp_path / "rc", done) is False
    assert calls == [("slow-0_seed-0", "done")]
    assert sorted(str(p.relative_to(tmp_path / "rc")) for p in (tmp_path / "rc").rglob("*.*")) == \
        ["frames/slow-0_seed-0.png", "runs/slow-0_seed-0.mp4"]


def test_ray_task_uses_the_files_sent_along_where_the_node_lacks_them(sketch, tmp_path):
    """A Ray node that does not see the driver's sketch file renders the copy sent with the task."""
    sw = swp.Sweep(sketch=str(sketch), overrides={"render.width": 160, "render.height": 120}, still=1,
                   output=tmp_path / "o")
    task = swp._with_files(swp.plan(sw)[0].task)
    row = swp._ray_task({**task, "sketch": str(tmp_path / "elsewhere" / "dots.py")}, None)
    assert row["status"] == "done" and row["output"] == "runs/seed-0.png"
    assert sorted(row["files"]) == ["frames/seed-0.png", "runs/seed-0.png"]
    img = iio.imread(row["files"]["runs/seed-0.png"])
    assert img.shape == (120, 160, 3) and img.std() > 3
    row = swp._ray_task({**task, "sketch": str(tmp_path / "elsewhere" / "dots.py"), "files_in": {}}, None)
    assert row["status"] == "failed" and "not found on this Ray node" in row["error"]


def test_ray_missing_says_how_to_install(monkeypatch, capsys, sketch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)
    rc = main(["sweep", str(sketch), "--ray", "-o", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 1 and "pip install 'isoflow[cluster]'" in last_line(err)
    assert not (tmp_path / "x").exists()


def test_bad_key_or_value_fails_before_any_run(sketch, tmp_path):
    out = tmp_path / "bad"
    rc, _, err = isoflow("sweep", str(sketch), "--grid", "spred=0.5,1.5", "-o", str(out))
    assert rc == 1
    assert last_line(err) == "isoflow: error: --grid: unknown sketch parameter 'spred' of Dots; did you mean 'spread' or 'sim.speed'?"
    assert not out.exists()
    # the second value of the second axis is out of range: found before the first run
    rc, stdout, err = isoflow("sweep", str(sketch), "--grid", "count=5,6", "--grid", "spread=1,50", "-o", str(out))
    assert rc == 1 and last_line(err) == ("isoflow: error: --grid: spread = 50: is above the maximum; "
                                          "expected a number in [0.1, 10]")
    assert "[1/" not in stdout and not out.exists()
    # a key known only after setup (a behavior's or the render's), misspelt
    rc, _, err = isoflow("sweep", str(sketch), "--grid", "render.widht=160,320", "-o", str(out))
    assert rc == 1 and "'render.widht'" in last_line(err) and "render.width" in last_line(err)
    assert not out.exists()


def test_failed_run_recorded_others_finish_then_resume(sketch, tmp_path):
    out = tmp_path / "fail"
    args = ("sweep", str(sketch), "--grid", "fail=0,1", "--seeds", "3,4", "--size", "160x120", "--jobs", "2",
            "-o", str(out))
    rc, stdout, err = isoflow(*args)
    assert rc == 1
    line = 1 + [i for i, ln in enumerate(DOTS.splitlines()) if "raise ValueError" in ln][0]
    msg = f"{sketch}: draw(1) failed: ValueError: the dots refuse frame 1 (line {line})"
    assert last_line(err) == (f"isoflow: error: 2 of 4 runs failed (see {out / 'index.csv'}); "
                              f"first: fail-1_seed-3: {msg}")
    rows = read_csv(out / "index.csv")
    assert [(r["fail"], r["seed"], r["status"]) for r in rows] == \
        [("0", "3", "done"), ("0", "4", "done"), ("1", "3", "failed"), ("1", "4", "failed")]
    assert [r["error"] for r in rows] == ["", "", msg, msg]
    assert [r["output"] for r in rows[2:]] == ["", ""]
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["fail-0_seed-3.mp4", "fail-0_seed-4.mp4"]
    assert iio.imread(out / "contact_sheet.png").shape[1] == 2 * 160      # failed tiles are grey, labelled
    assert leftovers(out) == []
    # again: the done runs are skipped, the failed ones tried again (and fail again)
    rc, stdout, err = isoflow(*args)
    assert rc == 1 and "4 runs, 2 already done (skipped); rendering 2 with 2 local processes" in stdout
    assert [r["status"] for r in read_csv(out / "index.csv")] == ["done", "done", "failed", "failed"]


def test_ctrl_c_in_this_process_keeps_what_is_done(sketch, tmp_path):
    sw = swp.Sweep(sketch=str(sketch), axes=[swp.parse_grid("slow=0,2,0")], jobs=1, output=tmp_path / "cc",
                   overrides={"render.width": 160, "render.height": 120})
    with pytest.raises(PresetError, match="--grid: slow lists the value 0 twice"):
        swp.plan(sw)
    sw.axes = [swp.parse_grid("slow=0,2"), swp.parse_grid("count=10,11")]
    res = swp.run_sweep(sw, log=None)
    assert res.interrupted
    rows = read_csv(tmp_path / "cc" / "index.csv")
    assert [r["status"] for r in rows] == ["done", "done", "pending", "pending"]
    assert sorted(p.name for p in (tmp_path / "cc" / "runs").iterdir()) == \
        ["slow-0_count-10_seed-0.mp4", "slow-0_count-11_seed-0.mp4"]
    assert not (tmp_path / "cc" / "contact_sheet.png").exists() and leftovers(tmp_path / "cc") == []


def test_ctrl_c_stops_local_processes_cleanly(sketch, tmp_path):
    out = tmp_path / "int"
    marker = sketch.with_name("slow.marker")
    marker.unlink(missing_ok=True)
    p = subprocess.Popen([sys.executable, "-m", "isoflow", "sweep", str(sketch), "--grid", "slow=0,1",
                          "--frames", "60", "--size", "160x120", "--jobs", "2", "-o", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        t0 = time.time()
        while time.time() - t0 < 120:                       # the slow run is rendering, the quick one done
            try:
                quick = json.loads((out / "index.json").read_text())["runs"][0]["status"]
            except (OSError, ValueError, KeyError, IndexError):
                quick = None
            if marker.exists() and quick == "done":
                break
            time.sleep(0.2)
        assert marker.exists()
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, stderr
    assert last_line(stderr) == (f"isoflow: interrupted: 1 of 2 runs done, kept in {out} "
                                 f"(the same command resumes)")
    assert "Traceback" not in stderr
    assert [r["status"] for r in read_csv(out / "index.csv")] == ["done", "pending"]
    assert sorted(p.name for p in (out / "runs").iterdir()) == ["slow-0_seed-0.mp4"]
    assert leftovers(out) == []


def test_sweep_file_example_and_errors(tmp_path):
    sw = swp.load_sweep_file(ROOT / "sweeps" / "two_drops_stiffness.toml")
    assert sw.sketch == "two_drops" and sw.seeds == [0]
    assert [(a.key, a.values) for a in sw.axes] == [("stiffness", [2.0, 0.002]), ("viscosity", [0.3, 1.0])]
    assert sw.fixed == {"render.width": 480, "render.height": 270, "render.seconds": 12.0}
    runs = swp.plan(sw)
    assert [r.id for r in runs] == ["stiffness-2_viscosity-0.3_seed-0", "stiffness-2_viscosity-1_seed-0",
                                    "stiffness-0.002_viscosity-0.3_seed-0", "stiffness-0.002_viscosity-1_seed-0"]
    swp.validate(sw, runs)          # every combination builds
    # the file's values reach the runner below --set, the grid above everything
    runner = swp._runner_class()({**runs[3].task, "sets": ["render.width=320", "stiffness=5"]})
    assert runner.sketch.render.width == 320 and runner.sketch.render.height == 270
    assert runner.sketch.stiffness == 0.002 and runner.sketch.viscosity == 1.0

    bad = tmp_path / "bad.toml"
    bad.write_text('sketch = "two_drops"\n[sweep]\nseed = [1]\n[grid]\nstiffness = [1.0]\n')
    with pytest.raises(PresetError, match=r"bad.toml: unknown key 'sweep.seed' in \[sweep\]; did you mean 'seeds'"):
        swp.load_sweep_file(bad)
    bad.write_text('sketch = "two_drops"\n[grid]\nstiffnes = [1.0, 2.0]\n')
    sw = swp.load_sweep_file(bad)
    with pytest.raises(PresetError, match=r"bad.toml: \[grid\]: unknown sketch parameter 'stiffnes'"):
        swp.validate(sw, swp.plan(sw))
    bad.write_text('sketch = "two_drops"\n[grid]\nstiffness = 2.0\n')
    with pytest.raises(PresetError, match=r"grid.stiffness = 2.0: expected a non-empty list"):
        swp.load_sweep_file(bad)


def test_preset_axis_and_seed_and_value_parsing():
    assert swp.parse_seeds("0..3") == [0, 1, 2, 3] and swp.parse_seeds("1,5,9") == [1, 5, 9]
    assert swp.parse_seeds("2, 4..5") == [2, 4, 5] and swp.parse_seeds(7) == [7]
    for bad in ("3..1", "a..b", "1,1"):
        with pytest.raises(PresetError, match="--seeds"):
            swp.parse_seeds(bad)
    assert swp.split_values("1,[0, 1, 2],(3,4),'a,b'") == ["1", "[0, 1, 2]", "(3,4)", "'a,b'"]
    with pytest.raises(PresetError, match="expected key=v1,v2"):
        swp.parse_grid("stiffness")
    with pytest.raises(PresetError, match="empty value"):
        swp.parse_grid("stiffness=1,,2")
    # figures 4 and 5 as a preset axis: the two presets' own values, one run each
    sw = swp.Sweep(axes=[swp.parse_grid("preset=two_drops_splash,two_drops_stick")])
    runs = swp.plan(sw)
    assert [r.id for r in runs] == ["preset-two_drops_splash_seed-0", "preset-two_drops_stick_seed-0"]
    assert runs[1].task["preset"] == str(ROOT / "presets" / "two_drops_stick.toml")
    assert runs[1].task["sketch"] == str(ROOT / "sketches" / "two_drops.py")
    swp.validate(sw, runs)
    with pytest.raises(IsoflowError, match="preset 'two_drops_stik' not found"):
        swp.plan(swp.Sweep(axes=[swp.parse_grid("preset=two_drops_stik")]))
