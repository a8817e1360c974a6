"""Are torch and friends importable, and installing them into the extension's user folder.

torch is far too large to bundle in the extension zip, so Preferences offers to pip-install it into
`extension_path_user(..., "deps")` (which survives extension upgrades), and only when the user has
allowed online access. Blender's own numpy is pinned so pip never replaces it.
"""
from __future__ import annotations

import importlib.util
import os
import site
import subprocess
import sys

# import name → pip requirement (versions as in the project's requirements.txt)
REQUIREMENTS = {
    "torch": "torch==2.13.0",
    "torchvision": "torchvision==0.28.0",
    "open_clip": "open_clip_torch==4.3.0",
    "tqdm": "tqdm==4.67.1",
}


def addon_package() -> str:
    return __package__.rpartition(".")[0]


def deps_folder(create: bool = False) -> str | None:
    """`<extensions>/.user/<repo>/flowmdm/deps`, or None outside an installed extension."""
    import bpy

    package = addon_package()
    if not package:
        return None
    return bpy.utils.extension_path_user(package, path="deps", create=create)


def activate_deps_folder() -> None:
    """Make packages installed by `install` importable (the folder is ours, not `__file__`-relative)."""
    folder = deps_folder()
    if folder and os.path.isdir(folder) and folder not in sys.path:
        site.addsitedir(folder)
        importlib.invalidate_caches()


def missing_modules() -> list[str]:
    return [name for name in REQUIREMENTS if importlib.util.find_spec(name) is None]


def status_line() -> str:
    missing = missing_modules()
    if not missing:
        import importlib.metadata as metadata
        try:
            return f"Dependencies OK (torch {metadata.version('torch')})"
        except metadata.PackageNotFoundError:
            return "Dependencies OK"
    return f"Missing: {', '.join(missing)} — install them below or start Blender with a Python that has them"


def install_command(folder: str) -> list[str]:
    """The pip command line: only what is missing, Blender's numpy held at its version."""
    import numpy

    packages = [REQUIREMENTS[name] for name in missing_modules()]
    return [sys.executable, "-m", "pip", "install", "--no-cache-dir", "--disable-pip-version-check",
            "--target", folder, f"numpy=={numpy.__version__}", *packages]


def install(log=print) -> None:
    """pip-install the missing packages into the deps folder; needs online access."""
    import bpy

    if not bpy.app.online_access:
        raise PermissionError("Online access is off: allow it in Preferences ▸ System ▸ Network to install "
                              "dependencies, or install torch into Blender's Python yourself.")
    folder = deps_folder(create=True)
    if folder is None:
        raise RuntimeError("Dependencies can only be installed into an installed extension's user folder.")
    subprocess.run([sys.executable, "-m", "ensurepip", "--upgrade"], check=False, capture_output=True)
    command = install_command(folder)
    log(" ".join(command))
    env = dict(os.environ, PYTHONNOUSERSITE="1")
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    for line in process.stdout:
        log(line.rstrip())
    if process.wait() != 0:
        raise RuntimeError(f"pip failed with exit code {process.returncode}; see the log above.")
    activate_deps_folder()
