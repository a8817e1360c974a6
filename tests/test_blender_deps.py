"""The dependency install writes only into the extension's user folder, never Blender's Python."""
import importlib
import io
import os
import sys

import bpy
import pytest

pytestmark = pytest.mark.blender
PACKAGE = "bl_ext.user_default.flowmdm"


@pytest.fixture
def deps(flowmdm_extension, monkeypatch):
    module = importlib.import_module(f"{PACKAGE}.flowmdm_blender.deps")
    monkeypatch.setattr(module, "STATE", {"status": "idle", "log": [], "error": ""})
    return module


def _under(path, folder):
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return os.path.commonpath([path, folder]) == folder


@pytest.mark.parametrize("build, index", [('CPU', "/whl/cpu"), ('CUDA', "/whl/cu")])
def test_the_command_targets_the_extension_folder_only(deps, build, index):
    folder = deps.deps_folder(create=True)
    assert folder == bpy.utils.extension_path_user(PACKAGE, path="deps")
    assert not _under(folder, bpy.utils.resource_path('LOCAL')) and not _under(folder, sys.prefix)
    command = deps.install_command(folder, build)
    assert "ensurepip" not in " ".join(command)
    assert command[command.index("--target") + 1] == folder
    assert index in command[command.index("--index-url") + 1]
    assert "--user" not in command and "torch==2.13.0" not in command  # torch is there already here


def test_without_a_pip_module_pip_runs_from_the_bundled_wheel(deps, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pip" else real(name, *a))
    runner = deps.pip_runner()
    assert runner[0] == sys.executable and runner[1].endswith(".whl" + os.sep + "pip")
    assert "ensurepip" in runner[1] and os.path.isfile(runner[1][:-len(os.sep + "pip")])


class FailingPip:
    """Stands in for the pip process: prints a few lines and fails."""
    def __init__(self, command, **kwargs):
        self.command, self.returncode = command, 1
        self.stdout = io.StringIO("Looking in indexes: https://download.pytorch.org/whl/cpu\n"
                                  "ERROR: No matching distribution found for torch==2.13.0\n")

    def wait(self):
        return self.returncode


def test_install_never_bootstraps_pip_and_shows_the_error_in_the_preferences(deps, monkeypatch):
    ran = []
    monkeypatch.setattr(deps, "_online_access", lambda: True)
    monkeypatch.setattr(deps, "missing_modules", lambda: ["torch"])
    monkeypatch.setattr(deps.subprocess, "run", lambda command, **kw: ran.append(command))
    monkeypatch.setattr(deps.subprocess, "Popen", lambda command, **kw: ran.append(command) or FailingPip(command))
    with pytest.raises(RuntimeError, match="No matching distribution found for torch"):
        deps.install(lambda line: None, 'CPU')
    assert len(ran) == 1 and "ensurepip" not in " ".join(ran[0]) and "torch==2.13.0" in ran[0]
    assert deps.STATE["status"] == "failed" and "No matching distribution" in deps.STATE["error"]

    from test_blender_operators import PreferencesDrawer, RecordingLayout
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    layout = RecordingLayout()
    type(prefs).draw(PreferencesDrawer(prefs, layout), bpy.context)
    assert "torch_build" in layout.log["props"]
    assert "Installing the dependencies failed:" in layout.log["labels"]
    assert any("No matching distribution found for torch" in text for text in layout.log["labels"])
    enum = type(prefs).bl_rna.properties["torch_build"].enum_items
    assert "MB" in enum['CPU'].name and "GB" in enum['CUDA'].name  # the download size is said


def test_the_folder_and_what_its_pth_files_add_leave_sys_path_again(deps, tmp_path, monkeypatch):
    folder = tmp_path / "deps"
    extra = tmp_path / "extra"
    folder.mkdir()
    extra.mkdir()
    (folder / "more.pth").write_text(str(extra) + "\n")
    monkeypatch.setattr(deps, "deps_folder", lambda create=False: str(folder))
    deps.activate_deps_folder()
    assert str(folder) in sys.path and str(extra) in sys.path
    deps.deactivate_deps_folder()
    assert str(folder) not in sys.path and str(extra) not in sys.path
