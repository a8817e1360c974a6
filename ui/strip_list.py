"""The strip list row: text, start and duration in one line."""
import bpy

from .vocabulary import draw_strip_hint


class FLOWMDM_UL_strips(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_property, index=0, flt_flag=0):
        row = layout.row(align=True)
        row.prop(item, "text", text="", emboss=False, icon='SEQ_STRIP_META')
        draw_strip_hint(row, context, item, index)
        sub = row.row(align=True)
        sub.ui_units_x = 6
        sub.prop(item, "start", text="")
        sub.prop(item, "duration", text="")


CLASSES = (FLOWMDM_UL_strips,)
