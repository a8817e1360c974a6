"""Command line: train FlowMDM on the procedural corpus, Babel or HumanML3D.

    python -m model_core.training --preset demo --out model_core/data/demo_model.pt
    python -m model_core.training --dataset humanml --data-dir dataset/HumanML3D --clip ViT-B-32.pt --out run.pt
    python -m model_core.training ... --resume        # continue the run stored at --out
    python -m model_core.training --preset demo2 --init-from model_core/data/demo_model.pt --out demo2.pt
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from .. import demo
from ..checkpoint import load_checkpoint, read_train_state, train_state_path
from ..loaded_model import LoadedModel
from ..corpus.phrases import PHRASINGS, split_words
from ..network.config import FlowMDMConfig
from ..network.denoiser import FlowMDM
from ..text import build_text_encoder
from ..text.learned import LearnedTextConfig, LearnedTextEncoder
from .loop import TrainConfig, train
from .warm_start import warm_start


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m model_core.training", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=("demo", "demo2", "tiny", "official"), default="demo",
                   help="model size: the first bundled demo model, demo2 (same denoiser, rich phrasings and a "
                   "character n-gram text encoder), a tiny test model, or the official 512x8")
    p.add_argument("--phrasing", choices=PHRASINGS, help="corpus texts: the fixed phrasings or the rich generator "
                   "(default: rich for --preset demo2, fixed otherwise)")
    p.add_argument("--dataset", choices=("procedural", "babel", "humanml"), default="procedural")
    p.add_argument("--data-dir", type=Path, help="Babel folder (babel-smplh-30fps-male + babel-teach) or "
                                                 "the HumanML3D release folder")
    p.add_argument("--clip", type=Path, help="CLIP ViT-B/32 weights (Babel / HumanML3D training)")
    p.add_argument("--sequences", type=int, default=demo.CORPUS_SEQUENCES, help="procedural corpus size")
    p.add_argument("--corpus-seed", type=int, default=demo.CORPUS_SEED)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--anneal-steps", type=int, default=0, metavar="N",
                   help="decay the learning rate linearly to 0 over the last N of --steps (0 = constant); "
                   "can be added when resuming a constant-rate run")
    p.add_argument("--seed", type=int, default=demo.TRAIN_SEED)
    p.add_argument("--save-every", type=int, default=500)
    p.add_argument("--log-every", type=int, default=100)
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument("--root-weight", type=float, default=1.0,
                   help="loss weight of the root channels (where the body goes and faces) relative to the "
                   "others; 1 = the official plain mean")
    p.add_argument("--lambda-fc", type=float, default=0.0, help="foot contact loss weight: predicted feet should "
                   "not move where the training feet are planted (squared m/s); 0 = off, the official loss")
    p.add_argument("--lambda-vel", type=float, default=0.0, help="feature velocity loss weight; 0 = off")
    p.add_argument("--slim", action="store_true", help="--out holds inference weights only; the training state "
                   "goes beside it (OUT.train.pt), where --resume finds it")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast for the forward pass")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, required=True, help="checkpoint written every --save-every steps")
    p.add_argument("--resume", action="store_true", help="continue the run stored at --out")
    p.add_argument("--init-from", type=Path, metavar="CHECKPOINT",
                   help="start a new run from this checkpoint's weights where names and shapes match "
                   "(fresh optimizer and step count); e.g. demo2 from the bundled demo model")
    return p.parse_args(argv)


def build_dataset(args: argparse.Namespace):
    """(dataset, codec) for the chosen source."""
    if args.dataset == "procedural":
        from .procedural import procedural_dataset
        return procedural_dataset(args.corpus_seed, args.sequences, phrasing=phrasing_of(args))
    if args.data_dir is None:
        raise SystemExit(f"--dataset {args.dataset} needs --data-dir (the dataset folder in its published layout)")
    if args.dataset == "babel":
        from .babel_data import babel_dataset
        return babel_dataset(args.data_dir)
    from .humanml_data import humanml_dataset
    return humanml_dataset(args.data_dir)


def phrasing_of(args: argparse.Namespace) -> str:
    return args.phrasing or ("rich" if args.preset == "demo2" else "fixed")


def new_model(args: argparse.Namespace, codec) -> LoadedModel:
    dataset_name = args.dataset
    if args.preset in ("demo", "demo2"):
        config = demo.demo_config(dataset_name)
    elif args.preset == "tiny":
        config = FlowMDMConfig.tiny(dataset=dataset_name, feature_dim=None)
    else:
        config = FlowMDMConfig(dataset=dataset_name)
    network = FlowMDM(config)
    if dataset_name == "procedural":
        text_config = {"demo": demo.demo_text_config, "demo2": demo.demo2_text_config}.get(
            args.preset, lambda: LearnedTextConfig(buckets=512, dim=32, layers=1, heads=2, ff_size=64))()
        text_encoder = LearnedTextEncoder(text_config)
    else:
        if args.clip is None:
            raise SystemExit(f"--dataset {dataset_name} conditions on CLIP: pass --clip ViT-B-32.pt")
        # Full 77-token captions, as the official training embeddings were computed (model/base_models.py).
        text_encoder = build_text_encoder({"kind": "clip", "config": {"hml_20_tokens": False}},
                                          args.clip, args.device)
    return LoadedModel(network, text_encoder, codec)


def training_vocabulary(dataset) -> tuple[str, ...]:
    """The words of every training text, stored with a learned text encoder (the UI's vocabulary help)."""
    return tuple(sorted({w for sample in dataset.samples for text in sample.texts for w in split_words(text)}))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        config = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                             save_every=args.save_every, log_every=args.log_every, bf16=args.bf16,
                             root_weight=args.root_weight, lambda_fc=args.lambda_fc, lambda_vel=args.lambda_vel,
                             anneal_steps=args.anneal_steps)
    except ValueError as error:
        print(f"error: --{error}", file=sys.stderr)
        return 2
    if args.out.exists() and not args.resume:
        print(f"error: {args.out} exists; pass --resume to continue that run or choose another --out",
              file=sys.stderr)
        return 2
    dataset, codec = build_dataset(args)
    print(f"{dataset.name}: {len(dataset)} samples, {sum(s.features.shape[0] for s in dataset.samples)} frames")
    resume_state = None
    if args.resume and args.init_from:
        print("error: --init-from starts a new run and --resume continues one; pass one of them", file=sys.stderr)
        return 2
    if args.resume:
        if not args.out.exists():
            print(f"error: --resume given but {args.out} does not exist", file=sys.stderr)
            return 2
        checkpoint = load_checkpoint(args.out, clip_path=args.clip, device=args.device)
        model, resume_state = checkpoint.model, checkpoint.train_state or read_train_state(args.out)
        if resume_state is None:
            print(f"error: {args.out} holds no training state to resume (nor is there a "
                  f"{train_state_path(args.out).name} beside it)", file=sys.stderr)
            return 2
    else:
        model = new_model(args, codec).to(args.device)
        if args.init_from:
            try:
                donor = load_checkpoint(args.init_from, clip_path=args.clip, device=args.device).model
                print(f"warm start from {args.init_from}: {warm_start(model, donor).summary()}")
            except (OSError, ValueError) as error:  # CheckpointError is a ValueError
                print(f"error: --init-from {args.init_from}: {error}", file=sys.stderr)
                return 2
    if isinstance(model.text_encoder, LearnedTextEncoder):
        model.text_encoder.to(args.device)
        model.text_encoder.vocabulary = training_vocabulary(dataset)
    n_params = sum(p.numel() for p in model.network.parameters())
    print(f"model: {n_params / 1e6:.2f} M denoiser parameters, config {model.config.to_dict()}")
    train(model, dataset, config, args.out, resume_state=resume_state, slim=args.slim)
    print(f"saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
