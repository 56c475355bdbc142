# SPDX-License-Identifier: GPL-3.0-or-later
"""The packaged add-on (scripts/package.sh) installs and enables in a fresh Blender: another
Blender process with its own empty user folders (HOME in a temporary folder) and neither addon/
nor the build on sys.path, so the bundled native package is the one imported.
  Blender < 4.2: bpy.ops.preferences.addon_install(filepath=ZIP) + addon_utils.enable;
  Blender 4.2+:  blender --command extension install-file -r user_default --enable ZIP, then a
                 second Blender start that finds it enabled.
The zip comes from $MICROCAP_ADDON_ZIP, else it is built here by scripts/package.sh."""
import glob
import json
import os
import subprocess
import sys

import bpy
import pytest

PROJECT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
PY_TAG = f"py{sys.version_info[0]}.{sys.version_info[1]}"
EXTENSIONS = bpy.app.version >= (4, 2, 0)

CHECK = r"""
import json, sys, addon_utils, bpy
name = sys.argv[sys.argv.index("--") + 1]
zip_path = sys.argv[sys.argv.index("--") + 2]
if zip_path:  # legacy install (Blender < 4.2)
    assert bpy.ops.preferences.addon_install(filepath=zip_path) == {"FINISHED"}
    def fail(exc): raise exc
    addon_utils.enable(name, default_set=True, handle_error=fail)
mod = sys.modules[name]
from importlib import import_module
core = import_module(name + ".core"); prefs_mod = import_module(name + ".preferences")
live = import_module(name + ".live"); mapping = import_module(name + ".mapping")
st = prefs_mod.native_status()
prefs = bpy.context.preferences.addons[name].preferences
before = len(bpy.data.objects)
ok = bpy.ops.microcap.add_hanim_armature()
arm = bpy.context.scene.microcap.armature
started = live.start_live(arm, "udp://127.0.0.1:0?protocol=microcap", "hanim")
live.stop_live()
print("RESULT " + json.dumps({
    "enabled": name in bpy.context.preferences.addons, "module_file": mod.__file__,
    "native": st, "prefs_class": type(prefs).__name__, "panel": hasattr(bpy.types, "MICROCAP_PT_live"),
    "armature_added": len(bpy.data.objects) - before, "bones": len(arm.data.bones),
    "presets": sorted(mapping.list_presets()), "live_mapping": started["mapping"],
    "sys_path_has_build": any("build" in p and "python" in p for p in sys.path)}))
"""


def blender_run(args, home, timeout=300):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "BLENDER_USER_SCRIPTS",
                                                             "BLENDER_USER_CONFIG")}
    env["HOME"] = str(home)
    return subprocess.run([bpy.app.binary_path, "-b", *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def addon_zip():
    path = os.environ.get("MICROCAP_ADDON_ZIP")
    if path:
        assert os.path.isfile(path), f"MICROCAP_ADDON_ZIP={path} does not exist"
        return path
    out = subprocess.run(["bash", os.path.join(PROJECT, "scripts", "package.sh")], capture_output=True,
                         text=True, timeout=300)
    print(out.stdout, out.stderr)
    found = sorted(glob.glob(os.path.join(PROJECT, "build", f"microcap_blender-*-{PY_TAG}-*.zip")))
    if out.returncode != 0 or not found:
        pytest.skip(f"the add-on could not be packaged for Python {PY_TAG} (scripts/package.sh: "
                    f"{(out.stdout + out.stderr).strip()[-300:]})")
    return found[-1]


def result_of(proc):
    lines = [l for l in proc.stdout.splitlines() if l.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"Blender failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT "):])


def check(result, name):
    print(f"\ninstalled {name}: {result['module_file']}; native: {result['native']}")
    assert result["enabled"] and result["panel"] and result["prefs_class"] == "MicroCapPreferences"
    assert not result["sys_path_has_build"]
    native = result["native"]
    assert native["loaded"] and native["source"] == "bundled" and native["error"] is None, native
    installed_dir = os.path.dirname(result["module_file"])
    assert native["path"].startswith(os.path.join(installed_dir, "microcap")), native["path"]
    assert result["armature_added"] == 1 and result["bones"] == 17
    assert "hanim" in result["presets"] and "mixamo" in result["presets"]
    assert result["live_mapping"] == "H-Anim"


@pytest.mark.skipif(EXTENSIONS, reason="Blender 4.2+ installs extensions (the test below)")
def test_zip_installs_as_legacy_addon(addon_zip, tmp_path):
    proc = blender_run(["--factory-startup", "--python-exit-code", "1", "--python-expr", CHECK, "--",
                        "microcap_blender", addon_zip], tmp_path)
    check(result_of(proc), "microcap_blender")


@pytest.mark.skipif(not EXTENSIONS, reason="extensions exist from Blender 4.2 on")
def test_zip_installs_as_extension(addon_zip, tmp_path):
    install = blender_run(["--command", "extension", "install-file", "-r", "user_default", "--enable",
                           addon_zip], tmp_path)
    assert install.returncode == 0, f"install-file failed:\n{install.stdout[-3000:]}\n{install.stderr[-3000:]}"
    name = "bl_ext.user_default.microcap_blender"
    proc = blender_run(["--python-exit-code", "1", "--python-expr", CHECK, "--", name, ""], tmp_path)
    check(result_of(proc), name)


def test_preferences_say_why_the_native_module_is_missing(monkeypatch):
    """With the native package unavailable, the preferences' status names the reason core.py
    recorded (tested in this process, restoring core's state afterwards)."""
    from microcap_blender import core, preferences
    monkeypatch.setattr(core, "microcap", None)
    monkeypatch.setattr(core, "source", None)
    monkeypatch.setattr(core, "_load", lambda: setattr(core, "error", "`import microcap`: ImportError: test"))
    st = preferences.native_status()
    assert st["loaded"] is False and st["error"] == "`import microcap`: ImportError: test"
