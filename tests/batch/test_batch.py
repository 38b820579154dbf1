"""addon/batch.py end to end: each batch runs as the user runs it (a subprocess of the
.venv Python, its bpy workers in their own processes), with a temporary Blender user
folder. Renders are small (160x120, Workbench) to keep the suite quick; the contact
sheets are copied to tests/out/batch for a look."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import reachpose
from PIL import Image

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
BATCH = REPO / "addon" / "batch.py"
CABIN = REPO / "scenes" / "vehicle_interior" / "cabin.glb"
CABIN_TASKS = REPO / "scenes" / "vehicle_interior" / "tasks.csv"
PAPER = HERE / "paper_sets.csv"
MIXED = HERE / "cabin_mixed.csv"
OUT = REPO / "tests" / "out" / "batch"
SIZE = "160x120"
TIMING = {"solve_time_s", "render_time_s", "export_time_s"}
ANSWERED = {"converged", "unreachable"}
FLOAT32_TARGET = 1e-6  # metres: Blender keeps object locations in single precision


def _env(tmp: Path) -> dict:
    user = tmp / "blender_user"
    user.mkdir(parents=True, exist_ok=True)
    # Blender's session temp folder too: a worker the tests kill leaves it behind.
    temp = tmp / "temp"
    temp.mkdir(exist_ok=True)
    return dict(
        os.environ,
        BLENDER_USER_RESOURCES=str(user),
        PYTHONDONTWRITEBYTECODE="1",
        TMPDIR=str(temp),
    )


def batch(tmp: Path, *args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    # Run from an unrelated folder: batch.py must find its add-on by itself.
    return subprocess.run(
        [sys.executable, str(BATCH), *args],
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_env(tmp),
        cwd=tmp,
    )


def _addon_modules():
    """addon/batch.py and addon/batch_tasks.py imported (the driver's own modules: no bpy)."""
    sys.path.insert(0, str(REPO / "addon"))
    try:
        import batch as batch_module
        import batch_tasks
    finally:
        sys.path.remove(str(REPO / "addon"))
    return batch_module, batch_tasks


def summary(out: Path) -> list[dict[str, str]]:
    with open(out / "summary.csv", newline="") as f:
        return list(csv.DictReader(f))


def keep(out: Path, name: str) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copy(out / "contact_sheet.png", OUT / f"{name}_contact_sheet.png")


def q_of(row: dict[str, str], model, unit: str = "rad") -> np.ndarray:
    return np.array([float(row[f"q_{d}_{unit}"]) for d in model.dof_names])


def target_of(row: dict[str, str], hand: str):
    cells = [row[f"target_{hand}_{a}_m"] for a in "xyz"]
    return np.array([float(c) for c in cells]) if all(cells) else None


def image(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.float64)


def assert_not_blank(path: Path) -> None:
    pixels = image(path)
    assert pixels.shape == (120, 160, 3), pixels.shape
    grey = pixels.mean(axis=2)
    assert grey.std() > 8.0, f"{path.name} looks blank"


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("paper")
    out = tmp / "out"
    proc = batch(
        tmp,
        "--tasks",
        str(PAPER),
        "--out",
        str(out),
        "--resolution",
        SIZE,
        "--gltf",
        "--usd",
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    keep(out, "paper")
    return out, proc


@pytest.fixture(scope="module")
def cabin_runs(tmp_path_factory):
    """The mixed cabin table (good rows, bad rows, one unreachable) with 2 workers and with 1."""
    runs = {}
    for workers in (2, 1):
        tmp = tmp_path_factory.mktemp(f"cabin{workers}")
        out = tmp / "out"
        proc = batch(
            tmp,
            "--tasks",
            str(MIXED),
            "--scene",
            str(CABIN),
            "--out",
            str(out),
            "--resolution",
            SIZE,
            "--workers",
            str(workers),
        )
        runs[workers] = (out, proc)
    keep(runs[2][0], "cabin_mixed")
    return runs


# --- the paper's three sets, standing alone -------------------------------------------------


def test_paper_sets_render_and_export(paper_run):
    out, proc = paper_run
    rows = summary(out)
    assert [r["task"] for r in rows] == ["paper_set_1", "paper_set_2", "paper_set_3"]
    assert all(r["status"] == "converged" for r in rows), [r["status"] for r in rows]
    images = []
    for r in rows:
        assert (r["png"], r["gltf"], r["usd"]) == (
            f"{r['task']}.png",
            f"{r['task']}.glb",
            f"{r['task']}.usdc",
        )
        assert_not_blank(out / r["png"])
        images.append(image(out / r["png"]))
        assert (out / r["gltf"]).stat().st_size > 1000 and (
            out / r["usd"]
        ).stat().st_size > 1000
        assert float(r["miss_right_m"]) < 1e-4 and float(r["miss_left_m"]) < 1e-4
    for i in range(len(images)):
        for j in range(i + 1, len(images)):
            assert np.abs(images[i] - images[j]).mean() > 0.5, (
                f"renders {i} and {j} are the same"
            )
    assert "%" in proc.stderr and "task" in proc.stderr  # the tqdm bar


def test_paper_sets_exports_read_back(paper_run):
    import pygltflib
    from pxr import Usd, UsdSkel

    out, _ = paper_run
    gltf = pygltflib.GLTF2().load(str(out / "paper_set_1.glb"))
    assert gltf.skins and gltf.animations
    stage = Usd.Stage.Open(str(out / "paper_set_1.usdc"))
    assert any(prim.IsA(UsdSkel.Skeleton) for prim in stage.Traverse())
    # USD's own validators find nothing: the world's dome-light texture the exporter writes
    # beside the file had stayed in the batch's temporary folder, unresolvable.
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert not errors, [(e.GetName(), e.GetMessage()) for e in errors]
    textures = [
        a.Get().resolvedPath
        for prim in stage.Traverse()
        for a in prim.GetAttributes()
        if a.GetTypeName() == "asset" and a.Get() is not None
    ]
    assert textures and all(os.path.isfile(t) for t in textures), textures
    # One posture: no clip of the scene's 250 frames of the same pose.
    assert stage.GetStartTimeCode() == stage.GetEndTimeCode(), (stage.GetStartTimeCode(), stage.GetEndTimeCode())


def test_paper_sets_q_is_the_engines_own_solve(paper_run):
    out, _ = paper_run
    model = reachpose.Model.default()
    with open(PAPER, newline="") as f:
        inputs = {r["name"]: r for r in csv.DictReader(f)}
    for r in summary(out):
        given = inputs[r["task"]]
        right, left = target_of(r, "right"), target_of(r, "left")
        # The targets the add-on solved for are the table's, to Blender's float32 precision...
        assert (
            np.abs(right - [float(given[k]) for k in ("rx", "ry", "rz")]).max()
            < FLOAT32_TARGET
        )
        assert (
            np.abs(left - [float(given[k]) for k in ("lx", "ly", "lz")]).max()
            < FLOAT32_TARGET
        )
        # ...and for those targets q is the engine's own cold solve.
        sol = model.solve(right=right, left=left)
        q = q_of(r, model)
        assert np.abs(q - sol.q).max() < 1e-9
        assert np.abs(q_of(r, model, "deg") - np.degrees(sol.q)).max() < 1e-7
        assert abs(float(r["objective"]) - sol.objective) < 1e-9
        assert abs(float(r["miss_right_m"]) - sol.errors["right_hand"]) < 1e-12
        # From the table's decimals directly, q moves by the float32 rounding only.
        exact = model.solve(
            right=[float(given[k]) for k in ("rx", "ry", "rz")],
            left=[float(given[k]) for k in ("lx", "ly", "lz")],
        )
        assert np.abs(q - exact.q).max() < 1e-5


# --- the cabin: named targets, bad rows, unreachable, workers ---------------------------------


def _cabin_points_in_model_frame() -> dict[str, np.ndarray]:
    """Grip points from the glTF file itself: the seat node is frame 0 (no rotation), and
    the cabin's glTF axes are the model's (x left, y up, z forward)."""
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(CABIN))
    nodes = {n.name: np.array(n.translation or [0.0, 0.0, 0.0]) for n in gltf.nodes}
    assert all(n.rotation is None for n in gltf.nodes if n.name == "seat")
    return {name: p - nodes["seat"] for name, p in nodes.items()}


def test_cabin_rows_answered_bad_rows_reported(cabin_runs):
    out, proc = cabin_runs[2]
    assert proc.returncode == 1, proc.stderr[-4000:]  # some rows failed
    rows = {r["task"]: r for r in summary(out)}
    assert list(rows) == [
        "grip_9_and_3",
        "shift_gear",
        "bad_number",
        "unknown_target",
        "both_for_one_hand",
        "out_of_reach",
        "tune_radio",
        "open_door_one_hand",
    ]
    assert "not a number" in rows["bad_number"]["message"]
    assert "glovebox" in rows["unknown_target"]["message"]
    assert "both coordinates and a target name" in rows["both_for_one_hand"]["message"]
    for name in ("bad_number", "unknown_target", "both_for_one_hand"):
        assert rows[name]["status"] == "failed" and rows[name]["png"] == ""
        assert name in proc.stderr
    # Rows after the bad ones ran; the unreachable one is answered with its closest posture.
    assert rows["out_of_reach"]["status"] == "unreachable"
    assert float(rows["out_of_reach"]["miss_right_m"]) > 0.2
    for name in (
        "grip_9_and_3",
        "shift_gear",
        "tune_radio",
        "open_door_one_hand",
        "out_of_reach",
    ):
        assert_not_blank(out / rows[name]["png"])
    assert rows["open_door_one_hand"]["miss_right_m"] == ""  # the free hand
    grips = [
        image(out / rows[n]["png"])
        for n in ("grip_9_and_3", "shift_gear", "tune_radio", "open_door_one_hand")
    ]
    for i in range(len(grips)):
        for j in range(i + 1, len(grips)):
            assert np.abs(grips[i] - grips[j]).mean() > 0.2


def test_cabin_q_is_the_engines_own_solve(cabin_runs):
    out, _ = cabin_runs[2]
    model = reachpose.Model.default()
    points = _cabin_points_in_model_frame()
    with open(MIXED, newline="") as f:
        inputs = {r["name"]: r for r in csv.DictReader(f)}
    checked = 0
    for r in summary(out):
        if r["status"] not in ANSWERED:
            continue
        right, left = target_of(r, "right"), target_of(r, "left")
        given = inputs[r["task"]]
        for hand, target, col in (
            ("right", right, "right_target"),
            ("left", left, "left_target"),
        ):
            if given[col]:
                assert np.abs(target - points[given[col]]).max() < FLOAT32_TARGET, (
                    r["task"],
                    hand,
                )
        sol = model.solve(right=right, left=left)
        assert sol.status == r["status"]
        assert np.abs(q_of(r, model) - sol.q).max() < 1e-9, r["task"]
        checked += 1
    assert checked == 5


def test_two_workers_give_one_workers_summary(cabin_runs):
    (out2, _), (out1, proc1) = cabin_runs[2], cabin_runs[1]
    assert proc1.returncode == 1
    rows2, rows1 = summary(out2), summary(out1)
    assert rows2 and len(rows2) == len(rows1)
    assert list(rows2[0]) == list(rows1[0])
    for a, b in zip(rows2, rows1):
        assert {k: v for k, v in a.items() if k not in TIMING} == {
            k: v for k, v in b.items() if k not in TIMING
        }


def test_contact_sheet_tiles_every_task(cabin_runs, paper_run):
    for out, n in ((cabin_runs[2][0], 8), (paper_run[0], 3)):
        sheet = Image.open(out / "contact_sheet.png")
        w, h = sheet.size
        assert w >= 160 and h >= 120
        assert w * h >= n * 160 * 120  # every tile, with its label


def test_contact_sheet_of_tiny_renders_is_readable(tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_text("name,rx,ry,rz\nreach,-0.3,0.1,0.35\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(out), "--resolution", "16x12")
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert Image.open(out / "reach.png").size == (16, 12)
    w, h = Image.open(out / "contact_sheet.png").size
    assert w >= 160 and h >= 120  # the tile scaled up, its label under it


def test_the_contact_sheet_of_many_tasks_has_pages_of_readable_tiles(tmp_path):
    """Tiles at the render's size made a sheet of about 1 GB for 1,000 tasks of 640x480
    (10 GB for 10,000); then, within 8192 pixels, one sheet of 10,000 tasks had tiles 70
    pixels wide. Now a page holds TILES_PER_SHEET tasks, its tiles at least
    MIN_TILE_WIDTH wide, and a later, smaller run removes the pages it does not fill."""
    batch_module, batch_tasks = _addon_modules()
    per_page = batch_module.TILES_PER_SHEET

    def tasks(count: int) -> list:
        return [batch_tasks.Task(i, f"t{i}", f"t{i}", {"name": f"t{i}"}) for i in range(count)]

    paths = batch_module.contact_sheets(tmp_path, tasks(2 * per_page + 7), {}, (64, 48))
    assert [p.name for p in paths] == ["contact_sheet.png", "contact_sheet_2.png", "contact_sheet_3.png"]
    columns = math.ceil(math.sqrt(per_page * 4 / 3))
    for path in paths[:2]:
        w, _ = Image.open(path).size
        assert w == columns * batch_module.MIN_TILE_WIDTH, (path.name, w)
    w, _ = Image.open(paths[2]).size  # 7 tasks: 4 columns
    assert w == math.ceil(math.sqrt(7 * 4 / 3)) * batch_module.MIN_TILE_WIDTH, w
    # A run of fewer tasks leaves no page of the earlier one behind.
    again = batch_module.contact_sheets(tmp_path, tasks(per_page), {}, (64, 48))
    assert [p.name for p in again] == ["contact_sheet.png"]
    assert sorted(p.name for p in tmp_path.glob("contact_sheet*")) == ["contact_sheet.png"]
    # Large renders still make a page no wider than MAX_SHEET_WIDTH.
    big = tmp_path / "big"
    big.mkdir()
    (page,) = batch_module.contact_sheets(big, tasks(per_page), {}, (1920, 1080))
    assert Image.open(page).size[0] <= batch_module.MAX_SHEET_WIDTH
    # And no task's files take a page's name.
    assert batch_tasks._reserved("contact_sheet_2") and batch_tasks._reserved("Contact_Sheet_12")
    assert not batch_tasks._reserved("contact_sheet_2b")


def test_no_stale_outputs_after_resume_or_overwrite(tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_text("name,rx,ry,rz\na,-0.3,0.1,0.35\nb,-0.25,0.2,0.3\n")
    out = tmp_path / "out"
    common = ("--tasks", str(tasks), "--out", str(out), "--resolution", "32x24")
    assert batch(tmp_path, *common, "--gltf").returncode == 0
    assert {p.name for p in out.glob("*.glb")} == {"a.glb", "b.glb"}
    # The settings changed: both tasks are redone, and the .glb files are not written.
    proc = batch(tmp_path, *common, "--resume")
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert list(out.glob("*.glb")) == [] and {p.name for p in out.glob("?.png")} == {"a.png", "b.png"}
    # Redone with one task: the other's files go with the old run.
    tasks.write_text("name,rx,ry,rz\na,-0.3,0.1,0.35\n")
    proc = batch(tmp_path, *common, "--overwrite")
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert {p.name for p in out.glob("?.png")} == {"a.png"}
    assert [r["task"] for r in summary(out)] == ["a"]


def test_cabin_tasks_csv_as_shipped(tmp_path):
    out = tmp_path / "out"
    proc = batch(
        tmp_path,
        "--tasks",
        str(CABIN_TASKS),
        "--scene",
        str(CABIN),
        "--out",
        str(out),
        "--resolution",
        SIZE,
        "--workers",
        "2",
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = summary(out)
    assert len(rows) == 7 and all(r["status"] == "converged" for r in rows), [
        (r["task"], r["status"]) for r in rows
    ]
    keep(out, "cabin")


# --- arguments and the output folder ------------------------------------------------------


def test_non_empty_out_is_refused_and_untouched(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    proc = batch(tmp_path, "--tasks", str(PAPER), "--out", str(out))
    assert proc.returncode == 2
    assert "--resume" in proc.stderr and "--overwrite" in proc.stderr
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == before


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--resolution", "big"], "--resolution"),
        (["--workers", "0"], "--workers"),
        (["--resume", "--overwrite"], "not allowed with"),
        (["--scene", "nowhere.glb"], "no such scene"),
        (["--render", "eevee"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, extra, message):
    proc = batch(
        tmp_path, "--tasks", str(PAPER), "--out", str(tmp_path / "out"), *extra
    )
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


def test_bad_header_exit_2(tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_text("name,rx,ry,rz,elbow\na,0,0,0,1\n")
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2 and "elbow" in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("table", "args", "says"),
    [
        ("name,rx,ry,rz,lx,ly,lz\n", (), "no tasks"),
        ("name\na\nb\n", (), "no target columns"),
        ('name,rx,ry,rz\nok,-0.3,0.1,0.35\n"open,-0.3,0.1,0.35\nlast,0,0,0\n', (), "line 3: unexpected end of data (a quote left open?)"),
        ("name,rx,ry,rz,\na,0,0,0\n", (), "column 5 of the header has no name"),
        ("name,rx,ry,rz\na,-0.3,0.1,0.35\n", ("--resolution", "9000x10"), "from 1 to 8192"),
    ],
)
def test_tables_and_sizes_that_cannot_run_exit_2(tmp_path, table, args, says):
    tasks = tmp_path / "t.csv"
    tasks.write_text(table)
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(tmp_path / "out"), *args)
    assert proc.returncode == 2 and says in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()


# --- interruption and --resume ----------------------------------------------------------------


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def _records(out: Path) -> list[Path]:
    folder = out / ".reachpose-batch" / "records"
    return sorted(folder.glob("*.json")) if folder.is_dir() else []


def _wait_for_records(out: Path, n: int, proc, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while len(_records(out)) < n:
        assert proc.poll() is None, "the batch ended before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.05)


def test_resume_after_killed_worker_and_killed_batch(tmp_path):
    # 12 reachable tasks: the paper's sets, shifted a little.
    tasks = tmp_path / "tasks.csv"
    with open(PAPER, newline="") as f:
        base = list(csv.DictReader(f))
    lines = ["name,rx,ry,rz,lx,ly,lz"]
    for k in range(4):
        for r in base:
            values = [
                float(r[c]) + 0.01 * k for c in ("rx", "ry", "rz", "lx", "ly", "lz")
            ]
            lines.append(",".join([f"{r['name']}_{k}"] + [f"{v:.4f}" for v in values]))
    tasks.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    args = [
        sys.executable,
        str(BATCH),
        "--tasks",
        str(tasks),
        "--out",
        str(out),
        "--resolution",
        SIZE,
        "--workers",
        "2",
        "--gltf",
    ]
    proc = subprocess.Popen(
        args,
        env=_env(tmp_path),
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        # 1. A worker dies mid-batch: its task fails, a new worker takes over the rest.
        _wait_for_records(out, 2, proc)
        workers = _children(proc.pid)
        assert workers, "no worker processes"
        os.kill(workers[0], signal.SIGKILL)
        # 2. Then the whole batch is killed, workers and all.
        _wait_for_records(out, 5, proc)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    # Killed before its end, the batch wrote no summary (an "or all 12 rows" here could
    # not fail).
    assert not (out / "summary.csv").exists()

    import json

    done, failed = {}, []
    for path in _records(out):
        record = json.loads(path.read_text())
        if record["status"] in ANSWERED:
            done[record["task"]] = {
                f: (out / f).stat().st_mtime_ns for f in record["files"].values()
            }
        elif record["status"] == "failed":
            failed.append(record["message"])
    assert 2 <= len(done) < 12, done
    # The task the killed worker had in hand is failed, saying why (and --resume redoes it).
    assert any("worker process ended (exit code -9) during this task" in m for m in failed), failed
    # Finished outputs are whole files (each was written under a temporary name, then renamed).
    for files in done.values():
        for name in files:
            if name.endswith(".png"):
                Image.open(out / name).load()

    resumed = subprocess.run(
        args + ["--resume"],
        check=False,
        capture_output=True,
        text=True,
        timeout=240,
        env=_env(tmp_path),
        cwd=tmp_path,
    )
    assert resumed.returncode == 0, resumed.stderr[-4000:]
    assert f"{len(done)} of 12 tasks already complete" in resumed.stderr
    rows = summary(out)
    assert [r["task"] for r in rows] == [line.split(",")[0] for line in lines[1:]]
    assert all(r["status"] == "converged" for r in rows)
    for task, files in done.items():  # not redone
        assert {f: (out / f).stat().st_mtime_ns for f in files} == files, task
    for r in rows:
        Image.open(out / r["png"]).load()
        assert (out / r["gltf"]).stat().st_size > 1000
    leftovers = [
        p
        for p in out.rglob("*")
        if ".tmp" in p.name or (p.parent.name == "tmp" and p.is_file())
    ]
    assert leftovers == []
    # The killed workers' Blender temp folders went with the run's own temp folder.
    assert list((out / ".reachpose-batch" / "tmp").iterdir()) == []
    assert list((tmp_path / "temp").glob("blender_*")) == []

    # A second --resume has nothing left to do.
    again = subprocess.run(
        args + ["--resume"],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(tmp_path),
        cwd=tmp_path,
    )
    assert again.returncode == 0 and "12 of 12 tasks already complete" in again.stderr


# A scene script whose renders misbehave on cue: the render_pre handler sleeps (SLOW_RENDER
# seconds) or ends the worker process on every other render (CRASH_EVERY_OTHER, a
# counter file the workers share).
MISBEHAVING_SCENE = """
import os, time
from pathlib import Path
import bpy

def misbehave(*_args):
    if os.environ.get("SLOW_RENDER"):
        time.sleep(float(os.environ["SLOW_RENDER"]))
    if os.environ.get("CRASH_EVERY_OTHER"):
        counter = Path(os.environ["CRASH_EVERY_OTHER"])
        count = int(counter.read_text()) if counter.exists() else 0
        counter.write_text(str(count + 1))
        if count % 2 == 0:
            os._exit(3)

bpy.app.handlers.render_pre.append(misbehave)
"""


def _misbehaving_batch(tmp_path: Path, count: int, env: dict, *extra: str) -> subprocess.CompletedProcess:
    scene = tmp_path / "misbehaving.py"
    scene.write_text(MISBEHAVING_SCENE)
    rows = "".join(f"t{k},-0.25,0.25,{0.40 + 0.01 * k:.2f},,,\n" for k in range(count))
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\n" + rows)
    return subprocess.run(
        [sys.executable, str(BATCH), "--tasks", str(tasks), "--out", str(tmp_path / "out"),
         "--scene", str(scene), "--resolution", "32x24", *extra],
        check=False, capture_output=True, text=True, timeout=240, env={**_env(tmp_path), **env}, cwd=tmp_path,
    )


def test_a_task_over_the_timeout_fails_and_the_batch_goes_on(tmp_path):
    """A task that hangs (a render that never ends) held the batch for ever; with
    --task-timeout its worker is stopped, the task fails saying so, and the next task
    runs on a new worker."""
    proc = _misbehaving_batch(tmp_path, 2, {"SLOW_RENDER": "600"}, "--task-timeout", "1.5")
    assert proc.returncode == 1, proc.stderr[-3000:]
    rows = summary(tmp_path / "out")
    assert [r["status"] for r in rows] == ["failed", "failed"], rows
    assert all("took longer than --task-timeout 1.5 s" in r["message"] for r in rows), rows
    # Without the slow renders the same limit stops nothing.
    shutil.rmtree(tmp_path / "out")
    proc = _misbehaving_batch(tmp_path, 2, {}, "--task-timeout", "60")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert [r["status"] for r in summary(tmp_path / "out")] == ["converged", "converged"]


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "soon"])
def test_a_task_timeout_that_is_no_positive_number_is_refused(tmp_path, value):
    tasks = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\nfront,{FRONT}\n")
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(tmp_path / "out"), "--task-timeout", value)
    assert proc.returncode == 2 and "--task-timeout" in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "out").exists()


def test_workers_that_die_now_and_then_do_not_stop_a_long_batch(tmp_path):
    """The worker deaths that end a batch were counted over the whole run, so three
    crashes in a batch of any length failed the rest of its tasks; now it takes that
    many in a row. Here every other render ends its worker: half the tasks fail with
    their worker, the others are answered."""
    counter = tmp_path / "renders"
    proc = _misbehaving_batch(tmp_path, 8, {"CRASH_EVERY_OTHER": str(counter)})
    assert proc.returncode == 1, proc.stderr[-3000:]
    rows = summary(tmp_path / "out")
    statuses = [r["status"] for r in rows]
    assert statuses == ["failed", "converged"] * 4, statuses
    assert all("worker process ended (exit code 3) during this task" in r["message"] for r in rows[::2]), rows
    assert "keep dying" not in proc.stderr


# --- other scenes: a scene script with its cameras, a .blend with its own human ----------------


def test_scene_script_and_camera(tmp_path):
    out = tmp_path / "out"
    tasks = tmp_path / "t.csv"
    tasks.write_text(
        "name,right_target,left_target\ngrip,wheel_2,wheel_10\nradio,radio,\n"
    )
    proc = batch(
        tmp_path,
        "--tasks",
        str(tasks),
        "--scene",
        str(HERE / "cabin_scene.py"),
        "--camera",
        "side",
        "--out",
        str(out),
        "--resolution",
        SIZE,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert [r["status"] for r in summary(out)] == ["converged", "converged"]
    bad = batch(
        tmp_path,
        "--tasks",
        str(tasks),
        "--scene",
        str(HERE / "cabin_scene.py"),
        "--camera",
        "nope",
        "--out",
        str(tmp_path / "out2"),
        "--resolution",
        SIZE,
    )
    # A run-level error, found once by the first worker: exit 2, one message, nothing written.
    assert bad.returncode == 2 and "no camera object" in bad.stderr, bad.stderr[-3000:]
    assert "'nope'" in bad.stderr and bad.stderr.count("no camera object") == 1
    assert not (tmp_path / "out2").exists()


def test_blend_with_its_own_moved_human(tmp_path):
    blend = tmp_path / "scene.blend"
    script = tmp_path / "make.py"
    script.write_text(
        "import math, sys, bpy\n"
        f"sys.path.insert(0, {str(REPO)!r})\n"
        "bpy.ops.wm.read_factory_settings(use_empty=True)\n"
        "import addon\naddon.register()\n"
        "bpy.ops.reachpose.add_human(model='f05')\n"
        "rig = bpy.context.view_layer.objects.active\n"
        "rig.location = (1.0, 2.0, 1.0)\nrig.rotation_euler = (0.0, 0.0, math.radians(30))\n"
        f"bpy.ops.wm.save_as_mainfile(filepath={str(blend)!r})\n"
    )
    made = subprocess.run(
        [sys.executable, str(script)],
        check=False,
        capture_output=True,
        text=True,
        env=_env(tmp_path),
        cwd=tmp_path,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr[-3000:]
    out = tmp_path / "out"
    proc = batch(
        tmp_path,
        "--tasks",
        str(PAPER),
        "--scene",
        str(blend),
        "--out",
        str(out),
        "--resolution",
        SIZE,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    model = reachpose.Model.builtin("f05")  # the .blend's human, not a new m50
    assert {r["model"] for r in summary(out)} == {"f05"}
    for r in summary(out):
        sol = model.solve(right=target_of(r, "right"), left=target_of(r, "left"))
        assert np.abs(q_of(r, model) - sol.q).max() < 1e-9
        assert_not_blank(out / r["png"])
    # A different --model is refused (the scene's human is what gets posed).
    refused = batch(
        tmp_path, "--tasks", str(PAPER), "--scene", str(blend), "--model", "m95",
        "--out", str(tmp_path / "out2"), "--resolution", SIZE,
    )
    assert refused.returncode == 2 and "--model m95" in refused.stderr and "'f05'" in refused.stderr
    assert not (tmp_path / "out2").exists()


# --- audit fixes ------------------------------------------------------------------------------

FRONT = "-0.25,0.25,0.45,,,"  # a reachable right-hand target (name,rx,ry,rz,lx,ly,lz rows)


def _table(tmp: Path, text: str, name: str = "t.csv") -> Path:
    path = tmp / name
    path.write_text(text, encoding="utf-8")
    return path


def test_long_names_get_bounded_distinct_file_names(tmp_path):
    long_a, long_b = "L" * 249 + "a", "L" * 249 + "b"
    tasks = _table(
        tmp_path,
        "name,rx,ry,rz,lx,ly,lz\n"
        f"{long_a},{FRONT}\n{long_b},-0.25,0.3,0.45,,,\nlast,{FRONT}\n",
    )
    out = tmp_path / "out"
    proc = batch(
        tmp_path, "--tasks", str(tasks), "--out", str(out), "--resolution", "32x24",
        "--gltf",
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = summary(out)
    assert [r["task"] for r in rows] == [long_a, long_b, "last"]
    assert all(r["status"] == "converged" for r in rows), rows
    files = [r["png"] for r in rows] + [r["gltf"] for r in rows]
    assert len(set(files)) == 6
    for f in files:
        assert len(f.encode()) < 120 and (out / f).is_file(), f


def _seat_scene(tmp: Path, scale, name: str = "seat_scene.py") -> Path:
    """A scene script: a seat empty at (1, 2, 0.5) turned 90 degrees about z with the
    given scale, and a `cup` empty at model-frame (-0.25, 0.3, 0.45) from an unscaled seat."""
    return _table(
        tmp,
        "import math, bpy\n"
        "from mathutils import Matrix, Vector\n"
        "seat = bpy.data.objects.new('seat', None)\n"
        "bpy.context.scene.collection.objects.link(seat)\n"
        "seat.location = (1.0, 2.0, 0.5)\n"
        "seat.rotation_euler = (0.0, 0.0, math.radians(90))\n"
        f"seat.scale = {tuple(scale)!r}\n"
        "cup = bpy.data.objects.new('cup', None)\n"
        "bpy.context.scene.collection.objects.link(cup)\n"
        "# model (x left, y up, z forward) -> Blender rig space (x, -z, y)\n"
        "local = Vector((-0.25, -0.45, 0.3))\n"
        "cup.location = Vector((1.0, 2.0, 0.5)) + Matrix.Rotation(math.radians(90), 3, 'Z') @ local\n",
        name,
    )


def test_seat_scale_does_not_scale_the_human(tmp_path):
    tasks = _table(tmp_path, "name,right_target\ncup,cup\n")
    out = tmp_path / "out"
    proc = batch(
        tmp_path, "--tasks", str(tasks), "--scene", str(_seat_scene(tmp_path, (2, 2, 0.5))),
        "--out", str(out), "--resolution", "32x24",
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    (row,) = summary(out)
    assert row["status"] == "converged", row
    assert np.abs(target_of(row, "right") - [-0.25, 0.3, 0.45]).max() < 1e-5, row
    assert float(row["miss_right_m"]) < 1e-4


def test_a_nearly_orthogonal_seat_places_the_human_by_a_rotation():
    """A seat orthogonal only to 1e-4 (a file's single-precision matrix) placed the rig
    by its columns as they were, a slight shear of the human; pose-scene takes the
    nearest rotation, and so does the batch now."""
    code = f"""
import sys, json
import numpy as np
import bpy  # mathutils
sys.path.insert(0, {str(REPO / "addon")!r})
import batch_worker
rng = np.random.default_rng(5)
worst, moved = 0.0, 0.0
for _ in range(50):
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rotation *= np.sign(np.linalg.det(rotation))
    seat = np.eye(4)
    seat[:3, :3] = (rotation + rng.uniform(-4e-5, 4e-5, (3, 3))) * 2.5
    seat[:3, 3] = rng.normal(size=3)
    placed = np.array(batch_worker.seat_placement(seat.tolist()))
    r = placed[:3, :3]
    worst = max(worst, float(np.abs(r.T @ r - np.eye(3)).max()), abs(float(np.linalg.det(r)) - 1.0))
    moved = max(moved, float(np.abs(r - rotation).max()), float(np.abs(placed[:3, 3] - seat[:3, 3]).max()))
print(json.dumps([worst, moved]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    worst, moved = json.loads(proc.stdout.strip().splitlines()[-1])
    assert worst < 1e-6, worst  # Blender's matrices are single precision
    assert moved < 1e-4, moved  # and it is the seat's own orientation and position


def test_mirrored_seat_is_refused(tmp_path):
    tasks = _table(tmp_path, "name,right_target\ncup,cup\n")
    out = tmp_path / "out"
    proc = batch(
        tmp_path, "--tasks", str(tasks), "--scene", str(_seat_scene(tmp_path, (-1, 1, 1))),
        "--out", str(out), "--resolution", "32x24",
    )
    assert proc.returncode == 2 and "sheared or mirrored" in proc.stderr, proc.stderr
    assert not out.exists()


CLI = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")).resolve() / "release" / "reachpose"


@pytest.mark.parametrize("made_by", ["pose-scene", "solve", "add-on"])
def test_a_scene_that_holds_a_posed_human_is_refused(tmp_path, made_by):
    """A glTF the engine posed a human into (pose-scene) or wrote one to (solve --gltf),
    or the add-on exported, imports as a plain armature and mesh: the batch added its own
    human beside it, two bodies in every render. Refused as pose-scene refuses a scene it
    posed before."""
    scene = tmp_path / "posed.glb"
    if made_by == "pose-scene":
        command = [str(CLI), "pose-scene", "--scene", str(CABIN), "--out", str(scene)]
    elif made_by == "solve":
        command = [str(CLI), "solve", "--right", "-0.3,0.1,0.35", "--gltf", str(scene)]
    else:
        code = (
            f"import sys, bpy; sys.path.insert(0, {str(REPO / 'tests' / 'blender')!r}); import session; "
            f"session.start_from_source(); session.add_human(); "
            f"assert bpy.ops.reachpose.export_gltf(filepath={str(scene)!r}) == {{'FINISHED'}}"
        )
        command = [sys.executable, "-c", code]
    subprocess.run(command, check=True, capture_output=True, env=_env(tmp_path))
    tasks = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\nfront,{FRONT}\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(scene), "--out", str(out), "--resolution", "32x24")
    assert proc.returncode == 2, proc.stderr[-3000:]
    root = "Human" if made_by == "add-on" else "reachpose_root"
    assert "already holds a human" in proc.stderr and repr(root) in proc.stderr, proc.stderr
    assert not out.exists()


def test_resume_removes_the_temporaries_of_a_run_killed_while_writing(tmp_path):
    """A batch killed while it replaced a record or summary.csv (write, then rename) left
    the temporary, which --resume kept (seen once in test_resume_after_killed_worker_and_killed_batch)."""
    tasks = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\nfront,{FRONT}\n")
    out = tmp_path / "out"
    args = ["--tasks", str(tasks), "--out", str(out), "--resolution", "32x24"]
    assert batch(tmp_path, *args).returncode == 0
    stale = [out / ".summary.csv.tmp-4242", out / ".reachpose-batch" / "records" / ".front.json.tmp-4243"]
    for path in stale:
        path.write_text("half", encoding="utf-8")
    kept = out / ".notes.tmp-kept"  # not a name the batch writes: left alone
    kept.write_text("mine", encoding="utf-8")
    assert batch(tmp_path, *args, "--resume").returncode == 0
    assert not any(path.exists() for path in stale)
    assert kept.read_text(encoding="utf-8") == "mine"


def test_task_named_config_keeps_the_runs_config(tmp_path):
    tasks = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\nconfig,{FRONT}\nother,{FRONT}\n")
    args = ["--tasks", str(tasks), "--out", str(tmp_path / "out"), "--resolution", "32x24"]
    assert batch(tmp_path, *args).returncode == 0
    for _ in range(2):  # the second --resume read the config the first one wrote
        again = batch(tmp_path, *args, "--resume")
        assert again.returncode == 0, again.stderr[-3000:]
        assert "2 of 2 tasks already complete" in again.stderr, again.stderr[-3000:]


def test_resume_keeps_finished_tasks_after_rows_move(tmp_path):
    out = tmp_path / "out"
    first = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\na,{FRONT}\nb,-0.25,0.3,0.45,,,\n")
    args = ["--out", str(out), "--resolution", "32x24"]
    assert batch(tmp_path, "--tasks", str(first), *args).returncode == 0
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("[ab].png")}
    assert len(before) == 2
    moved = _table(
        tmp_path,
        f"name,rx,ry,rz,lx,ly,lz\nnew,-0.2,0.3,0.45,,,\nb,-0.25,0.3,0.45,,,\na,{FRONT}\n",
        "moved.csv",
    )
    proc = batch(tmp_path, "--tasks", str(moved), *args, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "2 of 3 tasks already complete" in proc.stderr, proc.stderr[-3000:]
    assert {n: (out / n).stat().st_mtime_ns for n in before} == before
    assert [r["task"] for r in summary(out)] == ["new", "b", "a"]


@pytest.mark.parametrize("kind", ["raises", "corrupt"])
def test_scene_that_does_not_load_is_a_run_error(tmp_path, kind):
    if kind == "raises":
        scene = _table(tmp_path, "import bpy\n\nraise RuntimeError('the scene script broke')\n", "s.py")
        message = "s.py line 3: RuntimeError: the scene script broke"  # where, as the log is gone
    else:
        scene = tmp_path / "s.blend"
        scene.write_bytes(b"BLENDER-v500 not really a blend file" * 10)
        message = "scene setup failed"
    tasks = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\na,{FRONT}\nb,{FRONT}\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(scene), "--out", str(out))
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert proc.stderr.count(message) == 1, proc.stderr[-3000:]
    assert not out.exists()
    # Nor is an existing folder touched (the old state stays for a later --resume).
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    proc = batch(
        tmp_path, "--tasks", str(tasks), "--scene", str(scene), "--out", str(out), "--overwrite"
    )
    assert proc.returncode == 2 and [p.name for p in out.iterdir()] == ["keep.txt"]


def test_tasks_file_not_utf8_exit_2(tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_bytes(b"name,rx,ry,rz\nt\xe9st,-0.25,0.25,0.45\n")
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "not UTF-8" in proc.stderr and "line 2" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "out").exists()


def test_summary_messages_are_one_line(tmp_path):
    batch_module, batch_tasks = _addon_modules()
    task = batch_tasks.Task(0, "a", "a", {"name": "a"})
    record = {"status": "failed", "message": "first\nsecond\r\nthird\u2028fourth"}
    batch_module.write_summary(tmp_path, [task], {0: record})
    text = (tmp_path / "summary.csv").read_text()
    assert len(text.splitlines()) == 2, text
    assert summary(tmp_path)[0]["message"] == "first second third fourth"


def _read(tmp: Path, text: str):
    _, batch_tasks = _addon_modules()
    return batch_tasks, batch_tasks.read_tasks(_table(tmp, text))


def test_numbers_are_plain_decimals(tmp_path):
    bad = ["-0_2", "nan", "inf", "0x1p-2", "\u0661", "1e", "."]
    good = ["-0.25", "+.5", "2.", "2.5e-1", "1E+0"]
    rows = "".join(f"b{i},-0.25,{c},0.45\n" for i, c in enumerate(bad))
    rows += "".join(f"g{i},{c},0.25,0.45\n" for i, c in enumerate(good))
    _, tasks = _read(tmp_path, "name,rx,ry,rz\n" + rows)
    for i, (task, cell) in enumerate(zip(tasks, bad)):
        assert task.error and f"line {i + 2}, column ry" in task.error and "not a number" in task.error, (
            cell, task.error)
    for task, cell in zip(tasks[len(bad):], good):
        assert task.error is None and task.coords["right_hand"][0] == float(cell), (cell, task.error)


def test_a_repeated_name_never_takes_another_tasks_file_name(tmp_path):
    """'x', 'x', 'x__line3': the repeat's files went under x__line3, the third task's own
    stem, so a --resume deleted a finished task's outputs."""
    _, tasks = _read(tmp_path, "name,rx,ry,rz\nx,0,0,0\nx,0,0,0\nx__line3,0,0,0\nx__line3_,0,0,0\n")
    stems = [t.stem for t in tasks]
    assert len(set(stems)) == len(stems), stems
    assert tasks[1].error and "repeats" in tasks[1].error
    assert tasks[2].error is None and tasks[2].stem == "x__line3"
    # A refused row's record is its own too: one refused for its cells and a good one of
    # its name shared a stem (and --resume read the good one's answer as the refused
    # row's), and so did a nameless row on line 2 and a task named row_2.
    _, tasks = _read(tmp_path, "name,rx,ry,rz\n,0,0,0\ny,0,0,0,9\ny,0,0,0\nrow_2,0,0,0\n")
    stems = [t.stem for t in tasks]
    assert len(set(stems)) == len(stems), stems
    # ...and the refused rows claim no name: the good 'y' and 'row_2' are answered.
    assert [bool(t.error) for t in tasks] == [True, True, False, False], [t.error for t in tasks]


def test_line_breaks_are_the_csv_modules(tmp_path):
    _, tasks = _read(
        tmp_path,
        "name,rx,ry,rz\r\n"
        "a\u2028b,-0.25,0.25,0.45\r\n"
        '"two\nlines",-0.25,0.25,0.45\n'
        "\n"
        "bad,-0.25,x,0.45\n",
    )
    assert [t.name for t in tasks] == ["a\u2028b", "two\nlines", "bad"]
    assert tasks[0].error is None and tasks[1].error is None
    assert tasks[2].error.startswith("line 6,"), tasks[2].error


def test_non_latin_names_get_their_own_files_and_labels(tmp_path):
    tasks = _table(tmp_path, f"name,rx,ry,rz,lx,ly,lz\n日本,{FRONT}\n中国,{FRONT}\na b,{FRONT}\na_b,{FRONT}\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(out), "--resolution", "32x24")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = summary(out)
    assert all(r["status"] == "converged" for r in rows), rows
    pngs = [r["png"] for r in rows]
    assert len(set(pngs)) == 4 and pngs[:2] == ["日本.png", "中国.png"] and pngs[3] == "a_b.png"
    # The contact sheet's labels: a font with those glyphs, not empty boxes.
    batch_module, _ = _addon_modules()
    fonts = batch_module.LabelFonts(16)
    font, text = fonts.pick("日本")
    assert text == "日本"
    missing = font.getmask("\U0010fffd")
    assert all((font.getmask(c).size, bytes(font.getmask(c))) != (missing.size, bytes(missing)) for c in text)


def test_default_camera_frames_raised_hands_and_targets(tmp_path):
    tasks = _table(
        tmp_path,
        "name,rx,ry,rz,lx,ly,lz\n"
        "up_both,-0.15,0.9,0.1,0.15,0.9,0.1\nforward_far,-0.15,0.3,0.85,0.15,0.3,0.85\n",
    )
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(out), "--resolution", "80x60")
    assert proc.returncode == 0, proc.stderr[-3000:]
    for r in summary(out):
        pixels = image(out / r["png"])
        background = pixels[pixels.shape[0] // 2, 1]
        figure = np.abs(pixels - background).sum(axis=2) > 30
        assert figure.sum() > 200, r["task"]
        edges = figure[0].sum() + figure[-1].sum() + figure[:, 0].sum() + figure[:, -1].sum()
        assert edges == 0, f"{r['task']}: the figure or a target touches the frame's edge"


def test_target_names_are_the_scenes_own_objects(tmp_path):
    tasks = _table(
        tmp_path,
        "name,right_target,left_target,lx,ly,lz\n"
        "a,,,0.3,0.3,0.4\nb,Human.target.left_hand,,,,\nc,reachpose_batch.target.left_hand,,,,\n",
    )
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--out", str(out), "--resolution", "32x24")
    assert proc.returncode == 1, proc.stderr[-3000:]
    rows = {r["task"]: r for r in summary(out)}
    assert rows["a"]["status"] == "converged"
    for name in ("b", "c"):
        assert rows[name]["status"] == "failed", rows[name]
        assert "among the scene's own objects" in rows[name]["message"]


def _answers(tmp: Path, tasks: Path, scene: Path, returncode: int, *extra: str) -> dict[str, dict[str, str]]:
    """A batch of `tasks` in `scene` at 32x24 into tmp/out, which must exit `returncode`:
    its summary rows by task name."""
    out = tmp / "out"
    proc = batch(tmp, "--tasks", str(tasks), "--scene", str(scene), "--out", str(out), "--resolution", "32x24", *extra)
    assert proc.returncode == returncode, proc.stderr[-3000:]
    return {r["task"]: r for r in summary(out)}


def test_a_target_object_blender_does_not_evaluate_is_a_failed_task(tmp_path):
    """A scene object disabled in viewports (or in an excluded collection) has no up-to-date
    world position: a scene script's grip there was read at the world origin and its task
    answered 'unreachable' for the wrong point. Now that task fails naming it; the same grip
    enabled is reached."""
    script = tmp_path / "grips.py"
    script.write_text(
        "import bpy\n"
        "scene = bpy.context.scene\n"
        "helpers = bpy.data.collections.new('Helpers')\n"
        "scene.collection.children.link(helpers)\n"
        "for name in ('grip_on', 'grip_off'):\n"
        "    grip = bpy.data.objects.new(name, None)\n"
        "    helpers.objects.link(grip)\n"
        "    grip.location = (-0.3, -0.4, 1.0)\n"
        "bpy.data.objects['grip_off'].hide_viewport = True\n"
    )
    tasks = _table(tmp_path, "name,right_target,left_target\non,grip_on,\noff,grip_off,\n")
    rows = _answers(tmp_path, tasks, script, 1)
    assert rows["on"]["status"] == "converged", rows["on"]
    assert rows["off"]["status"] == "failed", rows["off"]
    assert "'grip_off' is not evaluated" in rows["off"]["message"], rows["off"]["message"]


def test_a_held_target_empty_fails_its_task(tmp_path):
    """A scene's own human whose right empty a Copy Location constraint holds: the batch
    moved the empty, the constraint put it back, and the task was 'converged' at the
    constraint's point. Now the task fails naming the empty; a left-hand task still runs.
"""
    script = tmp_path / "held.py"
    script.write_text(
        "import bpy\n"
        "bpy.ops.reachpose.add_human(model='m50')\n"
        "rig = bpy.context.view_layer.objects.active\n"
        "anchor = bpy.data.objects.new('anchor', None)\n"
        "bpy.context.scene.collection.objects.link(anchor)\n"
        "anchor.location = (-0.4, -0.3, 1.2)\n"
        "rig.reachpose.target_right.constraints.new('COPY_LOCATION').target = anchor\n"
    )
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\nright," + FRONT + "\nleft,,,,0.25,0.25,0.45\n")
    rows = _answers(tmp_path, tasks, script, 1)
    assert rows["right"]["status"] == "failed", rows["right"]
    assert "Human.target.right_hand" in rows["right"]["message"] and "constraints" in rows["right"]["message"]
    assert rows["left"]["status"] == "converged", rows["left"]


def test_a_seat_in_another_scene_of_the_file_seats_no_one(tmp_path):
    """The seat is the rendered scene's: one in another scene of the file seated the human
    at (5, 5, 5), where the rendered scene has no seat."""
    script = tmp_path / "elsewhere.py"
    script.write_text(
        "import bpy\n"
        "other = bpy.data.scenes.new('Other')\n"
        "seat = bpy.data.objects.new('seat', None)\n"
        "other.collection.objects.link(seat)\n"
        "seat.location = (5.0, 5.0, 5.0)\n"
    )
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\nreach," + FRONT + "\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(script), "--out", str(out),
                 "--resolution", "32x24", "--gltf")
    assert proc.returncode == 0, proc.stderr[-3000:]
    import pygltflib

    gltf = pygltflib.GLTF2().load(str(out / "reach.glb"))
    # Standing legs: nothing of the body is far forward (seated knees and feet are).
    body = next(n for n in gltf.nodes if n.name == "Human.body")
    forward = gltf.accessors[gltf.meshes[body.mesh].primitives[0].attributes.POSITION].max[2]
    assert forward < 0.35, forward


def test_a_worker_that_cannot_load_the_scene_leaves_the_queue_to_the_others(tmp_path):
    """A scene script that loads in the first worker only: the second's failure failed
    every task still queued (38 of 40), though the first worker was fine, or, when it came
    before the first worker was ready, the whole run (exit 2)."""
    claimed = tmp_path / "claimed"
    script = tmp_path / "once.py"
    script.write_text(
        "import os, time\n"
        "try:\n"
        f"    os.close(os.open({str(claimed)!r}, os.O_CREAT | os.O_EXCL))\n"
        "except FileExistsError:\n"
        "    raise RuntimeError('this process cannot load the scene')\n"
    )
    rows = "".join(f"t{k},-0.25,0.25,{0.3 + 0.002 * k:.3f},,,\n" for k in range(80))
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\n" + rows)
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(script), "--out", str(out),
                 "--resolution", "32x24", "--workers", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert [r["status"] for r in summary(out)] == ["converged"] * 80
    assert "this process cannot load the scene" in proc.stderr and "the other workers go on" in proc.stderr


def _glb(path: Path, document: dict) -> Path:
    """A .glb of a JSON document alone (no binary chunk)."""
    chunk = json.dumps(document).encode()
    chunk += b" " * (-len(chunk) % 4)
    header = b"glTF" + (2).to_bytes(4, "little") + (20 + len(chunk)).to_bytes(4, "little")
    path.write_bytes(header + len(chunk).to_bytes(4, "little") + b"JSON" + chunk)
    return path


def test_glb_target_names_are_the_files_own(tmp_path):
    """Blender renames a glTF scene's duplicate node names on import (dup, dup -> dup,
    dup.001, and the file's own dup.001 -> dup.002): a task naming 'dup.001' was given the
    second 'dup', and one naming 'dup' the first of two. Both now fail saying why; a
    unique name is reached."""
    nodes = [
        {"name": "dup", "translation": [-0.25, 0.9, -0.45]},
        {"name": "dup", "translation": [-0.2, 0.8, -0.4]},
        {"name": "dup.001", "translation": [-0.3, 0.85, -0.45]},
        {"name": "grip", "translation": [-0.25, 0.85, -0.45]},
    ]
    scene = _glb(tmp_path / "dups.glb", {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0, 1, 2, 3]}], "nodes": nodes,
    })
    tasks = _table(tmp_path, "name,right_target,left_target\ntwo,dup,\nrenamed,dup.001,\nunique,grip,\n")
    rows = _answers(tmp_path, tasks, scene, 1)
    assert rows["unique"]["status"] == "converged", rows["unique"]
    assert rows["two"]["status"] == "failed" and "2 nodes named 'dup'" in rows["two"]["message"], rows["two"]
    assert rows["renamed"]["status"] == "failed" and "may be another node" in rows["renamed"]["message"], rows["renamed"]


def test_a_scene_in_millimetres(tmp_path):
    """A scene of Unit Scale 0.001 (modelled in millimetres) seats a life-size human: the
    table's metres are reached, a named grip 1,000 units per metre away is, the misses are
    metres, and the render shows the human (it was 1.8 mm tall, out of sight)."""
    script = tmp_path / "mm.py"
    script.write_text(
        "import bpy\n"
        "bpy.context.scene.unit_settings.scale_length = 0.001\n"
        "seat = bpy.data.objects.new('seat', None)\n"
        "bpy.context.scene.collection.objects.link(seat)\n"
        "seat.location = (1000.0, 200.0, 500.0)\n"
        "grip = bpy.data.objects.new('grip', None)\n"
        "bpy.context.scene.collection.objects.link(grip)\n"
        # model (x, y, z) = (-0.25, 0.25, 0.45) m -> rig (x, -z, y), in millimetres from the seat
        "grip.location = (1000.0 - 250.0, 200.0 - 450.0, 500.0 + 250.0)\n"
    )
    tasks = _table(tmp_path, "name,rx,ry,rz,right_target\ntable,-0.25,0.3,0.4,\nnamed,,,,grip\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(script), "--out", str(out), "--resolution", SIZE)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {r["task"]: r for r in summary(out)}
    for name, target in (("table", [-0.25, 0.3, 0.4]), ("named", [-0.25, 0.25, 0.45])):
        row = rows[name]
        assert row["status"] == "converged", row
        assert np.abs(target_of(row, "right") - target).max() < 1e-6, (name, target_of(row, "right"))
        assert float(row["miss_right_m"]) < 1e-5, row
        assert_not_blank(out / row["png"])


def test_a_gltf_scenes_buffers_are_part_of_the_fingerprint(tmp_path):
    """--resume compared the .gltf's own bytes only: a changed .bin beside it (the cabin
    moved, same JSON) kept the old results."""
    batch_module, _ = _addon_modules()
    scene = tmp_path / "scene.gltf"
    scene.write_text(json.dumps({"asset": {"version": "2.0"}, "buffers": [{"uri": "scene%20data.bin", "byteLength": 4}]}))
    (tmp_path / "scene data.bin").write_bytes(b"\0\0\0\0")
    tasks = _table(tmp_path, "name,rx,ry,rz\nt," + FRONT[: FRONT.index(",,,")] + "\n")
    args = batch_module.parse_args(["--tasks", str(tasks), "--out", str(tmp_path / "out"), "--scene", str(scene)])
    before = batch_module.fingerprint(args)
    (tmp_path / "scene data.bin").write_bytes(b"\0\0\0\1")
    assert batch_module.fingerprint(args) != before
    # A .gltf that parses but is no glTF is the worker's to refuse (the driver crashed).
    for odd in ('{"buffers": null}', '[1, 2]', '{"images": [1]}'):
        scene.write_text(odd)
        assert batch_module.fingerprint(args)["scene"]["sha256"]


def test_the_fingerprint_holds_the_software(tmp_path):
    """--resume kept the answers of an older engine, add-on or Blender: the fingerprint
    held the settings and the scene only. Now each one's version is in it, and a digest
    of the files a rebuild changes without a new version (the native library, the
    add-on's own files)."""
    import importlib.metadata
    import tomllib

    copy = tmp_path / "addon"
    shutil.copytree(REPO / "addon", copy, ignore=shutil.ignore_patterns("__pycache__", "wheels"))
    held = {name: sys.modules.pop(name, None) for name in ("batch", "batch_tasks")}
    sys.path.insert(0, str(copy))
    try:
        import batch as batch_module
    finally:
        sys.path.remove(str(copy))
        for name, module in held.items():  # the other tests import the repository's own
            sys.modules.pop(name, None)
            if module is not None:
                sys.modules[name] = module
    assert Path(batch_module.__file__).parent == copy
    tasks = _table(tmp_path, "name,rx,ry,rz\nt," + FRONT[: FRONT.index(",,,")] + "\n")
    args = batch_module.parse_args(["--tasks", str(tasks), "--out", str(tmp_path / "out")])
    before = batch_module.fingerprint(args)["software"]
    manifest = tomllib.loads((copy / "blender_manifest.toml").read_text())
    assert before["reachpose"]["version"] == reachpose.__version__
    assert before["addon"]["version"] == manifest["version"]
    assert before["bpy"] == importlib.metadata.version("bpy")
    preset = copy / "presets" / "mixamo.json"
    preset.write_text(preset.read_text() + "\n")
    after = batch_module.fingerprint(args)["software"]
    assert after["addon"]["sha256"] != before["addon"]["sha256"]
    assert after["reachpose"] == before["reachpose"] and after["bpy"] == before["bpy"]


def test_an_interrupted_batch_says_once_what_it_did_not_run(tmp_path):
    """Ctrl-C: exit 130, the summary written for what was answered, one line for the tasks
    not run (there was a line per task, each ending in ': '), and --resume runs them."""
    rows = "".join(f"t{k},-0.25,0.25,{0.3 + 0.002 * k:.3f},,,\n" for k in range(60))
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\n" + rows)
    out = tmp_path / "out"
    args = [sys.executable, str(BATCH), "--tasks", str(tasks), "--out", str(out), "--resolution", "32x24"]
    proc = subprocess.Popen(
        args, env=_env(tmp_path), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True,
    )
    try:
        _wait_for_records(out, 3, proc)
        os.killpg(proc.pid, signal.SIGINT)  # as the terminal's Ctrl-C does, to the whole group
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, stderr[-3000:]
    lines = [line for line in stderr.splitlines() if "not run (interrupted)" in line]
    assert len(lines) == 1 and "--resume runs them" in lines[0], stderr[-3000:]
    assert not any(line.rstrip().endswith(":") for line in stderr.splitlines()), stderr[-3000:]
    resumed = subprocess.run(args + ["--resume"], check=False, capture_output=True, text=True,
                             env=_env(tmp_path), cwd=tmp_path, timeout=240)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert [r["status"] for r in summary(out)] == ["converged"] * 60


def test_locked_joints_start_every_task_from_the_scenes_posture(tmp_path):
    """With locked joints even a cold solve starts from the rig's stored posture (the locks
    hold its angles), and each task left its answer there for the next: answers depended
    on row order and on the worker split. Every task starts from the posture the scene
    was saved with, so each row is the engine's solve from it, in either row order."""
    blend = tmp_path / "locked.blend"
    saved = tmp_path / "saved.json"
    script = tmp_path / "make.py"
    script.write_text(
        "import json, sys, bpy\n"
        f"sys.path.insert(0, {str(REPO)!r}); sys.path.insert(0, {str(REPO / 'tests' / 'blender')!r})\n"
        "bpy.ops.wm.read_factory_settings(use_empty=True)\n"
        "import addon, session\naddon.register()\n"
        "bpy.ops.reachpose.add_human(model='m50')\n"
        "rig = bpy.context.view_layer.objects.active\n"
        "session.place_paper_set(rig, 3)\n"
        "assert bpy.ops.reachpose.solve() == {'FINISHED'}\n"  # a bent spine, then held
        "assert bpy.ops.reachpose.lock_dofs(group='SPINE', lock=True) == {'FINISHED'}\n"
        f"json.dump({{'q': list(rig['reachpose_q']), 'locked': [d.name for d in rig.reachpose.dofs if d.locked]}}, open({str(saved)!r}, 'w'))\n"
        f"bpy.ops.wm.save_as_mainfile(filepath={str(blend)!r})\n"
    )
    made = subprocess.run(
        [sys.executable, str(script)], check=False, capture_output=True, text=True,
        env=_env(tmp_path), cwd=tmp_path, timeout=120,
    )
    assert made.returncode == 0, made.stderr[-3000:]
    start = json.loads(saved.read_text())
    assert start["locked"] and np.abs(np.array(start["q"])).max() > 0.01
    lines = PAPER.read_text().splitlines()
    tables = {"forward": PAPER, "reversed": _table(tmp_path, "\n".join([lines[0], *reversed(lines[1:])]) + "\n")}
    model = reachpose.Model.builtin("m50")
    answers = {}
    for order, table in tables.items():
        out = tmp_path / f"out_{order}"
        proc = batch(tmp_path, "--tasks", str(table), "--scene", str(blend), "--out", str(out), "--resolution", SIZE)
        assert proc.returncode == 0, proc.stderr[-4000:]
        for r in summary(out):
            sol = model.solve(right=target_of(r, "right"), left=target_of(r, "left"), initial=start["q"], locked=start["locked"])
            assert np.abs(q_of(r, model) - sol.q).max() < 1e-9, (order, r["task"])
            answers.setdefault(r["task"], []).append(q_of(r, model))
    assert all(np.array_equal(a, b) for a, b in answers.values())


def test_a_posture_off_its_targets_says_so_in_the_summary(tmp_path):
    """A scene's own human whose forearm a Damped Track pulls after posing: the solve's
    Outcome says the posed hand is not where the solve put it, but the record took the
    status alone and an empty message, so summary.csv showed a plain 'converged'. Now the
    message says it is posed off its targets (the left hand, free of it, says nothing)."""
    script = tmp_path / "pulled.py"
    script.write_text(
        "import bpy\n"
        "bpy.ops.reachpose.add_human(model='m50')\n"
        "rig = bpy.context.view_layer.objects.active\n"
        "pull = bpy.data.objects.new('pull', None)\n"
        "bpy.context.scene.collection.objects.link(pull)\n"
        "pull.location = (-2.0, 0.0, 0.0)\n"
        "forearm = next(b for b in rig.pose.bones if b.name.startswith('forearm') and b.name.endswith('.R'))\n"
        "forearm.constraints.new('DAMPED_TRACK').target = pull\n"
    )
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\nright," + FRONT + "\nleft,,,,0.25,0.25,0.45\n")
    rows = _answers(tmp_path, tasks, script, 0)
    message = rows["right"]["message"]
    assert "posed off its targets" in message and "bone constraints: forearm" in message, rows["right"]
    assert rows["left"]["status"] == "converged" and rows["left"]["message"] == "", rows["left"]


def test_a_scene_human_that_poses_another_rig_is_refused(tmp_path):
    """A scene's own human with 'Pose another rig' set: its solve poses that armature and
    leaves the human's stored posture as it was, which the batch recorded, rendered and
    exported as every task's answer. Now the scene is refused (exit 2, nothing written)."""
    script = tmp_path / "retarget.py"
    script.write_text(
        "import bpy\n"
        "bpy.ops.reachpose.add_human(model='m50')\n"
        "rig = bpy.context.view_layer.objects.active\n"
        "other = bpy.data.objects.new('other_rig', bpy.data.armatures.new('other_rig'))\n"
        "bpy.context.scene.collection.objects.link(other)\n"
        "rig.reachpose.retarget_rig = other\n"
    )
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\nright," + FRONT + "\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(script), "--out", str(out), "--resolution", "32x24")
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "poses another rig" in proc.stderr and "'other_rig'" in proc.stderr, proc.stderr[-3000:]
    assert not out.exists()


def test_names_of_one_file_on_windows_or_macos_get_files_of_their_own(tmp_path):
    """'Reach' and 'reach' (or 'é' composed and decomposed) had stems of their own that a
    file system ignoring case or normalising Unicode takes for one file; and 'CON', 'nul'
    or 'com1.x' are Windows devices. Now the later of such names gets a hashed stem, and a
    device name one too."""
    decomposed = "e\u0301"
    text = f"name,rx,ry,rz\nReach,0,0,0\nreach,0,0,0\n\u00e9,0,0,0\n{decomposed},0,0,0\nCON,0,0,0\nnul,0,0,0\ncom1.x,0,0,0\nLpt9,0,0,0\nREACH,0,0,0\n"
    bt, tasks = _read(tmp_path, text)
    assert all(t.error is None for t in tasks), [t.error for t in tasks]
    keys = [bt.file_key(t.stem) for t in tasks]
    assert len(set(keys)) == len(keys), [t.stem for t in tasks]
    assert tasks[0].stem == "Reach" and tasks[1].stem.startswith("reach-")
    assert tasks[2].stem == "\u00e9" and tasks[3].stem != decomposed
    for task in tasks[4:8]:
        assert task.stem.split(".")[0].split("-")[0].lower() not in {"con", "nul", "com1", "lpt9"}, task.stem
    # A true repeat is still refused.
    _, tasks = _read(tmp_path, "name,rx,ry,rz\nx,0,0,0\nx,0,0,0\n")
    assert tasks[1].error and "repeats" in tasks[1].error


def test_resume_tries_a_not_converged_task_again(tmp_path):
    """is_complete took a not_converged record for finished, so --resume never retried it
    while the run counted it a failure: every resumed run exited 1 for good."""
    bt, _ = _read(tmp_path, "name,rx,ry,rz\nx,0,0,0\n")
    for status, done in (("converged", True), ("unreachable", True), ("not_converged", False), ("failed", False)):
        record = {"status": status, "fingerprint": {"a": 1}, "files": {}}
        assert bt.is_complete(record, tmp_path, {"a": 1}) is done, status


def test_camera_of_another_scene_is_refused(tmp_path):
    """--camera looked in every scene of the file: a camera of another scene was accepted
    (and rendered from); now only the rendered scene's own cameras count."""
    script = tmp_path / "two_scenes.py"
    script.write_text(
        "import bpy\n"
        "other = bpy.data.scenes.new('other')\n"
        "cam = bpy.data.objects.new('elsewhere', bpy.data.cameras.new('elsewhere'))\n"
        "other.collection.objects.link(cam)\n"
    )
    tasks = _table(tmp_path, "name,rx,ry,rz,lx,ly,lz\nright," + FRONT + "\n")
    out = tmp_path / "out"
    proc = batch(tmp_path, "--tasks", str(tasks), "--scene", str(script), "--camera", "elsewhere",
                 "--out", str(out), "--resolution", "32x24")
    assert proc.returncode == 2 and "'elsewhere'" in proc.stderr and "no camera object" in proc.stderr, proc.stderr[-3000:]
    assert not out.exists()


# --- found by an outside mutation audit: behaviours no test had held -------------------------


def _two_tasks(tmp_path):
    tasks = tmp_path / "t.csv"
    tasks.write_text("name,rx,ry,rz,lx,ly,lz\na,-0.3,0.1,0.35,0.3,0.1,0.35\nb,-0.25,0.2,0.3,,,\n")
    return tasks


def test_summary_left_miss_is_the_left_hands(tmp_path):
    """Each hand's miss is its own: miss_left_m was checked as < 1e-4 only, which the
    right hand's miss meets too."""
    out = tmp_path / "out"
    assert batch(tmp_path, "--tasks", str(PAPER), "--out", str(out), "--resolution", "32x24").returncode == 0
    model = reachpose.Model.default()
    for r in summary(out):
        right = np.array([float(r[f"target_right_{a}_m"]) for a in "xyz"])
        left = np.array([float(r[f"target_left_{a}_m"]) for a in "xyz"])
        sol = model.solve(right=right, left=left)
        assert abs(float(r["miss_left_m"]) - sol.errors["left_hand"]) < 1e-12, r["task"]
        assert abs(float(r["miss_right_m"]) - sol.errors["right_hand"]) < 1e-12, r["task"]


def test_resume_redoes_a_task_whose_render_was_deleted(tmp_path):
    """--resume redoes a finished task whose output file is gone (no test had deleted one)."""
    tasks = _two_tasks(tmp_path)
    out = tmp_path / "out"
    common = ("--tasks", str(tasks), "--out", str(out), "--resolution", "32x24")
    assert batch(tmp_path, *common).returncode == 0
    (out / "a.png").unlink()
    proc = batch(tmp_path, *common, "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "1 of 2 tasks already complete" in proc.stderr
    assert (out / "a.png").is_file()


def test_contact_sheet_tiles_are_the_renders(tmp_path):
    """The tiles are the renders: the sheet was checked by its size only, and one showing
    no render passed."""
    tasks = _two_tasks(tmp_path)
    out = tmp_path / "out"
    assert batch(tmp_path, "--tasks", str(tasks), "--out", str(out), "--resolution", "160x120").returncode == 0
    sheet = image(out / "contact_sheet.png")
    for i, name in enumerate(("a", "b")):
        tile = sheet[0:120, i * 160:(i + 1) * 160]
        assert np.abs(tile - image(out / f"{name}.png")).mean() < 2.0, name


def test_a_free_hands_sphere_is_not_rendered(tmp_path):
    """A free hand's target sphere is hidden: a one-hand task renders the same after a
    two-hand task as alone."""
    both_then_one = _two_tasks(tmp_path)
    one = tmp_path / "one.csv"
    one.write_text("name,rx,ry,rz,lx,ly,lz\nb,-0.25,0.2,0.3,,,\n")
    a, b = tmp_path / "a", tmp_path / "b"
    assert batch(tmp_path, "--tasks", str(both_then_one), "--out", str(a), "--resolution", SIZE).returncode == 0
    assert batch(tmp_path, "--tasks", str(one), "--out", str(b), "--resolution", SIZE).returncode == 0
    assert np.abs(image(a / "b.png") - image(b / "b.png")).max() < 8.0


def test_an_answer_that_comes_as_its_worker_is_stopped_is_kept(tmp_path):
    """--task-timeout stopped a worker just as its answer came: the answer was recorded,
    the next task handed to the stopped worker and then failed as "took longer" without
    ever running (with the queue empty, the driver crashed on fail(None)). Found reviewing
    the change; the dispatcher is driven here with a stand-in pool."""
    batch_module, batch_tasks = _addon_modules()

    class Worker:
        def kill(self):
            pass

    class Pool:
        def __init__(self):
            self.workers = {0: {"proc": Worker(), "task": None}}
            self.spawned = []

        def send(self, wid, task):
            self.workers[wid]["task"], self.workers[wid]["sent"] = task, time.monotonic()

        def spawn(self):
            self.spawned.append(len(self.workers))
            self.workers[len(self.workers)] = {"proc": Worker(), "task": None}

    class Bar:
        def update(self, _n):
            pass

        def set_postfix_str(self, *_args, **_kwargs):
            pass

        def write(self, *_args, **_kwargs):
            pass

    out = tmp_path / "out"
    (out / batch_tasks.STATE_DIR / batch_tasks.RECORDS_DIR).mkdir(parents=True)
    for queued in (["b"], []):
        tasks = [batch_tasks.Task(i, n, n, {}) for i, n in enumerate(["a", *queued])]
        pool = Pool()
        dispatch = batch_module.Dispatch(pool, tasks[1:], {}, out, Bar(), 1, task_timeout=0.01)
        pool.send(0, tasks[0])
        time.sleep(0.02)
        dispatch.stop_overdue()  # the wait timed out: the worker is stopped ...
        dispatch.handle(0, {"event": "result", "record": {"status": "converged"}})  # ... as task a answers
        dispatch.handle(0, {"event": "exit", "code": -9})
        assert dispatch.records[0]["status"] == "converged"
        assert 1 not in dispatch.records  # b never ran: still queued, for a new worker
        assert dispatch.queue == tasks[1:]
        assert pool.spawned == ([1] if queued else [])
