"""`python -m model_core compose TIMELINE.json --out motion.npz`: a timeline file → a motion .npz.

Every error ends as one line on stderr and exit code 2 (`--traceback` shows the full stack instead).
"""
from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from .cli_options import add_sampling_arguments
from .demo import DEMO_CHECKPOINT
from .safe_output import atomic_output, check_output
from .timeline import load_timeline


def default_checkpoint() -> Path:
    if not DEMO_CHECKPOINT.is_file():
        raise FileNotFoundError(
            f"no --checkpoint given and the bundled demo model is missing ({DEMO_CHECKPOINT}); pass "
            "--checkpoint PATH to an official FlowMDM model*.pt (with its args.json beside it) or to a "
            "checkpoint trained by this project")
    return DEMO_CHECKPOINT


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m model_core",
                                     description="FlowMDM human motion composition engine")
    commands = parser.add_subparsers(dest="command", required=True)
    compose = commands.add_parser("compose", help="generate one motion for a timeline JSON file",
                                  description='TIMELINE.json holds {"text": [...], "lengths": [...]}, '
                                              "lengths in the model's frames (30 fps Babel, 20 fps HumanML3D).")
    compose.add_argument("timeline", type=Path, help="timeline JSON file")
    compose.add_argument("--out", type=Path, required=True, help="output .npz (never replaced without --overwrite)")
    compose.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    add_sampling_arguments(compose, seed=0, device="cpu")
    compose.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16", "fp16"))
    compose.add_argument("--sampler", default="ddpm", choices=("ddpm", "ddim"))
    compose.add_argument("--traceback", action="store_true", help="show the full stack on errors")
    return parser


def _model_frames(segments, timeline_fps, model_fps):
    """Lengths written at another fps (e.g. by the Blender exporter) are converted to the model's."""
    if timeline_fps is None or timeline_fps == model_fps:
        return segments
    print(f"note: timeline at {timeline_fps:g} fps converted to the model's {model_fps:g} fps", file=sys.stderr)
    return [(text, max(1, round(frames * model_fps / timeline_fps))) for text, frames in segments]


def _inputs(args: argparse.Namespace) -> list[Path]:
    """Every file the command reads (timeline, checkpoint, CLIP, ...): --out may be none of them."""
    return [value for name, value in vars(args).items() if name != "out" and isinstance(value, Path)]


def _checked_out(args: argparse.Namespace) -> Path:
    checkpoint = args.checkpoint if args.checkpoint is not None else DEMO_CHECKPOINT
    return check_output(args.out, [*_inputs(args), checkpoint, checkpoint.parent / "args.json"], args.overwrite)


def _save(motion, args: argparse.Namespace) -> None:
    """Temporary file beside --out, renamed into place (no-clobber unless --overwrite)."""
    _checked_out(args)
    with atomic_output(args.out, overwrite=args.overwrite) as temporary:
        motion.save_npz(temporary)


def run_compose(args: argparse.Namespace) -> None:
    _checked_out(args)  # before any work: an existing file, a link or an input is refused at once
    timeline = load_timeline(args.timeline)  # a bad file fails before torch loads

    from tqdm import tqdm

    from .checkpoint import load_model
    from .composition import compose, resolve_device

    device = resolve_device(args.device)
    checkpoint = args.checkpoint if args.checkpoint is not None else default_checkpoint()
    model = load_model(checkpoint, clip_path=args.clip, device=str(device))
    segments = _model_frames(timeline.segments, timeline.fps, model.config.fps)
    with tqdm(total=args.steps, desc="denoising", unit="step", file=sys.stderr, dynamic_ncols=True) as bar:
        motion = compose(model, segments, steps=args.steps, guidance=args.guidance,
                         bpe_fraction=args.bpe_fraction, seed=args.seed, device=device,
                         precision=args.precision, sampler=args.sampler,
                         progress=lambda step, total: bar.update(step - bar.n))
    _save(motion, args)
    frames = len(motion.joints)
    print(f"wrote {args.out}: {frames} frames ({frames / motion.fps:.1f} s at {motion.fps:g} fps), "
          f"{len(motion.texts)} segments")


def _one_line_warning(message, category, filename, lineno, line=None):
    return f"warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    default_format, warnings.formatwarning = warnings.formatwarning, _one_line_warning
    try:
        run_compose(args)
    except KeyboardInterrupt:
        print("cancelled", file=sys.stderr)
        return 130
    except Exception as error:  # noqa: BLE001 — the CLI's contract is one clear line, not a stack
        if args.traceback:
            raise
        print(f"error: {error}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = default_format
    return 0
