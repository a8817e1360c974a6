"""Generate a take from the strips: a worker thread composes, a modal timer applies the result.

invoke() snapshots the scene and starts the worker; modal() drains its queue on each 0.1 s TIMER
event, shows progress, and applies the result on the main thread. ESC or the Cancel operator stops
the worker between denoising steps and leaves the scene untouched. execute() (background mode,
scripts, batch) runs the same steps synchronously. When some strips changed since the active take,
invoke() first asks "Changed strips only" or "Everything" (`mode`). The edit operators
(operators/editing.py) share all of this through GenerationOperator and differ in make_request().
"""
import bpy
from bpy.app.handlers import persistent
from bpy.props import BoolProperty, EnumProperty

from ..flowmdm_blender import jobs, preferences

TIMER_INTERVAL_S = 0.1
RUNNERS = []  # running workers (plain objects, not operators): Cancel and unregister() stop them
# Running modal operators. Without an event loop (background mode) nothing calls modal(), so a
# scripted driver that asked for `interactive=True` finds the operator here and pumps it itself.
MODAL = []


def _settings(context):
    from ..flowmdm_blender import generate
    return generate.settings_from_preferences(preferences.get(context))


def _job_state(context):
    return context.window_manager.flowmdm_job


def _reset_job(job, status=""):
    job.running, job.progress, job.step, job.total, job.seconds_left, job.status = False, 0.0, 0, 0, -1.0, status


def _report_error(op, context, error: BaseException) -> None:
    message = str(error) or type(error).__name__
    _job_state(context).error = message
    op.report({'ERROR'}, message)


def _redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in {'VIEW_3D', 'DOPESHEET_EDITOR', 'PREFERENCES', 'STATUSBAR'}:
                area.tag_redraw()


class GenerationOperator(bpy.types.Operator):
    """The worker, modal timer, progress, Esc cancel and take writing shared by Generate and the edit
    operators (operators/editing.py); each says what it runs in make_request(). Not registered itself:
    Blender cannot subclass a registered operator."""
    bl_options = {'REGISTER', 'UNDO'}

    interactive: BoolProperty(
        name="Interactive", options={'HIDDEN', 'SKIP_SAVE'}, default=False,
        description="Use the worker thread and modal timer even in background mode (scripted drivers, tests)")

    @classmethod
    def poll(cls, context):
        return context.scene is not None and not RUNNERS

    def make_request(self, context):
        """The request to run (plain values); each operator says what it runs."""
        raise NotImplementedError

    def execute(self, context):
        if self.interactive:
            return self._start(context)
        from ..flowmdm_blender import generate
        _job_state(context).error = ""
        return self._finish(context, lambda: generate.generate_blocking(
            context.scene, _settings(context), request=self.make_request(context)))

    def invoke(self, context, event):
        return self._start(context)

    def _start(self, context):
        """Snapshot the scene, start the worker and the modal timer."""
        from ..flowmdm_blender import generate
        job = _job_state(context)
        job.error = ""
        try:
            self._request = self.make_request(context)
            cancelled = generate.cancelled_error()
        except Exception as error:
            _report_error(self, context, error)
            return {'CANCELLED'}
        request = self._request
        self._runner = jobs.JobRunner(lambda progress, cancel: generate.run_request(request, progress, cancel),
                                      cancelled).start()
        _reset_job(job, "Loading model…")
        job.running = True
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_INTERVAL_S, window=context.window)
        wm.modal_handler_add(self)
        RUNNERS.append(self._runner)
        MODAL.append(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC' and event.value in {'PRESS', 'NOTHING'}:
            self._runner.cancel()
            _job_state(context).status = "Cancelling…"
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        latest, final = self._runner.drain()
        job = _job_state(context)
        if latest is not None and not self._runner.cancel_event.is_set():
            job.step, job.total, job.progress = latest.step, latest.total, latest.fraction
            left = latest.seconds_left
            job.seconds_left = -1.0 if left is None else left
            job.status = f"Step {latest.step}/{latest.total}" + ("" if left is None else f" · {left:.0f} s left")
        _redraw(context)
        if final is None:
            return {'RUNNING_MODAL'}
        self._stop(context)
        if isinstance(final, jobs.Stopped):
            _reset_job(job, "Cancelled: the scene is unchanged")
            self.report({'WARNING'}, job.status)
            return {'CANCELLED'}
        if isinstance(final, jobs.Failed):
            _reset_job(job)
            print(final.traceback)
            _report_error(self, context, final.error)
            return {'CANCELLED'}
        return self._apply(context, final.result)

    def _apply(self, context, result):
        from ..flowmdm_blender import generate
        job = _job_state(context)
        scene = bpy.data.scenes.get(self._request.scene_name)
        if scene is None:
            _reset_job(job)
            _report_error(self, context, RuntimeError(f"Scene '{self._request.scene_name}' was removed during generation."))
            return {'CANCELLED'}
        return self._finish(context, lambda: generate.apply_result(scene, self._request, result))

    def _finish(self, context, write_take):
        """Write the take on the main thread; an error is shown to the user, never swallowed."""
        job = _job_state(context)
        try:
            name = write_take().action_name
        except Exception as error:
            _reset_job(job)
            _report_error(self, context, error)
            return {'CANCELLED'}
        _reset_job(job, f"{name} written")
        self.report({'INFO'}, job.status)
        return {'FINISHED'}

    def _stop(self, context):
        context.window_manager.event_timer_remove(self._timer)
        if self._runner in RUNNERS:
            RUNNERS.remove(self._runner)
        if self in MODAL:
            MODAL.remove(self)

    def cancel(self, context):
        """Blender ends the operator (window closed, file loaded): stop the worker, keep the scene."""
        self._runner.cancel()
        self._stop(context)
        _reset_job(_job_state(context), "Cancelled")


class FLOWMDM_OT_generate(GenerationOperator):
    """Compose motion for the strips with FlowMDM and key it as a new take (ESC cancels)"""
    bl_idname = "flowmdm.generate"
    bl_label = "Generate Motion"

    mode: EnumProperty(
        name="Regenerate", options={'SKIP_SAVE'}, default='ALL',
        description="What to generate when strips changed since the active take (unset: changed strips only "
                    "when some, not all, changed)",
        items=(('CHANGED', "Changed strips only", "Keep every unchanged strip of the active take; regenerate the "
                                                  "changed ones (locked strips never)"),
               ('ALL', "Everything", "Generate every strip anew (locked strips keep their motion)")))

    def make_request(self, context):
        """Generate's request: everything, or the strips changed since the active take (`mode`)."""
        from ..flowmdm_blender import edit_requests
        if not self.properties.is_property_set("mode"):
            self.mode = edit_requests.default_mode(context.scene)
        return edit_requests.generate_request(context.scene, _settings(context), self.mode)

    def invoke(self, context, event):
        from ..flowmdm_blender import edit_requests
        if not self.properties.is_property_set("mode") \
                and edit_requests.default_mode(context.scene) == 'CHANGED':
            self.mode, self.interactive = 'CHANGED', True  # the dialog's OK runs execute(): keep it in the background
            return context.window_manager.invoke_props_dialog(self)
        return self._start(context)

    def draw(self, context):
        self.layout.label(text="Some strips changed since the active take.")
        self.layout.prop(self, "mode", expand=True)


class FLOWMDM_OT_cancel(bpy.types.Operator):
    """Stop the running generation after the current denoising step; the scene stays as it was"""
    bl_idname = "flowmdm.cancel"
    bl_label = "Cancel Generation"

    @classmethod
    def poll(cls, context):
        return bool(RUNNERS)

    def execute(self, context):
        for runner in RUNNERS:
            runner.cancel()
        _job_state(context).status = "Cancelling…"
        return {'FINISHED'}


@persistent
def stop_all_workers(*_args) -> None:
    """Cancel and join every worker (unregister, file load): threads must not outlive their scene."""
    for runner in list(RUNNERS):
        runner.cancel()
        runner.join(timeout=30)
    RUNNERS.clear()
    MODAL.clear()


@persistent
def reset_job_state(*_args) -> None:
    """After a file load no worker runs, whatever the (saved) window manager says."""
    for wm in bpy.data.window_managers:
        _reset_job(wm.flowmdm_job)
        wm.flowmdm_job.error = ""


CLASSES = (FLOWMDM_OT_generate, FLOWMDM_OT_cancel)
