#!/usr/bin/env python3
"""Headless batch: poses the digital human for every row of a task table, renders it,
optionally exports glTF/USD, and writes summary.csv and a contact sheet.

    python addon/batch.py --tasks TASKS.csv --out DIR [--scene SCENE]
        [--render workbench|cycles] [--resolution WxH] [--camera NAME] [--gltf] [--usd]
        [--workers N] [--task-timeout SECONDS] [--resume | --overwrite] [--model NAME]

Needs a Python with the `bpy` module (PyPI bpy 5.0.x) and the `reachpose` wheel, e.g.
the repository's .venv. Every posture comes from the extension's own operators
(reachpose.add_human, reachpose.solve, reachpose.export_gltf / export_usd), loaded from
this folder; this file only drives them. Each task is a cold solve (from neutral), so
results depend neither on the order of the rows nor on the number of workers.

Exit code: 0 when every task was answered (``unreachable`` is an answer), 1 when any
task failed, 2 for bad arguments (nothing is touched). A scene that does not load, a
--camera the scene does not have or a seat the human cannot take is a bad argument too:
the first worker's scene setup checks them before anything is written in --out.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import importlib.metadata
import importlib.util
import io
import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
import urllib.parse
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import batch_tasks as bt

SCENE_SUFFIXES = {".blend", ".glb", ".gltf", ".py"}
SUMMARY = "summary.csv"
# Pixels per side a render may have (Blender cannot allocate much larger ones headless).
MAX_RESOLUTION = 8192
# Contact sheet tiles are at least this wide, so that their labels fit (unless there are
# so many that MAX_SHEET_WIDTH leaves less).
MIN_TILE_WIDTH = 160
# The widest contact sheet (pixels): beyond it the tiles shrink. Tiles at the render's
# size made a sheet of 1 GB for 1,000 tasks of 640x480 and 10 GB for 10,000.
MAX_SHEET_WIDTH = 8192
# Tasks a contact sheet shows; a larger batch gets pages (contact_sheet_2.png, ...), so
# that its tiles keep their size: one sheet of 10,000 tasks had tiles 70 pixels wide.
TILES_PER_SHEET = 100
TIMING_COLUMNS = ("solve_time_s", "render_time_s", "export_time_s")
# Name prefix of the run's staging folder in the system's temp folder.
STAGING_PREFIX = "reachpose-batch-"


# --- arguments --------------------------------------------------------------------------


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="batch.py",
        description=__doc__.split("\n\n")[0].replace("\n", " "),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--tasks", type=Path, required=True, help="task table (CSV)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--scene",
        type=Path,
        help="a .blend, a .glb/.gltf (imported) or a .py scene script",
    )
    parser.add_argument("--render", choices=sorted(bt.RENDER_ENGINES), default="workbench")
    parser.add_argument(
        "--resolution", default="640x480", help="WxH in pixels (default 640x480)"
    )
    parser.add_argument("--camera", help="name of the camera object to render from")
    parser.add_argument("--gltf", action="store_true", help="export a .glb per task")
    parser.add_argument("--usd", action="store_true", help="export a .usdc per task")
    parser.add_argument(
        "--workers", type=int, default=1, help="bpy processes (default 1)"
    )
    parser.add_argument(
        "--task-timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help="fail a task that takes longer (its worker is stopped and another started); "
        "default: no limit",
    )
    parser.add_argument(
        "--model",
        choices=builtin_models(),
        default=None,
        help="body model of the added human (default m50); a scene with its own "
        "reachpose human is posed with that human's model, and refuses a different --model",
    )
    again = parser.add_mutually_exclusive_group()
    again.add_argument(
        "--resume", action="store_true", help="skip tasks whose outputs are complete"
    )
    again.add_argument(
        "--overwrite", action="store_true", help="redo every task in a non-empty DIR"
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return args
    try:
        w, h = (int(v) for v in args.resolution.lower().split("x"))
        if not (1 <= w <= MAX_RESOLUTION and 1 <= h <= MAX_RESOLUTION):
            raise ValueError
        args.size = (w, h)
    except ValueError:
        parser.error(
            f"--resolution must be WxH with integers from 1 to {MAX_RESOLUTION}, "
            f"got {args.resolution!r}"
        )
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    if args.task_timeout is not None and not (0 < args.task_timeout < math.inf):
        parser.error(f"--task-timeout must be a positive number of seconds, got {args.task_timeout}")
    if not args.tasks.is_file():
        parser.error(f"no such tasks file: {args.tasks}")
    if args.scene is not None:
        if not args.scene.is_file():
            parser.error(f"no such scene file: {args.scene}")
        if args.scene.suffix.lower() not in SCENE_SUFFIXES:
            parser.error(
                f"--scene must be a .blend, .glb, .gltf or .py file, got {args.scene}"
            )
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out {args.out} exists and is not a folder")
    if (
        args.out.is_dir()
        and any(args.out.iterdir())
        and not (args.resume or args.overwrite)
    ):
        parser.error(
            f"--out {args.out} is not empty: pass --resume to finish it or --overwrite to redo it"
        )
    return args


# --- the driving process ------------------------------------------------------------------


def builtin_models() -> list[str] | None:
    """The engine's built-in models (`--model` choices); None without the engine, whose
    absence the workers report."""
    try:
        import reachpose  # noqa: PLC0415 - only for the argument's choices
    except ImportError:
        return None
    return list(reachpose.Model.builtin_names())


def output_settings(args) -> dict:
    """The settings every task is posed, rendered and exported with: in the workers'
    config, and (with the scene's contents) in each record's fingerprint."""
    return {
        "model": args.model,
        "render": args.render,
        "size": list(args.size),
        "camera": args.camera,
        "gltf": args.gltf,
        "usd": args.usd,
    }


def fingerprint(args) -> dict:
    """What a finished task's outputs depend on besides its own row: the settings, the
    software (see `software`) and the scene file's bytes, with a .gltf's buffers and
    images beside it (the files a scene script reads or a .blend links are not known
    here: --overwrite after changing those)."""
    scene = None
    if args.scene is not None:
        digest = hashlib.sha256(args.scene.read_bytes())
        for resource in gltf_resources(args.scene):
            digest.update(resource.name.encode("utf-8", "surrogatepass"))
            digest.update(resource.read_bytes() if resource.is_file() else b"<missing>")
        scene = {"path": str(args.scene.resolve()), "sha256": digest.hexdigest()}
    return {"scene": scene, "software": software(), **output_settings(args)}


def software() -> dict:
    """The versions a task's answer depends on: the engine, this add-on and Blender, each
    with the digest of its files where a rebuild keeps the version (a wheel built anew,
    an edited add-on), so that --resume after an upgrade runs the tasks again. Found
    without importing them (importing bpy takes a second); a missing one is None, and
    the workers report it."""

    def installed(package: str) -> str | None:
        try:
            return importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            return None

    def digest(paths) -> str:
        files = hashlib.sha256()
        for path in sorted(paths):
            files.update(path.name.encode("utf-8", "surrogatepass") + b"\0" + path.read_bytes())
        return files.hexdigest()

    spec = importlib.util.find_spec("reachpose")
    engine = None
    if spec is not None and spec.submodule_search_locations:
        package = Path(list(spec.submodule_search_locations)[0])
        engine = {"version": installed("reachpose"), "sha256": digest(package.glob("_native*"))}
    addon_files = [*HERE.glob("*.py"), *HERE.glob("presets/*.json"), HERE / "blender_manifest.toml"]
    manifest = tomllib.loads((HERE / "blender_manifest.toml").read_text(encoding="utf-8"))
    return {
        "reachpose": engine,
        "addon": {"version": manifest.get("version"), "sha256": digest(addon_files)},
        "bpy": installed("bpy"),
    }


def gltf_resources(scene: Path) -> list[Path]:
    """The files beside a .gltf scene that it names (buffers, images; not data: URIs)."""
    if scene.suffix.lower() != ".gltf":
        return []
    try:
        document = json.loads(scene.read_text(encoding="utf-8-sig"))
    except (OSError, ValueError):
        return []  # the worker's import says what is wrong with it
    if not isinstance(document, dict):
        return []
    uris = [
        item.get("uri")
        for key in ("buffers", "images")
        if isinstance(document.get(key), list)
        for item in document[key]
        if isinstance(item, dict)
    ]
    return [
        scene.parent / urllib.parse.unquote(uri)
        for uri in uris
        if isinstance(uri, str) and not uri.startswith("data:")
    ]


class Pool:
    """N worker processes (``batch.py --worker``), fed one task at a time over stdin,
    answering over a pipe; Blender's own output goes to a log file."""

    def __init__(self, config_path: Path, log_dir: Path, temp_dir: Path):
        self.config_path, self.log_dir = config_path, log_dir
        # Blender's session temp folders go here, not in the system's: the run clears
        # it, also of what a worker that died (or was killed) left.
        self.temp_dir = temp_dir
        self.events: queue.Queue = queue.Queue()
        self.workers: dict[int, dict] = {}
        self.spawned = 0

    def spawn(self) -> int:
        wid = self.spawned
        self.spawned += 1
        read_fd, write_fd = os.pipe()
        log = open(self.log_dir / f"worker-{wid}.log", "ab")  # noqa: SIM115 (the child keeps it)
        env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", TMPDIR=str(self.temp_dir))
        proc = subprocess.Popen(
            [
                sys.executable,
                str(Path(__file__).resolve()),
                "--tasks",
                "-",
                "--out",
                "-",
                "--worker",
                f"{self.config_path}:{write_fd}",
            ],
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=subprocess.STDOUT,
            pass_fds=(write_fd,),
            env=env,
            start_new_session=False,
        )
        os.close(write_fd)
        log.close()
        worker = {"proc": proc, "task": None, "ready": False}
        self.workers[wid] = worker
        threading.Thread(target=self._read, args=(wid, read_fd), daemon=True).start()
        return wid

    def _read(self, wid: int, fd: int) -> None:
        with os.fdopen(fd, "r", encoding="utf-8") as pipe:
            for line in pipe:
                try:
                    self.events.put((wid, json.loads(line)))
                except ValueError:
                    pass
        self.workers[wid]["proc"].wait()
        self.events.put(
            (wid, {"event": "exit", "code": self.workers[wid]["proc"].returncode})
        )

    def send(self, wid: int, task: bt.Task | None) -> None:
        worker = self.workers[wid]
        worker["task"], worker["sent"] = task, time.monotonic()
        try:
            worker["proc"].stdin.write(
                (json.dumps(task.to_json() if task else None) + "\n").encode()
            )
            worker["proc"].stdin.flush()
        except (BrokenPipeError, OSError):
            pass  # its exit event follows

    def stop(self) -> None:
        for worker in self.workers.values():
            proc = worker["proc"]
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for worker in self.workers.values():
            try:
                worker["proc"].wait(timeout=10)
            except subprocess.TimeoutExpired:
                worker["proc"].kill()


def _clear(folder: Path) -> None:
    for stale in folder.iterdir():
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale)
        else:
            stale.unlink()


def failed_record(task: bt.Task, reason: str, model: str = "") -> dict:
    return {
        "task": task.name,
        "index": task.index,
        "status": bt.FAILED,
        "message": reason,
        "model": model,
        "fingerprint": task.fingerprint,
        "row": task.row,
        "files": {},
    }


class RunError(Exception):
    """The run as a whole cannot go (the scene does not load, no such camera, ...):
    exit code 2, and the output folder is left as it was."""


def _worker_log_tail(path: Path, lines: int = 5) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


def remove_recorded_outputs(out: Path, record: dict | None) -> None:
    """Deletes the output files an earlier run's record lists (those inside --out)."""
    root = out.resolve()
    for name in (record or {}).get("files", {}).values():
        if not name:
            continue
        path = (out / name).resolve()
        if path.is_file() and root in path.parents and bt.STATE_DIR not in path.parts:
            path.unlink()


def prepare_out(
    args, out: Path, state: Path, tmp: Path, staging: Path, redo: list[bt.Task]
) -> None:
    """Makes the output folder ready; called only once the scene is known to load.
    What an earlier run wrote and this one replaces goes first, so nothing stale stays
    beside the new files: with --overwrite every file its records list, with --resume
    those of the tasks redone (a file the new settings no longer write, such as a .glb
    without --gltf, would otherwise stay)."""
    if args.overwrite and state.is_dir():
        for path in (state / bt.RECORDS_DIR).glob("*.json"):
            try:
                remove_recorded_outputs(out, json.loads(path.read_text(encoding="utf-8")))
            except (OSError, ValueError):
                pass
        shutil.rmtree(state)
    elif args.resume:
        for task in redo:
            remove_recorded_outputs(out, bt.load_record(out, task))
    out.mkdir(parents=True, exist_ok=True)
    tmp.mkdir(parents=True, exist_ok=True)
    (state / bt.RECORDS_DIR).mkdir(exist_ok=True)
    _clear(tmp)  # whatever an interrupted run left half-written
    # And a file it was replacing when it was killed: bt.write_atomic's temporary.
    for folder in (out, state, state / bt.RECORDS_DIR):
        for stale in folder.glob(".*.tmp-*"):
            if re.fullmatch(r"\..+\.tmp-[0-9]+", stale.name) and stale.is_file():
                stale.unlink()
    # A run killed outright left its staging folder (Blender's session temp folders)
    # in the system's temp folder: the path is noted here.
    note = state / "staging.txt"
    try:
        old = Path(note.read_text(encoding="utf-8").strip())
    except (OSError, ValueError):
        old = None
    if old is not None and old.name.startswith(STAGING_PREFIX) and old != staging:
        shutil.rmtree(old, ignore_errors=True)
    bt.write_atomic(note, str(staging))


def finished_and_pending(
    tasks: list[bt.Task], out: Path, resume: bool
) -> tuple[dict[int, dict], list[bt.Task]]:
    """With --resume, the records of the tasks an earlier run finished (by task index);
    and the tasks left to run."""
    records: dict[int, dict] = {}
    pending: list[bt.Task] = []
    for task in tasks:
        record = bt.load_record(out, task) if resume else None
        # Kept wherever its row now is: same name (so same files), same row values
        # and same settings (the fingerprint holds both).
        if bt.is_complete(record, out, task.fingerprint) and record.get("task") == task.name:
            records[task.index] = dict(record, index=task.index)
        else:
            pending.append(task)
    return records, pending


def await_scene_setup(pool: Pool, staging: Path) -> list[tuple[int, dict]]:
    """Waits until a worker has set up the scene: that is the run's check of --scene,
    --camera and the seat. Returns the events seen meanwhile (to be handled next; a
    worker that failed meanwhile is one Dispatch counts out); RunError when every worker
    ended without setting the scene up."""
    early: list[tuple[int, dict]] = []
    fatal: dict[int, str] = {}
    while pool.workers:
        wid, event = pool.events.get()
        early.append((wid, event))
        kind = event.get("event")
        if kind == "ready":
            break
        if kind == "fatal":
            fatal[wid] = event["message"]
        if kind == "exit" and sum(
            e.get("event") == "exit" for _, e in early
        ) == len(pool.workers):
            # Every worker has ended without setting the scene up (one that did would
            # have said "ready" first): the scene is unusable.
            if fatal:
                raise RunError(next(iter(fatal.values())))
            tail = _worker_log_tail(staging / f"worker-{wid}.log")
            raise RunError(
                f"the worker process ended (exit code {event['code']}) before the "
                f"scene was set up{': ' + tail if tail else ''}"
            )
    return early


class Dispatch:
    """Hands the pending tasks to the workers as they ask, records their answers, and
    fails what cannot run: the task a worker died on or that took longer than the
    task timeout (its worker is stopped), and, once no worker can set the scene up or
    the workers keep dying, the rest of the queue."""

    def __init__(
        self, pool: Pool, queue_: list, records: dict, out: Path, bar, workers: int,
        task_timeout: float | None = None,
    ):
        self.pool, self.queue, self.records, self.out, self.bar = pool, queue_, records, out, bar
        self.task_timeout = task_timeout
        # Deaths in a row: a long batch survives a crash now and then, not a worker
        # that cannot run at all.
        self.max_deaths = max(3, workers)
        self.deaths = 0

    def run(self, early: list) -> None:
        """Until every worker has ended; `early` are the events await_scene_setup saw."""
        pool = self.pool
        while any(not w.get("done") for w in pool.workers.values()):
            if early:
                wid, event = early.pop(0)
            else:
                try:
                    wid, event = pool.events.get(timeout=self.until_overdue())
                except queue.Empty:
                    self.stop_overdue()
                    continue
            self.handle(wid, event)

    def busy(self) -> list[dict]:
        """The workers running a task (not those stopped for the timeout, ending)."""
        return [
            w for w in self.pool.workers.values()
            if w["task"] is not None and not w.get("done") and not w.get("overdue")
        ]

    def until_overdue(self) -> float | None:
        """Seconds until the first running task is past the timeout (None: no limit)."""
        if self.task_timeout is None or not self.busy():
            return None
        first = min(w["sent"] for w in self.busy())
        return max(0.01, first + self.task_timeout - time.monotonic())

    def stop_overdue(self) -> None:
        for worker in self.busy():
            if time.monotonic() - worker["sent"] >= self.task_timeout:
                worker["overdue"] = True
                worker["proc"].kill()  # its exit event follows: see ended()

    def handle(self, wid: int, event: dict) -> None:
        worker = self.pool.workers[wid]
        kind = event.get("event")
        if kind in ("ready", "result"):
            if kind == "result":
                task, record = worker["task"], event["record"]
                self.deaths = 0
                self.records[task.index] = record
                self.bar.set_postfix_str(f"{task.name}: {record['status']}", refresh=False)
                self.bar.update(1)
            worker["ready"] = True
            if worker.get("overdue"):
                # Its answer came as it was being stopped: kept, and no next task for it
                # (the next had been failed as "took longer" without ever running).
                worker["task"] = None
                return
            self.pool.send(wid, self.queue.pop(0) if self.queue else None)
        elif kind == "fatal":
            worker["fatal"] = event["message"]
        elif kind == "exit":
            self.ended(wid, worker, event["code"])

    def ended(self, wid: int, worker: dict, code: int) -> None:
        worker["done"] = True
        task, worker["task"] = worker["task"], None
        alive = [w for w in self.pool.workers.values() if not w.get("done") and not w.get("fatal")]
        if worker.get("fatal"):
            # Its scene did not load (or the add-on did not). The other workers, which
            # loaded it, go on with the queue; with none left, no task can run.
            if task is not None:
                self.fail(task, worker["fatal"])
            if alive:
                self.bar.write(f"worker {wid}: {one_line(worker['fatal'])}; the other workers go on", file=sys.stderr)
            else:
                self.fail_queue(worker["fatal"])
            return
        if worker.get("overdue"):
            # Stopped for taking too long: the task failed, not the worker.
            if task is not None:
                self.fail(task, f"took longer than --task-timeout {self.task_timeout:g} s (its worker was stopped)")
            if self.queue:
                self.pool.spawn()
            return
        if task is not None:
            self.fail(task, f"worker process ended (exit code {code}) during this task")
        if code != 0:
            self.deaths += 1
            if self.queue and self.deaths <= self.max_deaths:
                self.pool.spawn()
            elif not alive:
                self.fail_queue("not attempted: the worker processes keep dying")

    def fail(self, task: bt.Task, reason: str) -> None:
        # The scene's human's model, as the workers' records name it (every worker poses
        # the same one); before any record, the --model asked for.
        model = next((r["model"] for r in self.records.values() if r.get("model")), None)
        record = failed_record(task, reason, model or task.fingerprint.get("model") or "")
        self.records[task.index] = record
        self.bar.update(1)
        try:
            bt.write_atomic(bt.record_path(self.out, task), json.dumps(record))
        except OSError as err:
            # The failure is still this run's answer (summary.csv); only a later
            # --resume loses it, and redoes the task, as it would anyway.
            record["message"] += f" (its record could not be saved: {err.strerror})"

    def fail_queue(self, reason: str) -> None:
        for task in self.queue:
            self.fail(task, reason)
        self.queue.clear()


def run(args) -> int:
    try:
        tasks = bt.read_tasks(args.tasks)
    except bt.TableError as err:
        print(f"batch.py: error: {err}", file=sys.stderr)
        return 2
    fp = fingerprint(args)
    for task in tasks:
        task.fingerprint = dict(fp, row=task.row)
    out: Path = args.out
    state = out / bt.STATE_DIR
    tmp = state / "tmp"

    records, pending = finished_and_pending(tasks, out, args.resume)
    skipped = len(records)

    config = {
        "scene": str(args.scene.resolve()) if args.scene else None,
        **output_settings(args),
        "out": str(out.resolve()),
        "tmp": str(tmp.resolve()),
        "fingerprint": fp,
    }
    # Until the first worker has loaded the scene, nothing is written in --out: the
    # workers' config, logs and Blender session folders start in a staging folder.
    staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX))
    config_path = staging / "config.json"
    bt.write_atomic(config_path, json.dumps(config, indent=1))

    from tqdm import tqdm

    pool = Pool(config_path, staging, staging)
    interrupted = prepared = False
    bar = None
    try:
        queue_ = list(pending)
        for _ in range(min(args.workers, len(queue_))):
            pool.spawn()
        early = await_scene_setup(pool, staging)
        prepare_out(args, out, state, tmp, staging, pending)
        prepared = True
        bt.write_atomic(state / "config.json", json.dumps(config, indent=1))
        pool.log_dir = state
        bar = tqdm(
            total=len(tasks),
            initial=skipped,
            unit="task",
            desc="reachpose batch",
            dynamic_ncols=True,
            file=sys.stderr,
        )
        if skipped:
            bar.write(
                f"resume: {skipped} of {len(tasks)} tasks already complete, skipped",
                file=sys.stderr,
            )
        Dispatch(pool, queue_, records, out, bar, args.workers, args.task_timeout).run(early)
    except KeyboardInterrupt:
        interrupted = True
    except RunError as err:
        pool.stop()
        shutil.rmtree(staging, ignore_errors=True)
        print(f"batch.py: error: {err}", file=sys.stderr)
        return 2
    finally:
        pool.stop()
        if bar is not None:
            bar.close()
        if prepared:
            _clear(tmp)
            for log in sorted(staging.glob("worker-*.log")):
                with open(state / log.name, "ab") as f:
                    f.write(log.read_bytes())
        shutil.rmtree(staging, ignore_errors=True)
    if not prepared:
        return 130  # interrupted while the scene loaded: nothing written

    write_summary(out, tasks, records)
    sheets = contact_sheets(out, tasks, records, args.size)
    answered = sum(1 for r in records.values() if r["status"] in bt.ANSWERED)
    failed = [
        t for t in tasks if records.get(t.index, {}).get("status") not in bt.ANSWERED
    ]
    print(
        f"{answered} of {len(tasks)} tasks answered ({skipped} resumed); summary {out / SUMMARY}; "
        f"contact sheet {sheets[0]}"
        + (f" and {len(sheets) - 1} more pages (contact_sheet_2.png, ...)" if len(sheets) > 1 else ""),
        file=sys.stderr,
    )
    not_run = [task for task in failed if task.index not in records]
    for task in failed:
        if task.index in records:
            record = records[task.index]
            message = one_line(record.get("message"))
            print(f"  {task.name}: {record['status']}" + (f": {message}" if message else ""), file=sys.stderr)
    if not_run:
        print(
            f"  {len(not_run)} tasks not run (interrupted): {', '.join(t.name for t in not_run[:5])}"
            + (", ..." if len(not_run) > 5 else "")
            + "; --resume runs them",
            file=sys.stderr,
        )
    if interrupted:
        return 130
    return 0 if not failed else 1


def one_line(text) -> str:
    """A message on one line (for a summary.csv cell, or the terminal)."""
    return " ".join(str(text or "").split())


# --- summary and contact sheet --------------------------------------------------------------


def summary_columns(dof_names: list[str]) -> list[str]:
    return (
        ["task", "status", "model", "miss_right_m", "miss_left_m", "objective"]
        + [f"target_{h}_{a}_m" for h in ("right", "left") for a in "xyz"]
        + [f"q_{d}_rad" for d in dof_names]
        + [f"q_{d}_deg" for d in dof_names]
        + list(TIMING_COLUMNS)
        + ["png", "gltf", "usd", "message"]
    )


def _num(value) -> str:
    """A summary.csv number: shortest round-trip decimal (``nan``, ``inf`` as such), empty for None."""
    return "" if value is None else repr(float(value))


def write_summary(out: Path, tasks: list[bt.Task], records: dict[int, dict]) -> Path:
    dof_names = next(
        (r["dof_names"] for r in records.values() if r.get("dof_names")), []
    )
    columns = summary_columns(dof_names)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for task in tasks:
        r = records.get(task.index) or {
            "status": "not_run",
            "message": "interrupted before this task",
        }
        q = r.get("q") or []
        errors = r.get("errors") or {}
        targets = r.get("targets") or {}
        row = [
            task.name,
            r["status"],
            r.get("model") or "",
            _num(errors.get("right_hand")),
            _num(errors.get("left_hand")),
            _num(r.get("objective")),
        ]
        for hand in ("right_hand", "left_hand"):
            t = targets.get(hand)
            row += [_num(v) for v in t] if t else ["", "", ""]
        row += [_num(v) for v in q] or [""] * len(dof_names)
        row += [_num(math.degrees(v)) for v in q] or [""] * len(dof_names)
        row += [_num(r.get(c)) for c in TIMING_COLUMNS]
        files = r.get("files") or {}
        row += [
            files.get("png", ""),
            files.get("gltf", ""),
            files.get("usd", ""),
            one_line(r.get("message")),
        ]
        writer.writerow(row)
    path = out / SUMMARY
    bt.write_atomic(path, buffer.getvalue())
    return path


class LabelFonts:
    """Fonts for the contact sheet's labels: Pillow's own, then Blender's bundled ones
    (Inter, Noto Sans CJK and the other Noto scripts), the first that has every glyph of
    a label. A label no font covers is drawn with its characters escaped (``\\u65e5``)
    rather than as empty boxes."""

    def __init__(self, size: int):
        from PIL import ImageFont

        self.size, self.ImageFont = size, ImageFont
        self.paths: list[Path | None] = [None]  # Pillow's default
        try:
            spec = importlib.util.find_spec("bpy")
            if spec is not None and spec.origin:
                fonts = sorted(Path(spec.origin).parent.glob("*/datafiles/fonts/*"))
                order = ("Inter", "Noto Sans CJK", "NotoSans")
                self.paths += sorted(
                    (f for f in fonts if f.name.startswith(order)),
                    key=lambda f: next(i for i, o in enumerate(order) if f.name.startswith(o)),
                )
        except (ImportError, ValueError, OSError):
            pass
        self.fonts: dict = {}
        self.covers: dict = {}

    def _font(self, path):
        if path not in self.fonts:
            try:
                if path is None:
                    try:
                        font = self.ImageFont.load_default(size=self.size)
                    except TypeError:
                        font = self.ImageFont.load_default()
                else:
                    font = self.ImageFont.truetype(str(path), self.size)
                missing = font.getmask("\U0010fffd")
                self.fonts[path] = (font, (missing.size, bytes(missing)))
            except (OSError, ValueError):
                self.fonts[path] = None
        return self.fonts[path]

    def _has(self, path, ch: str) -> bool:
        key = (path, ch)
        if key not in self.covers:
            entry = self._font(path)
            if entry is None:
                self.covers[key] = False
            else:
                font, missing = entry
                try:
                    mask = font.getmask(ch)
                    self.covers[key] = (mask.size, bytes(mask)) != missing
                except (OSError, ValueError, UnicodeEncodeError):
                    self.covers[key] = False
        return self.covers[key]

    def pick(self, text: str):
        """(font, text to draw)."""
        chars = {c for c in text if not c.isspace()}
        for path in self.paths:
            if self._font(path) is not None and all(self._has(path, c) for c in chars):
                return self._font(path)[0], text
        plain = text.encode("ascii", "backslashreplace").decode("ascii")
        return self._font(None)[0], plain


def contact_sheets(
    out: Path, tasks: list[bt.Task], records: dict[int, dict], size: tuple[int, int]
) -> list[Path]:
    """The contact sheet's pages, TILES_PER_SHEET tasks each, in task order:
    contact_sheet.png, then contact_sheet_2.png, ...; the pages an earlier, larger run
    left beyond them are removed."""
    pages = [tasks[k : k + TILES_PER_SHEET] for k in range(0, len(tasks), TILES_PER_SHEET)] or [[]]
    paths = [contact_sheet(out / bt.contact_sheet_name(number), page, records, size)
             for number, page in enumerate(pages, start=1)]
    for old in out.glob("contact_sheet_*.png"):
        number = bt.contact_sheet_number(old.name)
        if number is not None and number > len(pages):
            old.unlink()
    return paths


def contact_sheet(
    path: Path, tasks: list[bt.Task], records: dict[int, dict], size: tuple[int, int]
) -> Path:
    """One page: a tile per task (its render, or a cross where it has none), its name and
    status beneath."""
    from PIL import Image, ImageDraw

    out = path.parent  # the tasks' renders are beside it
    n = max(len(tasks), 1)
    cols = max(1, min(n, math.ceil(math.sqrt(n * 4 / 3))))
    rows = math.ceil(n / cols)
    # Tiles at the render's size, but wide enough to read a label under each, and no
    # wider than MAX_SHEET_WIDTH allows for the columns (many tasks: smaller tiles).
    w = max(1, min(max(size[0], MIN_TILE_WIDTH), MAX_SHEET_WIDTH // cols))
    h = max(1, round(size[1] * w / size[0]))
    font_size = max(10, min(24, w // 16))
    label_h = font_size * 2 + 6
    fonts = LabelFonts(font_size)
    font = fonts.pick("")[0]
    sheet = Image.new("RGB", (cols * w, rows * (h + label_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    colours = {"converged": (20, 110, 40), "unreachable": (190, 110, 0)}
    for i, task in enumerate(tasks):
        x, y = (i % cols) * w, (i // cols) * (h + label_h)
        record = records.get(task.index) or {"status": "not_run"}
        png = (record.get("files") or {}).get("png")
        if png and (out / png).is_file():
            with Image.open(out / png) as tile:
                sheet.paste(tile.convert("RGB").resize((w, h)), (x, y))
        else:
            draw.rectangle([x, y, x + w - 1, y + h - 1], fill=(225, 225, 225))
            draw.line([x, y, x + w - 1, y + h - 1], fill=(190, 60, 60), width=2)
            draw.line([x, y + h - 1, x + w - 1, y], fill=(190, 60, 60), width=2)
        draw.rectangle([x, y, x + w - 1, y + h - 1], outline=(160, 160, 160))
        status = record["status"]
        label_font, label = fonts.pick(one_line(task.name))
        draw.text((x + 4, y + h + 2), label, fill=(0, 0, 0), font=label_font)
        draw.text(
            (x + 4, y + h + 4 + font_size),
            status,
            fill=colours.get(status, (200, 0, 0)),
            font=font,
        )
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    bt.write_atomic(path, buffer.getvalue())
    return path


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.worker:
        import batch_worker

        config_path, fd = args.worker.rsplit(":", 1)
        return batch_worker.main(Path(config_path), int(fd))
    try:
        import PIL  # noqa: F401  (the contact sheet)
        import tqdm  # noqa: F401  (the progress bar)
    except ImportError as err:
        print(
            f"batch.py: error: {err.name} is not installed (pip install tqdm pillow)",
            file=sys.stderr,
        )
        return 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
