"""The strip list's vocabulary help on the bpy module: unknown words marked, known actions offered and set."""
import importlib

import bpy
import pytest

pytestmark = pytest.mark.blender

PACKAGE = "bl_ext.user_default.flowmdm"


class Layout:
    """Records the operators a draw function adds (and checks they exist)."""
    def __init__(self):
        self.operators = []

    def operator(self, idname, text="", **kwargs):
        category, name = idname.split(".")
        assert getattr(getattr(bpy.ops, category), name).get_rna_type() is not None, idname
        props = type("OperatorProperties", (), {})()
        self.operators.append((idname, text, props))
        return props


class Event:
    type, value = 'LEFTMOUSE', 'PRESS'


@pytest.fixture
def demo_prefs(flowmdm_extension):
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    saved = prefs.checkpoint_choice
    prefs.checkpoint_choice = 'DEMO'
    yield prefs
    prefs.checkpoint_choice = saved


def set_strips(scene, texts):
    scene.flowmdm_strips.clear()
    for i, text in enumerate(texts):
        item = scene.flowmdm_strips.add()
        item.text, item.start, item.duration = text, 1 + 60 * i, 60


def test_rows_with_unknown_words_get_a_button_only_with_the_demo_model(flowmdm_scene, demo_prefs):
    vocabulary = importlib.import_module(f"{PACKAGE}.ui.vocabulary")
    set_strips(flowmdm_scene, ["walk forward", "moonwalk across the stage"])
    rows = []
    for index, item in enumerate(flowmdm_scene.flowmdm_strips):
        layout = Layout()
        vocabulary.draw_strip_hint(layout, bpy.context, item, index)
        rows.append(layout.operators)
    assert rows[0] == []
    (idname, _, props), = rows[1]
    assert idname == "flowmdm.strip_known_actions" and props.index == 1
    assert vocabulary.strip_unknown_words(bpy.context, "moonwalk across the stage") == ["moonwalk", "across", "stage"]
    tip = vocabulary.FLOWMDM_OT_strip_known_actions.description(bpy.context, props)
    assert "never saw: moonwalk, across, stage" in tip

    demo_prefs.checkpoint_choice = 'CUSTOM'  # another model: no claims about its vocabulary
    layout = Layout()
    vocabulary.draw_strip_hint(layout, bpy.context, flowmdm_scene.flowmdm_strips[1], 1)
    assert layout.operators == []


def test_the_known_actions_menu_sets_the_strip_text(flowmdm_scene, demo_prefs):
    vocabulary = importlib.import_module(f"{PACKAGE}.ui.vocabulary")
    set_strips(flowmdm_scene, ["walk forward", "moonwalk"])
    layout = Layout()
    vocabulary.draw_known_actions(layout, index=1)
    assert [text for _, text, _ in layout.operators][:3] == ["walk forward", "walk backward", "turn left"]
    assert len(layout.operators) == 15 and all(p.index == 1 for _, _, p in layout.operators)

    assert bpy.ops.flowmdm.strip_known_actions(index=1) == {'FINISHED'}  # headless: makes strip 2 active
    assert flowmdm_scene.flowmdm_strip_index == 1
    assert bpy.ops.flowmdm.strip_set_text(text="side step left") == {'FINISHED'}
    assert [s.text for s in flowmdm_scene.flowmdm_strips] == ["walk forward", "side step left"]
    assert bpy.ops.flowmdm.strip_set_text(text="run", index=0) == {'FINISHED'}
    assert flowmdm_scene.flowmdm_strips[0].text == "run"
    assert flowmdm_scene.flowmdm_strips[1].start == 61  # only the text changes
    with pytest.raises(RuntimeError, match="No strip 5"):
        bpy.ops.flowmdm.strip_set_text(text="run", index=4)


def test_invoke_opens_the_menu_for_that_strip(flowmdm_scene, demo_prefs, monkeypatch):
    vocabulary = importlib.import_module(f"{PACKAGE}.ui.vocabulary")
    set_strips(flowmdm_scene, ["walk forward", "moonwalk"])
    shown = {}

    class WindowManager:
        def popup_menu(self, draw, title="", icon='NONE'):
            shown["title"] = title
            menu = type("Menu", (), {"layout": Layout()})()
            draw(menu, bpy.context)
            shown["operators"] = menu.layout.operators

    class Context:
        scene = flowmdm_scene
        window_manager = WindowManager()
        preferences = bpy.context.preferences

    class Operator:
        index = 1
        execute = vocabulary.FLOWMDM_OT_strip_known_actions.execute

        def report(self, *args):
            raise AssertionError(args)

    result = vocabulary.FLOWMDM_OT_strip_known_actions.invoke(Operator(), Context(), Event())
    assert result == {'FINISHED'} and flowmdm_scene.flowmdm_strip_index == 1
    assert shown["title"] == "Unknown to the demo model: moonwalk"
    assert len(shown["operators"]) == 15 and all(p.index == 1 for _, _, p in shown["operators"])
