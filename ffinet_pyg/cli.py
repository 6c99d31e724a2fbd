"""Shared command-line plumbing: config file + one flag per config field."""

from __future__ import annotations

import argparse
import dataclasses
import math
import typing
from typing import Optional, Sequence

from .config import MODE_RANKINGS, PAPER_FAITHFUL, FFINetConfig


def _parse_bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean, got {text!r}")


def _number(kind, low: float, inclusive: bool):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}")
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if value < low or (value == low and not inclusive):
            raise argparse.ArgumentTypeError(f"must be {'>=' if inclusive else '>'} {low:g}, got {text!r}")
        return value
    return parse


#: argparse types for counts and sizes: a bad value is one ``error:`` line and exit status 2.
positive_int = _number(int, 1, True)
nonnegative_int = _number(int, 0, True)
positive_float = _number(float, 0, False)


def workers_count(text: str) -> Optional[int]:
    """``--workers``: ``auto`` (None: :func:`~ffinet_pyg.runtime.loader_workers` decides) or a count >= 0."""
    if text.strip().lower() == "auto":
        return None
    return nonnegative_int(text)


def add_config_args(parser: argparse.ArgumentParser, skip: Sequence[str] = ()) -> None:
    """``--config FILE`` and ``--<field> VALUE`` for every :class:`FFINetConfig` field (but those
    in ``skip``, which the command defines itself)."""
    parser.add_argument("--config", type=str, default=None,
                        help="JSON config file (as saved with every run); flags override it")
    parser.add_argument("--paper-faithful", action="store_true",
                        help="start from the paper's own reading of every field this package changes "
                             "by default (raw metres, no residuals, plain LaneGCN, max-margin score loss, "
                             "no object type); other flags still override it")
    group = parser.add_argument_group("config overrides (FFINetConfig fields)")
    hints = typing.get_type_hints(FFINetConfig)
    for f in dataclasses.fields(FFINetConfig):
        if f.name in skip:
            continue
        hint = hints[f.name]
        flag = "--" + f.name.replace("_", "-")
        default = f.default
        origin = typing.get_origin(hint)
        args = typing.get_args(hint)
        if origin is tuple:
            kind = args[0] if args else int
            # a tuple of names may be empty (``--off-lane-types`` alone: every type follows lanes)
            group.add_argument(flag, dest=f.name, type=kind, nargs="*" if kind is str else "+",
                               default=None, help=f"default {list(default)}")
        elif hint is bool:
            group.add_argument(flag, dest=f.name, type=_parse_bool, default=None, help=f"default {default}")
        else:
            base = next((a for a in args if a is not type(None)), hint) if origin is typing.Union else hint
            group.add_argument(flag, dest=f.name, type=base, default=None, help=f"default {default}")


def given_config_fields(args: argparse.Namespace) -> set:
    """The config fields the user set: every field when a config file was given."""
    if getattr(args, "config", None):
        return {f.name for f in dataclasses.fields(FFINetConfig)}
    given = {f.name for f in dataclasses.fields(FFINetConfig) if getattr(args, f.name, None) is not None}
    if getattr(args, "paper_faithful", False):
        given |= set(PAPER_FAITHFUL)
    return given


def config_from_args(args: argparse.Namespace, base: Optional[FFINetConfig] = None) -> FFINetConfig:
    cfg = FFINetConfig.load(args.config) if getattr(args, "config", None) else (base or FFINetConfig())
    if getattr(args, "paper_faithful", False):
        cfg = dataclasses.replace(cfg, **PAPER_FAITHFUL)
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(FFINetConfig)
                 if getattr(args, f.name, None) is not None}
    return dataclasses.replace(cfg, **overrides) if overrides else cfg


def add_inference_args(parser: argparse.ArgumentParser, split: str, out_help: str) -> None:
    """The arguments every command that runs a checkpoint over a split shares."""
    parser.add_argument("--data-root", required=True, help="folder holding <split>/<scenario_id>/ folders")
    parser.add_argument("--split", default=split)
    parser.add_argument("--checkpoint", required=True, help="a checkpoint written by ffinet_pyg.train")
    parser.add_argument("--out", required=True, help=out_help)
    parser.add_argument("--cache", default=None, help="scene cache root (default: see AV2Dataset)")
    parser.add_argument("--device", default=None, help="cpu, cuda, ... (default: CUDA when present)")
    parser.add_argument("--mode-ranking", choices=MODE_RANKINGS, default=None,
                        help="which mode ranks first: the most probable (the paper) or the one of least expected "
                             "endpoint error under the predicted mixture (default: the checkpoint's config)")


# ------------------------------------------------- run settings (ffinet_pyg.runtime)
def add_workers_arg(parser) -> None:
    """``--workers``, shared by train, evaluate and predict; :func:`~ffinet_pyg.runtime.loader_workers`
    resolves it."""
    parser.add_argument("--workers", type=workers_count, default=None,
                        help="data loader worker processes, or auto (the default: on CUDA one per free core up "
                             "to 8, so that loading does not starve the GPU; none on CPU)")



def add_speed_args(parser) -> None:
    """``--amp`` and ``--compile``, shared by train, evaluate and predict."""
    from .runtime.precision import AMP_MODES

    parser.add_argument("--amp", choices=AMP_MODES, default="off",
                        help="reduced precision: train runs under bf16 or fp16 autocast (fp16 needs CUDA; on "
                             "CPU it falls back to bf16); evaluate and predict with bf16 cast the weights to "
                             "bf16 once and run without autocast. Losses, metrics, geometry and trajectory "
                             "sums stay float32")
    parser.add_argument("--compile", action="store_true",
                        help="torch.compile the model (dynamic shapes); if compiling fails the command "
                             "says so and runs the model as it is")



def add_threads_arg(parser) -> None:
    """``--threads``, shared by train, evaluate and predict (:func:`~ffinet_pyg.runtime.configure_threads`)."""
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: the cores that other processes leave free)")
