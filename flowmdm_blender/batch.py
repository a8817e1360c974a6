"""Headless batch: timeline JSON files → .blend scenes (and preview renders), with the extension's code.

From the repository root, with the project's environment (bpy module):

    python -m flowmdm_blender.batch TIMELINE.json --out scene.blend [--render preview.png]
        [--render-anim out.mp4] [--checkpoint P] [--clip P] [--steps N] [--seed S] [--device D]
    python -m flowmdm_blender.batch timelines/ --out scenes/ [--render previews/] [--shard 1/4]

Without a timeline the bundled demo timeline is used. Run this way, the command first installs the
repository as the `flowmdm` extension in a temporary Blender user folder and enables it, so batch
jobs run exactly the code animators run. Inside Blender, with the extension installed:

    blender -b --python-expr "import sys; from bl_ext.user_default.flowmdm.flowmdm_blender import batch; \
sys.exit(batch.main(sys.argv[sys.argv.index('--') + 1:]))" -- TIMELINE.json --out scene.blend

Existing outputs are never replaced unless --overwrite is given.
"""
from __future__ import annotations

import argparse
import importlib
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from . import batch_character
from .engine import submodule

EXTENSION_MODULE = "bl_ext.user_default.flowmdm"
REPO_ROOT = Path(__file__).resolve().parents[1]
DEMO_TIMELINE = REPO_ROOT / "model_core" / "data" / "scenarios" / "demo_timeline.json"


class BatchError(Exception):
    """Bad arguments or files, reported as one line with exit code 2."""


@dataclass
class Job:
    timeline: Path
    blend: Path
    render: Path | None = None
    animation: Path | None = None

    def outputs(self) -> list[Path]:
        return [p for p in (self.blend, self.render, self.animation) if p is not None]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m flowmdm_blender.batch",
                                     description="Compose FlowMDM timelines into animated .blend scenes, headless.")
    parser.add_argument("timeline", nargs="?", type=Path,
                        help="timeline JSON, or a folder of them (default: the bundled demo timeline)")
    parser.add_argument("--out", type=Path, required=True, help=".blend file, or a folder when TIMELINE is a folder")
    parser.add_argument("--render", type=Path, help="preview PNG (a folder in folder mode)")
    parser.add_argument("--render-anim", type=Path, help="animation MP4 (a folder in folder mode)")
    parser.add_argument("--smpl", type=Path, help="SMPL/SMPL-H model file: exact rest joints and a body mesh")
    submodule("cli_options").add_sampling_arguments(parser, seed=42, device="auto")
    parser.add_argument("--fps", type=float, help="scene frame rate (default: the model's)")
    parser.add_argument("--shard", help="i/n: process only the i-th of n slices of a folder (1 ≤ i ≤ n)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    batch_character.add_arguments(parser)  # --target-rig, --foot-lock, --export
    return parser


def parse_shard(text: str | None) -> tuple[int, int]:
    if text is None:
        return 1, 1
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise BatchError(f"--shard {text!r}: expected i/n, e.g. --shard 2/4") from None
    if not 1 <= index <= count:
        raise BatchError(f"--shard {text!r}: i must be between 1 and n")
    return index, count


def plan_jobs(args) -> tuple[list[Job], list[Job]]:
    """(jobs to run, jobs skipped because their outputs exist). Raises BatchError for bad input."""
    timeline = args.timeline or DEMO_TIMELINE
    if args.steps < 1:
        raise BatchError(f"--steps must be at least 1, got {args.steps}")
    batch_character.check(args, BatchError)
    if timeline.is_dir():
        index, count = parse_shard(args.shard)
        files = sorted(timeline.glob("*.json"))
        if not files:
            raise BatchError(f"{timeline} holds no .json timelines")
        if args.out.suffix == ".blend":
            raise BatchError(f"--out {args.out}: give a folder when TIMELINE is a folder")
        jobs = [Job(f, args.out / f"{f.stem}.blend",
                    args.render / f"{f.stem}.png" if args.render else None,
                    args.render_anim / f"{f.stem}.mp4" if args.render_anim else None)
                for f in files[index - 1::count]]
    elif timeline.is_file():
        if args.shard is not None:
            raise BatchError("--shard splits a folder of timelines; TIMELINE is a single file")
        if args.out.suffix != ".blend":
            raise BatchError(f"--out {args.out}: expected a .blend file path")
        jobs = [Job(timeline, args.out, args.render, args.render_anim)]
    else:
        raise BatchError(f"timeline not found: {timeline}")
    if args.overwrite:
        return jobs, []
    todo = [job for job in jobs if not any(p.exists() for p in job.outputs())]
    skipped = [job for job in jobs if job not in todo]
    if skipped and timeline.is_file():
        existing = next(p for p in skipped[0].outputs() if p.exists())
        raise BatchError(f"{existing} exists; pass --overwrite to replace it")
    return todo, skipped


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        jobs, skipped = plan_jobs(args)
    except BatchError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for job in skipped:
        print(f"skip {job.timeline.name}: {job.blend} exists (pass --overwrite to replace it)")
    if not jobs:
        print("nothing to do")
        return 0
    if __package__.partition(".")[0] == "flowmdm_blender":  # `python -m`: not yet inside the extension
        return _run_as_extension(args, jobs)
    return run_jobs(args, jobs)


def _run_as_extension(args, jobs: list[Job]) -> int:
    """Install this repository as the `flowmdm` extension, enable it, and run the jobs there.

    In a fresh process the extension goes into a temporary Blender user folder (removed afterwards);
    when bpy is already imported, into that session's own user extensions, as a link, for the run.
    """
    user_folder = None
    if "bpy" not in sys.modules:
        user_folder = tempfile.mkdtemp(prefix="flowmdm-batch-")
        os.environ["BLENDER_USER_RESOURCES"] = user_folder  # read when bpy is first imported
    import bpy
    import addon_utils  # importable only after bpy

    repo = Path(bpy.utils.user_resource('EXTENSIONS')) / "user_default"
    repo.mkdir(parents=True, exist_ok=True)
    link = repo / "flowmdm"
    made_link = not os.path.lexists(link)
    if made_link:
        link.symlink_to(REPO_ROOT, target_is_directory=True)
    was_enabled = EXTENSION_MODULE in bpy.context.preferences.addons
    try:
        if not was_enabled:
            addon_utils.enable(EXTENSION_MODULE, default_set=True, handle_error=_raise)
        installed = importlib.import_module(f"{EXTENSION_MODULE}.flowmdm_blender.batch")
        return installed.run_jobs(args, [installed.Job(**vars(job)) for job in jobs])
    finally:
        if not was_enabled and user_folder is None:
            addon_utils.disable(EXTENSION_MODULE, default_set=True)
        if made_link:
            link.unlink()
        if user_folder is not None:
            shutil.rmtree(user_folder, ignore_errors=True)


def _raise(error):
    raise error


def _progress_bar(name: str):
    """A tqdm bar fed by the generate progress callback (plain lines without tqdm)."""
    try:
        from tqdm import tqdm
    except ImportError:
        return None, lambda p: print(f"{name}: step {p.step}/{p.total}", file=sys.stderr)
    bar = tqdm(desc=name, unit="step", file=sys.stderr)

    def update(progress):
        bar.total = progress.total
        bar.n = progress.step
        bar.refresh()
    return bar, update


def run_jobs(args, jobs: list[Job]) -> int:
    """Generate every job in this Blender session; 0 when all succeed, 1 if any failed."""
    from . import generate, model_cache

    settings = generate.Settings(
        checkpoint=str(args.checkpoint or generate.bundled_checkpoint()),
        clip_path=str(args.clip) if args.clip else None, device=args.device, steps=args.steps,
        guidance=args.guidance, bpe_fraction=args.bpe_fraction,
        smpl_model_path=str(args.smpl) if args.smpl else None)
    try:
        model = model_cache.get_model(settings.checkpoint, settings.clip_path, model_cache.resolve_device(settings.device))
    except Exception as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    failures = 0
    for job in jobs:
        try:
            run_job(job, args, settings, float(model.config.fps))
        except Exception as error:  # one bad timeline must not stop a folder
            print(f"error: {job.timeline.name}: {error}", file=sys.stderr)
            failures += 1
    return 1 if failures else 0


def run_job(job: Job, args, settings, model_fps: float) -> None:
    import bpy

    from . import generate, properties, render, timeline_io

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.preferences.filepaths.save_version = 0  # no .blend1 backups beside batch outputs
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = _fps_pair(args.fps or model_fps)
    strips = timeline_io.read_timeline_file(str(job.timeline), properties.scene_fps(scene), model_fps, scene_start=1)
    properties.write_strips(scene, strips, 0)
    scene.flowmdm.seed = args.seed
    bar, on_progress = _progress_bar(job.timeline.stem)
    try:
        info = generate.generate_blocking(scene, settings, on_progress)
    finally:
        if bar is not None:
            bar.close()
    batch_character.apply(args, scene, job)
    job.blend.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(job.blend), check_existing=False)
    if job.render is not None:
        print(f"rendered {render.render_preview(scene, job.render)}")
    if job.animation is not None:
        print(f"rendered {render.render_animation(scene, job.animation)}")
    if job.render is not None or job.animation is not None:
        bpy.ops.wm.save_as_mainfile(filepath=str(job.blend), check_existing=False)  # with the render camera
    print(f"wrote {job.blend} ({info.action_name}, frames {info.frame_start}–{info.frame_end})")


def _fps_pair(fps: float) -> tuple[int, float]:
    """Blender stores fps as an integer over a base (29.97 = 30 / 1.001)."""
    whole = max(1, round(fps))
    return whole, whole / fps


if __name__ == "__main__":
    sys.exit(main())
