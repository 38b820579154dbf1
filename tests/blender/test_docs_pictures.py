"""The scripts that make the README's pictures (docs/*.py) frame what they show: the
whole figure and its target spheres inside each tile, none cut by a tile's edge."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[2]


def _run_docs_script(tmp_path: Path, name: str, out: Path) -> None:
    user, temp = tmp_path / "blender_user", tmp_path / "temp"
    user.mkdir()
    temp.mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), TMPDIR=str(temp), PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run(
        [sys.executable, str(REPO / "docs" / name), str(out)],
        capture_output=True, text=True, env=env, cwd=REPO, timeout=300,
    )
    assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]


def _tiles_touching_the_edge(sheet: np.ndarray, rows: int, cols: int, band: int = 3) -> list[str]:
    """Tiles with anything but background within `band` pixels of their edges."""
    h, w = sheet.shape[0] // rows, sheet.shape[1] // cols
    touching = []
    for r in range(rows):
        for c in range(cols):
            tile = sheet[r * h:(r + 1) * h, c * w:(c + 1) * w]
            edges = np.concatenate(
                [tile[:band].reshape(-1, 3), tile[-band:].reshape(-1, 3),
                 tile[:, :band].reshape(-1, 3), tile[:, -band:].reshape(-1, 3)]
            )
            background = np.median(edges, axis=0)
            off = np.abs(edges - background).max(axis=1) > 25
            if off.any():
                touching.append(f"tile ({r}, {c}): {int(off.sum())} edge pixels not background")
    return touching


def test_follow_vs_cold_frames_the_whole_figure(tmp_path):
    out = tmp_path / "follow_vs_cold.png"
    _run_docs_script(tmp_path, "follow_vs_cold.py", out)
    sheet = np.asarray(Image.open(out).convert("RGB"), dtype=np.float64)
    assert _tiles_touching_the_edge(sheet, 2, 2) == []
