"""Thin bpy operators over the logic in flowmdm_blender."""
import bpy

from . import generate, preferences, rig, strips, takes, timeline_io

CLASSES = (*strips.CLASSES, *timeline_io.CLASSES, *generate.CLASSES, *takes.CLASSES,
           *preferences.CLASSES)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    rig.register()  # the Character section's settings and operators (issue 9)
    bpy.app.handlers.load_pre.append(generate.stop_all_workers)
    bpy.app.handlers.load_post.append(generate.reset_job_state)


def unregister() -> None:
    generate.stop_all_workers()
    rig.unregister()
    for handlers, handler in ((bpy.app.handlers.load_pre, generate.stop_all_workers),
                              (bpy.app.handlers.load_post, generate.reset_job_state)):
        if handler in handlers:
            handlers.remove(handler)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
