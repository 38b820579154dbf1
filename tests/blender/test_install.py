"""The built zip installs the way Blender installs extensions, wheel included."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_build_makes_a_zip_with_the_manifest_at_its_root(tmp_path):
    zip_path = tmp_path / "reachpose.zip"
    subprocess.run([sys.executable, str(REPO / "addon" / "build.py"), "--out", str(zip_path)], check=True)
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "wheels/reachpose-0.1.0-cp311-abi3-manylinux_2_35_x86_64.whl" in names
    assert not any(n.endswith(".pyc") or n == "build.py" for n in names)


def test_installed_zip_registers_and_uses_its_own_wheel(tmp_path, run_blender):
    zip_path = tmp_path / "reachpose.zip"
    subprocess.run([sys.executable, str(REPO / "addon" / "build.py"), "--out", str(zip_path)], check=True)
    result, output = run_blender(
        f"""
        import os, sys
        # Blender puts the extensions' site-packages on sys.path; put it first so the
        # engine is imported from the wheel the extension carries, not from the venv.
        site = os.path.join(os.environ["BLENDER_USER_RESOURCES"], "extensions", ".local", "lib",
                            f"python{{sys.version_info.major}}.{{sys.version_info.minor}}", "site-packages")
        os.makedirs(site)  # it must exist now, or the import system caches it as absent
        sys.path.insert(0, site)
        import bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        r = bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo='user_default', enable_on_install=True)
        assert r == {{'FINISHED'}}, r
        import reachpose
        assert reachpose.__file__.startswith(site), reachpose.__file__
        assert "bl_ext.user_default.reachpose" in sys.modules
        assert bpy.ops.reachpose.add_human(model="f05") == {{'FINISHED'}}
        import session
        rig = bpy.context.view_layer.objects.active
        session.place_paper_set(rig, 1)
        assert bpy.ops.reachpose.solve() == {{'FINISHED'}}
        session.assert_reached(rig)
        # A preset of the user's own, in the extension's user folder, is one of the rig's,
        # and moves no rig's choice (Blender stores the item's number): the menu starts on
        # the default.
        import shutil
        retarget = sys.modules["bl_ext.user_default.reachpose.retarget"]
        assert rig.reachpose.retarget_preset == retarget.DEFAULT_PRESET, rig.reachpose.retarget_preset
        rig.reachpose.retarget_preset = "rigify_metarig"
        user_presets = retarget.user_preset_dir()
        assert user_presets is not None and str(user_presets).startswith(os.environ["BLENDER_USER_RESOURCES"]), user_presets
        user_presets.mkdir(parents=True)
        shutil.copy(retarget.PRESET_DIR / "mixamo.json", user_presets / "aaa_mine.v2.json")
        assert rig.reachpose.retarget_preset == "rigify_metarig"
        rig.reachpose.retarget_preset = "aaa_mine.v2"  # a TypeError unless the menu lists it
        assert rig.reachpose.retarget_preset == "aaa_mine.v2"
        assert retarget.load_preset("aaa_mine.v2").origin_bone == "mixamorig:Spine"
        session.emit({{"engine": reachpose.__file__, "rig": rig.name}})
        """
    )
    assert result["rig"] == "Human"
