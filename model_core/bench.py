"""`python -m model_core.bench [--quick]`: speed and memory of the sampler on the two demo timelines.

Full-size official configuration (latent 512, 8 layers, 4×64 heads) with random weights: speed does
not depend on the weights. For each timeline it times guided denoising steps of both kinds
(absolute and relative), a few of each, and extrapolates to full 1000- and 50-step chains with the
dataset's BPE fraction. The baseline is the naive reference: full T×T masked attention and two
unbatched guidance passes per step, in fp32. Peak memory is the resident-set growth during one step.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import platform
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from .diffusion import chain_schedule
from .config import FlowMDMConfig
from .denoiser import FlowMDM
from .precision import resolve_precision
from .bench_editing import print_editing_table
from .guidance import guided_x0, uses_absolute

SCENARIOS = Path(__file__).resolve().parent / "data" / "scenarios"
NAIVE_TIMED_ONCE_ABOVE = 4000  # frames
DEMOS = (("babel", "composition_babel.json", 100), ("humanml", "composition_humanml.json", 150))


def _fixed_mmap_threshold() -> None:
    """Large tensors are mmapped and given back on free, so RSS deltas measure each step alone."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").mallopt(-3, 128 * 1024)  # M_MMAP_THRESHOLD; disables the dynamic threshold


def _rss_bytes() -> int:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class PeakRss:
    """Peak resident-set growth over a block, sampled every 2 ms by a thread."""

    def __enter__(self):
        self.start = self.peak = _rss_bytes()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()
        return self

    def _poll(self):
        while not self._stop.wait(0.002):
            self.peak = max(self.peak, _rss_bytes())

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _rss_bytes())
        self.growth = self.peak - self.start


@dataclass
class Demo:
    name: str
    model: FlowMDM
    x_t: torch.Tensor  # [1, T, J]
    features: torch.Tensor  # [1, S, 512]
    lengths: torch.Tensor  # [1, S]
    guidance: float
    bpe_fraction: float

    @property
    def frames(self) -> int:
        return self.x_t.shape[1]


def build_demo(dataset: str, timeline: str, horizon: int) -> Demo:
    data = json.loads((SCENARIOS / timeline).read_text())
    config = FlowMDMConfig(dataset=dataset, rpe_horizon=horizon, max_total_frames=10000)
    torch.manual_seed(0)
    model = FlowMDM(config).eval()
    lengths = torch.tensor([data["lengths"]])
    x_t = torch.randn(1, int(lengths.sum()), config.feature_dim)
    features = torch.randn(1, lengths.shape[1], config.clip_dim)
    return Demo(f"{dataset} {x_t.shape[1]}", model, x_t, features, lengths, config.guidance, config.bpe_fraction)


def naive_step(demo: Demo, t: torch.Tensor, absolute: bool) -> torch.Tensor:
    """The baseline: naive attention, conditional then unconditional forward, unbatched."""
    demo.model.attention = "naive"
    try:
        cond = demo.model.predict_x0(demo.x_t, t, demo.features, demo.lengths, absolute)
        uncond = demo.model.predict_x0(demo.x_t, t, torch.zeros_like(demo.features), demo.lengths, absolute)
    finally:
        demo.model.attention = "efficient"
    return uncond + demo.guidance * (cond - uncond)


def efficient_step(demo: Demo, t: torch.Tensor, absolute: bool, precision: str) -> torch.Tensor:
    with resolve_precision(precision, "cpu").autocast():
        x0 = guided_x0(demo.model, demo.x_t, t, demo.features, demo.lengths, demo.guidance, absolute)
    return x0.float()


def time_step(step, repeats: int, warmup: bool) -> tuple[float, float, torch.Tensor, int, int]:
    """Fastest wall and process-CPU seconds of `repeats` calls, the output, peak RSS growth and peak RSS.

    The fastest call is the one least disturbed by other processes; CPU time (all threads) is the
    work done, which other processes on a shared machine disturb much less than wall time.
    """
    with torch.inference_mode():
        if warmup:
            step()
        walls, cpus, growth, peak = [], [], 0, 0
        for _ in range(repeats):
            with PeakRss() as rss:
                wall, cpu = time.perf_counter(), time.process_time()
                out = step()
                walls.append(time.perf_counter() - wall)
                cpus.append(time.process_time() - cpu)
            growth, peak = max(growth, rss.growth), max(peak, rss.peak)
    return min(walls), min(cpus), out, growth, peak


def chain_seconds(step_seconds: dict[bool, float], steps: int, fraction: float) -> float:
    """Total chain time from the measured absolute/relative step times and the BPE split."""
    kept = chain_schedule(steps, "ddpm", 1000).timesteps.tolist()
    n_absolute = sum(uses_absolute(int(t), fraction) for t in kept)
    return n_absolute * step_seconds[True] + (steps - n_absolute) * step_seconds[False]


def variants() -> list[str]:
    """fp32, auto, each other reduced precision not already covered by auto, and the naive baseline."""
    auto = resolve_precision("auto", "cpu").name
    others = [f"efficient {p}" for p in ("bf16", "fp16") if p != auto]
    return ["efficient fp32", "efficient auto", *others, "naive fp32"]


def variant_step(demo: Demo, variant: str, t: torch.Tensor, absolute: bool) -> torch.Tensor:
    kind, precision = variant.split()
    return naive_step(demo, t, absolute) if kind == "naive" else efficient_step(demo, t, absolute, precision)


def measure(demo: Demo, variant: str, repeats: int) -> dict:
    """Step seconds, outputs and peak RSS growth for an absolute (t=900) and a relative (t=500) step.

    The naive baseline on long timelines (tens of seconds per step) is timed once.
    """
    if variant.startswith("naive") and demo.frames > NAIVE_TIMED_ONCE_ABOVE:
        repeats = 1
    seconds, cpu_seconds, outputs, growth, peak = {}, {}, {}, 0, 0
    for absolute in (True, False):
        t = torch.tensor([900 if absolute else 500])
        seconds[absolute], cpu_seconds[absolute], outputs[absolute], mem, top = time_step(
            lambda: variant_step(demo, variant, t, absolute), repeats, warmup=not variant.startswith("naive"))
        growth, peak = max(growth, mem), max(peak, top)
    return dict(seconds=seconds, cpu_seconds=cpu_seconds, outputs=outputs, growth=growth, peak=peak)


def print_speed_table(demo: Demo, repeats: int) -> None:
    results = {variant: measure(demo, variant, repeats) for variant in variants()}
    reference = results["efficient fp32"]["outputs"]
    baseline = results["naive fp32"]
    for variant, result in results.items():
        deviation = max(float((result["outputs"][a] - reference[a]).abs().max()) for a in (True, False))
        label = variant.replace("auto", f"auto={resolve_precision('auto', 'cpu').name}")
        row = f"{demo.name:<13}{label:<20}{result['seconds'][True]:>9.3f}{result['seconds'][False]:>9.3f}"
        for steps, width in ((1000, 11), (50, 10)):
            total = chain_seconds(result["seconds"], steps, demo.bpe_fraction)
            row += f"{total / steps:>{width}.3f}{demo.frames / total:>10.2f}"
        speedups = [chain_seconds(baseline[key], 1000, demo.bpe_fraction)
                    / chain_seconds(result[key], 1000, demo.bpe_fraction) for key in ("seconds", "cpu_seconds")]
        row += "".join(f"{x:>8.2f}x" for x in speedups)
        row += f"{result['growth'] / 2**20:>9.0f}{deviation:>11.1e}"
        print(row, flush=True)
    peaks = ", ".join(f"{v.split()[1]} {r['peak'] / 2**20:.0f} MB" for v, r in results.items() if v.startswith("eff"))
    print(f"{'':<13}whole-process peak RSS during the efficient steps: {peaks}", flush=True)


def print_memory_scaling(horizon: int = 100) -> None:
    """Peak RSS growth of one guided relative fp32 step as T grows (H fixed): linear, not quadratic."""
    print(f"\nMemory growth with T (babel config, H = {horizon}, one guided relative fp32 step, peak RSS growth):")
    config = FlowMDMConfig(dataset="babel", rpe_horizon=horizon, max_total_frames=20000)
    torch.manual_seed(0)
    model = FlowMDM(config).eval()
    for variant, sizes in (("efficient", (1000, 2000, 4000, 8000)), ("naive", (1000, 2000, 4000))):
        cells = []
        for frames in sizes:
            lengths = torch.tensor([[frames // 4] * 4])
            demo = Demo("", model, torch.randn(1, frames, config.feature_dim),
                        torch.randn(1, 4, config.clip_dim), lengths, 1.5, 0.125)
            _, _, _, growth, _ = time_step(lambda: variant_step(demo, f"{variant} fp32", torch.tensor([500]), False),
                                     1, warmup=False)
            cells.append(f"T={frames}: {growth / 2**20:.0f} MB ({growth / frames / 1024:.0f} KB/frame)")
        print(f"  {variant:<10}" + "; ".join(cells), flush=True)


def run(quick: bool) -> None:
    _fixed_mmap_threshold()
    repeats = 1 if quick else 3
    auto = resolve_precision("auto", "cpu").name
    print(f"FlowMDM sampler benchmark: random weights, official full-size config (latent 512, 8 layers, 4x64 "
          f"heads); {platform.machine()} CPU, {torch.get_num_threads()} torch threads, torch {torch.__version__}, "
          f"auto precision = {auto}")
    print(f"Load average before the run: {open('/proc/loadavg').read().split()[0]} (timings are wall clock).")
    print(f"Each row times {repeats} guided step(s) of each kind, keeping the fastest (APE = absolute step "
          f"with the segment mask, t=900; RPE = relative step, t=500), and EXTRAPOLATES to whole chains "
          f"with the dataset's BPE fraction (1000 steps: official; 50 steps: respaced). The naive baseline "
          f"is timed once on timelines over {NAIVE_TIMED_ONCE_ABOVE} frames.")
    print("naive = full TxT masked attention + two unbatched guidance passes (fp32), the baseline; efficient = "
          "banded attention + one batched guidance pass.\n")
    header = (f"{'timeline':<13}{'variant':<20}{'APE s':>9}{'RPE s':>9}{'1000:s/st':>11}{'frames/s':>10}"
              f"{'50:s/st':>10}{'frames/s':>10}{'speedup':>9}{'cpu-sp.':>9}{'peak MB':>9}{'max|dx0|':>11}")
    print(header)
    print("-" * len(header))
    for dataset, timeline, horizon in DEMOS:
        print_speed_table(build_demo(dataset, timeline, horizon), repeats)
    print("frames/s = frames of finished motion per second of the whole chain; speedup = naive chain time / "
          "variant chain time (1000 steps, wall clock); cpu-sp. = the same in process CPU time; peak MB = peak RSS growth during one step; max|dx0| = largest "
          "deviation of the guided x0 from efficient fp32.")
    print_memory_scaling()
    print_editing_table()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m model_core.bench", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="one timed step per kind instead of three")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's choice)")
    parser.add_argument("--editing", action="store_true", help="only the editing table (regenerate one strip)")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.editing:
        print_editing_table()
    else:
        run(args.quick)


if __name__ == "__main__":
    main()
