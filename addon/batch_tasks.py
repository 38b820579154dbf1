"""The batch command's task table, per-task records and the constants the driver and its
workers share: plain Python, no bpy.

A task table is a CSV with a ``name`` column and, for each hand, either three model-frame
coordinates (``rx,ry,rz`` / ``lx,ly,lz``, metres) or the name of a target object in the
scene (``right_target`` / ``left_target``). A hand with nothing given is free.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

HANDS = {
    "right_hand": ("rx", "ry", "rz", "right_target"),
    "left_hand": ("lx", "ly", "lz", "left_target"),
}
KNOWN_COLUMNS = {"name"} | {c for cols in HANDS.values() for c in cols}
NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
"""A coordinate: plain decimal or scientific notation; none of float()'s Python-only forms
(``1_0``, ``nan``, ``inf``, non-ASCII digits)."""
ANSWERED = {"converged", "unreachable"}
# The add-on rig's model property (properties.MODEL_PROPERTY; that module needs bpy),
# which the add-on's glTF export writes into the armature node's extras.
MODEL_EXTRA = "reachpose_model"
"""Statuses that answer a task; anything else (``not_converged``, ``failed``) does not."""
FAILED = "failed"
RENDER_ENGINES = {"workbench": "BLENDER_WORKBENCH", "cycles": "CYCLES"}
"""--render choice -> Blender's engine (the driver offers the choices, a worker sets the engine)."""

RESERVED_STEMS = {"summary", "contact_sheet"}
"""File names of the batch's own outputs, which a task's files must not take."""
WINDOWS_DEVICES = {"con", "prn", "aux", "nul"} | {f"{p}{n}" for p in ("com", "lpt") for n in range(1, 10)}
"""Names Windows keeps for its devices in any folder, in any case and with any extension
(``nul.png`` is the device): a task's stem must not start with one."""


def file_key(stem: str) -> str:
    """What a file system that ignores case or normalises Unicode (Windows, macOS) sees of a
    stem: two stems of one key share a file there."""
    return unicodedata.normalize("NFC", unicodedata.normalize("NFC", stem).casefold())


def _reserved(stem: str) -> bool:
    return (
        stem.lower() in RESERVED_STEMS
        or contact_sheet_number(stem.lower() + ".png") is not None
        or stem.split(".")[0].lower() in WINDOWS_DEVICES
    )


def contact_sheet_name(number: int) -> str:
    """Page `number` (from 1) of the contact sheet."""
    return "contact_sheet.png" if number == 1 else f"contact_sheet_{number}.png"


def contact_sheet_number(file_name: str) -> int | None:
    """The page number of a contact sheet's file name, or None for any other name."""
    if file_name == "contact_sheet.png":
        return 1
    match = re.fullmatch(r"contact_sheet_([1-9][0-9]*)\.png", file_name)
    return int(match.group(1)) if match else None
STATE_DIR = ".reachpose-batch"
"""The run's own files (config, logs, temporary files), inside the output folder."""
RECORDS_DIR = "records"
"""Per-task records, in a folder of their own inside STATE_DIR: no task name can take
the name of one of the run's own files."""


class TableError(ValueError):
    """The task table as a whole is unusable (a bad argument, exit code 2)."""


@dataclass
class Task:
    index: int
    name: str
    stem: str
    """File-name-safe name of the task's outputs."""
    row: dict[str, str]
    coords: dict[str, list[float]] = field(default_factory=dict)
    """Hand -> model-frame target (metres), for hands given by coordinates."""
    objects: dict[str, str] = field(default_factory=dict)
    """Hand -> name of a scene object, for hands given by a target name."""
    error: str | None = None
    """Why the row is bad, or None."""
    fingerprint: dict = field(default_factory=dict)
    """What its outputs depend on: the run's settings and the row (set by the driver)."""

    def to_json(self) -> dict:
        return {
            "index": self.index,
            "name": self.name,
            "stem": self.stem,
            "row": self.row,
            "coords": self.coords,
            "objects": self.objects,
            "error": self.error,
        }


MAX_STEM_BYTES = 96
"""A task's file stem at most this long (UTF-8): its longest file name, the temporary
``.<stem>.<pid>.usdc.tmp-<pid>`` ones included, stays well under the usual 255-byte limit."""


def _short_hash(name: str) -> str:
    return hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]


def _stem(name: str) -> str:
    """The name itself when it is a safe file name (letters of any script, digits, ``_``,
    ``.``, ``-``); else its safe characters, cut to MAX_STEM_BYTES, and a short hash of
    the whole name, so different names never share a stem (``日本`` and ``中国``, ``a b``
    and ``a_b``, two long names that start alike)."""
    stem = re.sub(r"[^\w.-]+", "_", name).strip("._-")
    if stem == name and not _reserved(stem) and len(stem.encode("utf-8")) <= MAX_STEM_BYTES:
        return stem
    return _hashed_stem(name, stem)


def _hashed_stem(name: str, stem: str | None = None) -> str:
    """The name's safe characters, cut, and a short hash of the whole name."""
    stem = re.sub(r"[^\w.-]+", "_", name).strip("._-") if stem is None else stem
    keep = stem.encode("utf-8")[: MAX_STEM_BYTES - 9].decode("utf-8", "ignore").rstrip("._-")
    if keep.split(".")[0].lower() in WINDOWS_DEVICES:
        keep = f"_{keep}"  # 'nul.x-1a2b3c4d.png' is the device still
    return f"{keep or 'task'}-{_short_hash(name)}"


def read_tasks(path: Path) -> list[Task]:
    """Parses the table. A bad header raises TableError; a bad row is a Task with .error."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise TableError(f"cannot read tasks file {path}: {err.strerror}") from err
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = text_line(data, err.start)
        raise TableError(
            f"tasks file {path} is not UTF-8 text (line {line}, byte 0x{data[err.start]:02x}); "
            f"save it as UTF-8"
        ) from None
    # The csv module's own line handling (newline=""): a line break inside quotes stays
    # in the cell, and U+2028 and the like are no line breaks; line numbers are physical.
    # strict: a quote left open is an error naming its row, not the rest of the file
    # swallowed into one cell.
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise TableError(f"tasks file {path} is empty") from None
    except csv.Error as err:
        raise TableError(f"tasks file {path}, line {reader.line_num}: {err}") from None
    if "" in header:
        raise TableError(
            f"tasks file {path}: column {header.index('') + 1} of the header has no name "
            f"(a trailing comma?)"
        )
    unknown = [h for h in header if h not in KNOWN_COLUMNS]
    if unknown:
        raise TableError(
            f"tasks file {path}: unknown column(s) {', '.join(unknown)} "
            f"(expected name,rx,ry,rz,lx,ly,lz and/or name,right_target,left_target)"
        )
    if "name" not in header:
        raise TableError(f"tasks file {path}: no 'name' column")
    if len(set(header)) != len(header):
        raise TableError(f"tasks file {path}: a column appears twice")
    for hand, (x, y, z, _t) in HANDS.items():
        present = [c for c in (x, y, z) if c in header]
        if present and len(present) != 3:
            raise TableError(
                f"tasks file {path}: {hand} needs all of {x},{y},{z} (got {','.join(present)})"
            )

    if not any(c in header for cols in HANDS.values() for c in cols):
        raise TableError(
            f"tasks file {path}: no target columns (rx,ry,rz / lx,ly,lz, or right_target / "
            f"left_target), so no task could reach for anything"
        )

    tasks: list[Task] = []
    seen_stems: dict[str, str] = {}
    restemmed: list[Task] = []
    while True:
        line_no = reader.line_num + 1  # where this row starts
        try:
            cells = next(reader)
        except StopIteration:
            break
        except csv.Error as err:
            hint = " (a quote left open?)" if "end of data" in str(err) else ""
            raise TableError(f"tasks file {path}, line {line_no}: {err}{hint}") from None
        if not any(c.strip() for c in cells):
            continue  # blank line
        index = len(tasks)
        row = {
            h: (cells[i].strip() if i < len(cells) else "")
            for i, h in enumerate(header)
        }
        name = row.get("name", "")
        task = Task(
            index, name or f"row_{line_no}", _stem(name or f"row_{line_no}"), row
        )
        tasks.append(task)
        # A refused row's record gets a stem of its own (below) and claims no name: a good
        # row of that name is not refused for it, nor do their records mix (--resume read
        # a good row's answer as a refused row's when they shared a stem).
        if len(cells) > len(header):
            task.error = f"line {line_no}: {len(cells)} cells for {len(header)} columns"
        elif not name:
            task.error = f"line {line_no}: no task name"
        elif file_key(task.stem) in seen_stems:
            if seen_stems[file_key(task.stem)] != name:
                # Another name of the same file on a file system that ignores case or
                # normalises Unicode ('Reach' and 'reach'): the later one gets a hashed stem.
                task.stem = _hashed_stem(name)
            if file_key(task.stem) in seen_stems:
                task.error = f"line {line_no}: task name {name!r} repeats (or makes the same file name as) {seen_stems[file_key(task.stem)]!r}"
        if task.error:
            task.stem = f"{task.stem}__line{line_no}"
            restemmed.append(task)
            continue
        seen_stems[file_key(task.stem)] = name
        task.error = _parse_hands(task, line_no)
    if not tasks:
        raise TableError(f"tasks file {path} has a header but no tasks")
    # A refused row's record goes under a stem no other task has (a task may be named
    # like it: 'x', 'x', 'x__line3'), so neither run nor --resume mixes their files.
    moved = {id(t) for t in restemmed}
    taken = {file_key(t.stem) for t in tasks if id(t) not in moved}
    for task in restemmed:
        while file_key(task.stem) in taken:
            task.stem += "_"
        taken.add(file_key(task.stem))
    return tasks


def _gltf_nodes(path: Path) -> list[dict]:
    """The node entries of a glTF file (.glb or .gltf)."""
    data = Path(path).read_bytes()
    if data[:4] == b"glTF":
        length = int.from_bytes(data[12:16], "little")
        document = json.loads(data[20 : 20 + length].decode("utf-8"))
    else:
        document = json.loads(data.decode("utf-8-sig"))
    return [node for node in document.get("nodes", []) if isinstance(node, dict)]


def gltf_node_names(path: Path) -> list[str]:
    """The node names of a glTF file, as the file spells them (Blender renames duplicates
    on import: a second ``dup`` becomes ``dup.001``). Nodes without a name are left out."""
    return [node["name"] for node in _gltf_nodes(path) if isinstance(node.get("name"), str)]


def human_roots(path: Path) -> list[str]:
    """The nodes of a glTF file that root a human reachpose wrote: the engine's
    (``pose-scene``, ``solve --gltf``) has its provenance, ``generator`` "reachpose ...",
    in the root's extras; the add-on's export has the rig's model (``reachpose_model``)
    in the armature's."""
    return [
        str(node.get("name"))
        for node in _gltf_nodes(path)
        if isinstance(extras := node.get("extras"), dict)
        and (str(extras.get("generator", "")).startswith("reachpose ") or MODEL_EXTRA in extras)
    ]


def ambiguous_node(name: str, node_counts: Mapping[str, int]) -> str | None:
    """Why a task's target `name` does not pick one node of a glTF scene whose node names
    are counted in `node_counts` (a Counter of gltf_node_names), or None when it does: no
    node has it, several do, or Blender's renaming of a duplicate (``dup`` ->
    ``dup.001``) may have given it to another node."""
    count = node_counts.get(name, 0)
    if count == 0:
        return f"the scene file has no node named {name!r}"
    if count > 1:
        return f"the scene file has {count} nodes named {name!r}; give the target node a name of its own"
    for duplicate in sorted(n for n, c in node_counts.items() if c > 1):
        if re.fullmatch(re.escape(duplicate) + r"\.[0-9]{3,}", name):
            return (
                f"the scene file has several nodes named {duplicate!r}, which Blender renames "
                f"{duplicate}.001, ... on import, so {name!r} may be another node; give the "
                f"nodes names of their own"
            )
    return None


def text_line(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def _parse_hands(task: Task, line_no: int) -> str | None:
    row = task.row
    for hand, (x, y, z, target) in HANDS.items():
        cells = [row.get(c, "") for c in (x, y, z)]
        obj = row.get(target, "")
        if any(cells) and obj:
            return f"line {line_no}: {hand} has both coordinates and a target name ({obj!r})"
        if any(cells):
            if not all(cells):
                return f"line {line_no}: {hand} needs all three of {x},{y},{z}"
            for column, cell in zip((x, y, z), cells):
                if not NUMBER.fullmatch(cell):
                    return (
                        f"line {line_no}, column {column}: {hand} coordinate {cell!r} is not a "
                        f"number (plain decimal or scientific notation, e.g. -0.25 or 2.5e-1)"
                    )
            values = [float(c) for c in cells]
            if not all(math.isfinite(v) for v in values):
                return f"line {line_no}: {hand} coordinates must be finite (got {', '.join(cells)})"
            task.coords[hand] = values
        elif obj:
            task.objects[hand] = obj
    if not task.coords and not task.objects:
        return f"line {line_no}: no target for either hand"
    return None


# --- files ----------------------------------------------------------------------------


def write_atomic(path: Path, data: bytes | str) -> None:
    """Writes a file under a temporary name in the same folder, then renames it."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data.encode("utf-8") if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def record_file(out: Path, stem: str) -> Path:
    return out / STATE_DIR / RECORDS_DIR / f"{stem}.json"


def record_path(out: Path, task: Task) -> Path:
    return record_file(out, task.stem)


def load_record(out: Path, task: Task) -> dict | None:
    try:
        return json.loads(record_path(out, task).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def is_complete(record: dict | None, out: Path, fingerprint: dict) -> bool:
    """A finished task: answered (converged or unreachable; a not_converged or failed one
    is tried again, it may be answered after a fix), same inputs and settings, and every
    output file it lists present."""
    if (
        record is None
        or record.get("status") not in ANSWERED
        or record.get("fingerprint") != fingerprint
    ):
        return False
    return all((out / f).is_file() for f in record.get("files", {}).values() if f)


def camera_fit(points, rotation, sensor_width: float, lens: float, width: int, height: int,
               margin: float = 0.9, nearest: float = 0.0):
    """Where a camera of world `rotation` (3x3, its -Z the view) goes, moved along its view
    axis, so that every one of `points` (N x 3) is inside `margin` of the half-frame of a
    `width` x `height` picture (Blender's AUTO sensor fit: the sensor spans the longer
    side). Returns (its location, its distance from the points' centre), the distance at
    least `nearest`."""
    import numpy as np  # noqa: PLC0415 - numpy only where a camera is fitted

    rotation = np.array(rotation, dtype=float)[:3, :3]
    rotation /= np.linalg.norm(rotation, axis=0)
    right, up, forward = rotation[:, 0], rotation[:, 1], -rotation[:, 2]
    points = np.asarray(points, dtype=float)
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    v = points - centre
    x, y, z = v @ right, v @ up, v @ forward
    half = sensor_width / 2 / lens
    tx, ty = (half, half * height / width) if width >= height else (half * width / height, half)
    distance = max(
        float(np.max(np.abs(x) / (tx * margin) - z)),
        float(np.max(np.abs(y) / (ty * margin) - z)),
        nearest,
    )
    return centre - forward * distance, distance
