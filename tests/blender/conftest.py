"""Every bpy session runs in its own subprocess: Blender's state (registered classes,
handlers, installed extensions) never leaks between tests, and BLENDER_USER_RESOURCES
points at a temporary folder so the real user folders are never touched."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]


@pytest.fixture
def run_blender(tmp_path):
    def run(code: str, timeout: float = 120.0) -> tuple[dict | None, str]:
        script = tmp_path / "session_script.py"
        # mathutils and bpy_extras exist only once bpy is imported (bpy does not import reachpose).
        prelude = f"import sys\nsys.path.insert(0, {str(HERE)!r})\nimport bpy\n"
        script.write_text(prelude + textwrap.dedent(code))
        user = tmp_path / "blender_user"
        user.mkdir(exist_ok=True)
        env = dict(os.environ, BLENDER_USER_RESOURCES=str(user), PYTHONDONTWRITEBYTECODE="1")
        proc = subprocess.run(
            [sys.executable, str(script)], capture_output=True, text=True, timeout=timeout, env=env, cwd=tmp_path
        )
        output = proc.stdout + proc.stderr
        if proc.returncode != 0:
            pytest.fail(f"bpy session failed (exit {proc.returncode}):\n{output[-6000:]}")
        result = None
        for line in proc.stdout.splitlines():
            if line.startswith("RESULT "):
                result = json.loads(line[len("RESULT "):])
        return result, output

    return run


@pytest.fixture(scope="session")
def out_dir() -> Path:
    path = REPO / "tests" / "out" / "blender"
    path.mkdir(parents=True, exist_ok=True)
    return path
