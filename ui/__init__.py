"""Panels, the strip list, the Timeline overlay and the status-bar progress."""
import bpy

from . import overlay, panels, rig_panel, status_bar, strip_list, vocabulary

CLASSES = (*strip_list.CLASSES, *vocabulary.CLASSES, *panels.CLASSES, *rig_panel.CLASSES)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    overlay.register()
    status_bar.register()


def unregister() -> None:
    status_bar.unregister()
    overlay.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
