"""Test isolation: no network, and Blender's user folders and caches in a temp tree.

These variables must be set before anything imports bpy or open_clip, so they live here.
"""
import os
import tempfile

_ISOLATED = tempfile.mkdtemp(prefix="flowmdm-tests-")
os.environ["HF_HUB_OFFLINE"] = "1"
os.environ["BLENDER_USER_RESOURCES"] = os.path.join(_ISOLATED, "blender-user")
os.environ["XDG_CACHE_HOME"] = os.path.join(_ISOLATED, "cache")
