"""Generation progress in the status bar, with a Cancel button."""
import bpy


def draw_status(self, context):
    job = context.window_manager.flowmdm_job
    if not job.running:
        return
    row = self.layout.row(align=True)
    if hasattr(row, "progress"):
        row.progress(factor=job.progress, type='BAR', text=f"FlowMDM · {job.status}")
    else:
        row.label(text=f"FlowMDM · {job.status}")
    row.operator("flowmdm.cancel", text="", icon='CANCEL')


def register() -> None:
    bpy.types.STATUSBAR_HT_header.append(draw_status)


def unregister() -> None:
    bpy.types.STATUSBAR_HT_header.remove(draw_status)
