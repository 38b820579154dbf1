#!/usr/bin/env python3
"""Builds the installable extension zip: python addon/build.py [--out PATH]

Copies the reachpose wheel the manifest names from dist/ (made by
tests/python/setup_env.sh) into addon/wheels/, then zips the add-on with
blender_manifest.toml at the zip root, as `blender --command extension build` would
(that command needs a Blender binary; the bpy module has none). Prints the zip path.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tomllib
import zipfile
from pathlib import Path

ADDON = Path(__file__).resolve().parent
ROOT = ADDON.parent
# Files of the source tree that are not part of the extension.
EXCLUDED = {"build.py", "README.md"}


def build(out: Path | None = None) -> Path:
    manifest = tomllib.loads((ADDON / "blender_manifest.toml").read_text())
    wheels_dir = ADDON / "wheels"
    wheels_dir.mkdir(exist_ok=True)
    for stale in wheels_dir.glob("*.whl"):
        stale.unlink()
    for wheel in manifest.get("wheels", []):
        name = Path(wheel).name
        source = ROOT / "dist" / name
        if not source.is_file():
            sys.exit(f"build.py: {source} is missing; run tests/python/setup_env.sh to build the wheel")
        shutil.copy2(source, wheels_dir / name)

    out = out or ROOT / "dist" / f"{manifest['id']}-{manifest['version']}.zip"
    out.parent.mkdir(parents=True, exist_ok=True)
    files = [
        path
        for path in sorted(ADDON.rglob("*"))
        if path.is_file()
        and path.relative_to(ADDON).as_posix() not in EXCLUDED
        and "__pycache__" not in path.parts
        and path.suffix != ".pyc"
    ]
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for path in files:
            archive.write(path, path.relative_to(ADDON).as_posix())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="zip path (default dist/<id>-<version>.zip)")
    print(build(parser.parse_args().out))


if __name__ == "__main__":
    main()
