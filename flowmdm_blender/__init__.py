"""Blender-side core of the FlowMDM extension: plain logic modules plus the bpy glue they need.

Modules without bpy (strips, jobs) are importable anywhere; the rest run inside Blender or the bpy module.
"""
