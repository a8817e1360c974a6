"""Thin bpy operators over the logic in flowmdm_blender."""
import bpy

from . import generate, preferences, strips, takes, timeline_io

CLASSES = (*strips.CLASSES, *timeline_io.CLASSES, *generate.CLASSES, *takes.CLASSES,
           *preferences.CLASSES)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.app.handlers.load_pre.append(generate.stop_all_workers)


def unregister() -> None:
    generate.stop_all_workers()
    if generate.stop_all_workers in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(generate.stop_all_workers)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
