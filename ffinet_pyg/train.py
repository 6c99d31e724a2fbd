"""Train FFINet.

    python -m ffinet_pyg.train --data-root ROOT --out RUN_DIR [--epochs E] [--batch-size B]
                               [--config FILE] [--<config-field> VALUE ...] [--resume]
    torchrun --nproc_per_node=N -m ffinet_pyg.train ...      # DistributedDataParallel

The paper's schedule is the default: Adam, lr 1e-3 decayed to 1e-4 at epoch 32 of 40, global
batch 64. ``--epochs E`` alone scales the decay epoch with it (round(32/40 E)). Every epoch
ends with validation (when the validation split exists) and an atomic checkpoint
``RUN_DIR/last.pt``; ``RUN_DIR/best.pt`` keeps the epoch of lowest validation brier-minFDE (K=6),
the paper's headline metric.
``--resume`` continues from ``last.pt`` with the checkpoint's own config; flags that would
change it are refused rather than silently applied. Logs: ``RUN_DIR/metrics.csv`` (one row an
epoch), ``RUN_DIR/steps.csv`` (one row a step), ``RUN_DIR/config.json`` and
``RUN_DIR/summary.json``.

Exit status: 0 done, 1 training stopped (non-finite loss, unreadable cached scene), 2 bad input.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import torch
from torch.nn.parallel import DistributedDataParallel

from .averaging import WeightAverage
from .augment import cut_histories, jitter_histories
from .checkpoint import (CheckpointError, config_differences, load_checkpoint, load_model_state, save_checkpoint,
                         set_rng_state)
from .cli import (add_config_args, add_speed_args, add_threads_arg, add_workers_arg, config_from_args,
                  given_config_fields, positive_float,
                  positive_int)
from .config import ConfigError, FFINetConfig
from .files import atomic_write_text
from .data.errors import SceneError
from .evaluate import evaluate_model
from .losses import FFINetLoss
from .model import FFINet
from .runtime import (Distributed, Precision, UserError, check_output_dir, configure_threads,
                      keep_freed_memory, keep_graphs_in_memory, loader_workers, make_loader, maybe_compile,
                      open_split, pick_device)

LOSS_KEYS = ("total", "reg", "end", "cls", "init", "joint")
#: the validation metric that picks ``best.pt``: the paper's headline metric.
SELECT_METRIC = "val_brier_minFDE_k6"


class TrainingStopped(RuntimeError):
    """Training cannot go on (the message says why); the last good checkpoint is kept."""


#: ``budget_plan``'s allowance for a host that slows down: an epoch is the last (the decayed one)
#: unless two more would fit at the longest epoch so far *plus this fraction*. Measured on this
#: 2-core host: the next epoch ran up to 13 % slower than any before it (a main job of 5 epochs
#: judged with 7 s to spare that a sixth would fit after its fifth, which then ran 13 % slower,
#: and ended with no decayed epoch at all).
LAST_EPOCH_MARGIN = 0.15


def budget_plan(time_limit: Optional[float], elapsed: float, epoch_seconds: List[float],
                margin: float = LAST_EPOCH_MARGIN) -> Tuple[bool, bool]:
    """``(stop, last)`` before an epoch under a time budget, judged by the longest epoch so far:
    stop when it would end past ``time_limit``; ``last`` when it fits but the one after might not,
    both at ``1 + margin`` times the longest (that epoch then runs at the decayed learning rate;
    should one more still fit after it, that one is decayed too). Nothing is judged before a first
    epoch."""
    if not time_limit or not epoch_seconds:
        return False, False
    longest = max(epoch_seconds)
    return elapsed + longest > time_limit, elapsed + 2 * (1 + margin) * longest > time_limit


def make_optimizer(model: torch.nn.Module, cfg: FFINetConfig) -> torch.optim.Adam:
    """Adam at ``cfg.lr``, with torch's fused kernel where it has one for the parameters' device
    (CPU, CUDA): the same update, one kernel a step instead of about ten per parameter tensor
    (607 tensors at the CPU preset: 13.9 -> 3.8 ms a step on 2 cores)."""
    params = list(model.parameters())
    fused = bool(params) and params[0].device.type in ("cpu", "cuda") and all(
        p.dtype in (torch.float32, torch.float64, torch.float16, torch.bfloat16) for p in params)
    return torch.optim.Adam(params, lr=cfg.lr, fused=True if fused else None)


def learning_rate(cfg: FFINetConfig, epoch: int) -> float:
    """The step schedule of the paper (LaneGCN's): ``lr`` before ``lr_decay_epoch``, then ``lr_decayed``."""
    return cfg.lr if epoch < cfg.lr_decay_epoch else cfg.lr_decayed


#: validation's cost per scene as a fraction of a training step's (forward only: no backward, no
#: optimizer step), used to size epochs before the first validation has been timed. Measured on 2
#: cores (AMD EPYC, AVX2, 2026-12-17, CPU preset, 300 validation and 3,000 training scenes): 0.40;
#: rounded up, so that a first plan errs towards shorter epochs.
VAL_COST_RATIO = 0.5
#: share of the budget epochs sized by :func:`epoch_batches` may fill: the host's speed drifts
#: by a few percent between epochs, and the last one must still fit
EPOCH_SIZE_MARGIN = 0.9


def epoch_batches(epochs: int, remaining: float, seconds_per_batch: float, full_batches: int,
                  val_seconds: float) -> Optional[int]:
    """Batches an epoch may have so that ``epochs`` more epochs, each with its validation
    (``val_seconds``), fit in ``remaining`` seconds; ``None`` where epochs of all ``full_batches``
    fit. Sized to :data:`EPOCH_SIZE_MARGIN` of the time; at least one batch, at most ``full_batches``."""
    if epochs < 1 or seconds_per_batch <= 0:
        return None
    if epochs * (full_batches * seconds_per_batch + val_seconds) <= remaining:
        return None
    per_epoch = EPOCH_SIZE_MARGIN * max(remaining, 0.0) / epochs - val_seconds
    return max(1, min(full_batches, int(per_epoch // seconds_per_batch)))


def slowest_costs(costs: List[Tuple[float, int, float]]) -> Tuple[float, float]:
    """``(seconds a batch, seconds besides training)`` at their worst over the epochs so far,
    ``costs`` of ``(training seconds, batches, seconds besides training)`` each."""
    return max(t / max(b, 1) for t, b, _ in costs), max(o for _, _, o in costs)


def next_epoch_seconds(costs: List[Tuple[float, int, float]], batches: int) -> float:
    """What an epoch of ``batches`` batches will take, judged by the epochs so far
    (:func:`slowest_costs`): the slowest batch rate times ``batches``, plus the longest validation
    and checkpointing. With epochs all of one size this is at least the longest epoch."""
    per_batch, rest = slowest_costs(costs)
    return per_batch * batches + rest


def planned_epochs(cfg: FFINetConfig, epoch: int, time_limit: Optional[float], elapsed: float,
                   epoch_seconds: List[float]) -> int:
    """How many epochs the run will have, judged before ``epoch`` (0-based): ``cfg.epochs``, or
    fewer where a time budget fits fewer, by the longest epoch so far (at least ``epoch + 1``)."""
    if not time_limit or not epoch_seconds:
        return cfg.epochs
    fit = int((time_limit - elapsed) // max(epoch_seconds))
    return max(epoch + 1, min(cfg.epochs, epoch + fit))


def geometric_lr(cfg: FFINetConfig, epoch: int, planned: int) -> float:
    """``lr * (lr_decayed / lr) ** (epoch / (planned - 1))``: ``lr`` at the first epoch,
    ``lr_decayed`` at the last planned one and after it (a run of one planned epoch: ``lr``)."""
    if planned <= 1:
        return cfg.lr
    if epoch >= planned - 1:
        return cfg.lr_decayed
    return cfg.lr * (cfg.lr_decayed / cfg.lr) ** (epoch / (planned - 1))


def cosine_lr(cfg: FFINetConfig, epoch: int, planned: int) -> float:
    r"""Half a cosine from ``lr`` at the first epoch down to ``lr_decayed`` at the last planned one:
    :math:`\eta_e = \eta_{min} + \tfrac12(\eta_{max} - \eta_{min})(1 + \cos(\pi e / (E - 1)))` for
    epoch :math:`e` (0-based) of :math:`E` planned, ``lr_decayed`` after it (a run of one planned
    epoch: ``lr``)."""
    if planned <= 1:
        return cfg.lr
    if epoch >= planned - 1:
        return cfg.lr_decayed
    return cfg.lr_decayed + 0.5 * (cfg.lr - cfg.lr_decayed) * (1.0 + math.cos(math.pi * epoch / (planned - 1)))


#: the schedules that follow the planned epochs: (epoch, planned) -> learning rate
PLANNED_SCHEDULES = {"geometric": geometric_lr, "cosine": cosine_lr}


def resolve_config(args: argparse.Namespace) -> FFINetConfig:
    cfg = config_from_args(args)
    if args.epochs is not None:
        decay = cfg.lr_decay_epoch if args.lr_decay_epoch is not None else round(
            FFINetConfig().lr_decay_epoch / FFINetConfig().epochs * args.epochs)
        cfg = dataclasses.replace(cfg, epochs=args.epochs, lr_decay_epoch=decay)
    return cfg


class Trainer:
    """One training run; ``run()`` trains, validates and checkpoints every epoch."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.dist = Distributed.from_env()
        self.device = pick_device(args.device, self.dist.local_rank)
        self.dist.init(self.device)
        self.out = check_output_dir(args.out)
        self.start_epoch, self.step, self.history = 0, 0, []
        self.best: Optional[float] = None
        #: batches an epoch, where --min-epochs made epochs shorter than the training split
        self.epoch_batches: Optional[int] = None
        state = None
        if args.resume:
            state = self._resume_state()
            self.cfg = state["config"]
        else:
            self.cfg = resolve_config(args)
            if (self.out / "last.pt").exists():
                raise UserError(f"{self.out} already holds a run (last.pt); pass --resume to continue it "
                                "or choose another --out")
        torch.manual_seed(self.cfg.seed)
        self.model = FFINet(self.cfg).to(self.device)
        self.optimizer = make_optimizer(self.model, self.cfg)
        #: the weight average (``cfg.ema_decay``): validated, selected and checkpointed as ``model``
        self.ema: Optional[WeightAverage] = None
        if state is not None:
            averaged = "train_model" in state
            load_model_state(self.model, state, self.out / "last.pt", "train_model" if averaged else "model")
            self.optimizer.load_state_dict(state["optimizer"])
            set_rng_state(state["rng"])
            self.start_epoch, self.step = state["epoch"], state["step"]
            extra = state.get("extra", {})
            self.best, self.history = extra.get("best"), list(extra.get("history", []))
            self.epoch_batches = extra.get("epoch_batches")
            if self.best is not None and not (self.out / "best.pt").is_file():
                # a run whose best.pt was lost (deleted, or a kill between the two writes of an older
                # version): forget the recorded best, so that the next epoch writes best.pt again
                print(f"note: {self.out / 'best.pt'} is missing; the next epoch will write it", flush=True)
                self.best = None
        if self.cfg.ema_decay > 0:
            self.ema = WeightAverage(self.model, self.cfg.ema_decay)
            if state is not None and "train_model" in state:
                load_model_state(self.ema.model, state, self.out / "last.pt")
        self.loss_fn = FFINetLoss(self.cfg)
        self.precision = Precision(args.amp, self.device)
        net = (DistributedDataParallel(self.model, device_ids=[self.device] if self.device.type == "cuda"
                                       else None) if self.dist.enabled else self.model)
        self.net = maybe_compile(net, args.compile)
        self._open_data()
        # after preprocessing (its worker processes are gone): the cores other work leaves free
        local = int(os.environ.get("LOCAL_WORLD_SIZE", self.dist.world_size))   # this machine's processes
        self.threads = configure_threads(args.threads, local, quiet=not self.dist.is_main)
        if self.device.type == "cpu":          # the allocator setting is for CPU tensors only
            keep_freed_memory()

    # ------------------------------------------------------------------ setup
    def _resume_state(self) -> Dict:
        path = self.out / "last.pt"
        if not path.exists():
            raise UserError(f"--resume: no checkpoint {path} to resume from")
        state = load_checkpoint(path)
        wanted = resolve_config(self.args)
        given = given_config_fields(self.args)
        if "epochs" in given and "lr_decay_epoch" not in given:
            given.add("lr_decay_epoch")     # scaled with the epochs
        diff = config_differences(state["config"], wanted, sorted(given))
        if diff:
            detail = ", ".join(f"{k}: run {a!r} vs given {b!r}" for k, (a, b) in diff.items())
            raise UserError(f"--resume would change the run's config ({detail}); resume without those flags "
                            "or start a new run in another --out")
        return state

    def _open_data(self) -> None:
        a, cfg = self.args, self.cfg
        has_val = bool(a.val_split) and (Path(a.data_root) / a.val_split).is_dir()

        def open_splits(workers: int, progress: bool) -> None:
            self.train_set = open_split(a.data_root, a.train_split, cfg, a.cache, workers, progress)
            if a.train_scenes is not None:           # the first N scenes, by scenario id: a fixed subset
                self.train_set = self.train_set[:a.train_scenes]
            self.val_set = open_split(a.data_root, a.val_split, cfg, a.cache, workers, progress) if has_val else None
        # One process preprocesses; the others wait, then read the cache. Whether it succeeded
        # is shared through a collective, so a bad data root stops every process, not just rank 0.
        failure: Optional[BaseException] = None
        if self.dist.is_main:
            try:
                open_splits(a.preprocess_workers, True)
            except Exception as exc:  # re-raised below, after the other processes are told
                failure = exc
        failed = self.dist.all_sum(torch.tensor([float(failure is not None)], device=self.device))
        if failure is not None:
            raise failure
        if failed.item() > 0:
            raise UserError("process 0 could not open the data (its message says why); stopping")
        if not self.dist.is_main:
            open_splits(1, False)
        workers = loader_workers(a.workers, self.device, self.dist.world_size)
        keep = keep_graphs_in_memory(a.keep_in_memory, [d for d in (self.train_set, self.val_set) if d is not None],
                              copies=self.dist.world_size * max(1, workers))
        for d in (self.train_set, self.val_set):
            if d is not None:
                d.keep_in_memory = keep
        self.train_loader = make_loader(self.train_set, cfg.batch_size, True, cfg.seed, self.dist, workers)
        self.val_loader = (make_loader(self.val_set, max(1, a.eval_batch_size), False, 0, Distributed(), workers)
                           if self.val_set is not None else None)

    def _build_kept_graphs(self) -> None:
        """With graphs kept in memory and no loader workers, build them all once before the first
        epoch (inside the time budget): every epoch then takes as long as the next, so the budget,
        judged by the longest epoch so far, does not mistake the one-off build for an epoch's cost."""
        from tqdm import tqdm

        if self.train_loader.num_workers > 0:
            return
        for ds in (self.train_set, self.val_set):
            if ds is None or not ds.keep_in_memory:
                continue
            for i in tqdm(range(len(ds)), desc=f"build {ds.split} graphs (kept in memory)", unit="scene",
                          disable=not self.dist.is_main or self.args.no_progress, dynamic_ncols=True):
                ds[i]
            ds.attach_lane_anchors()           # walked once here, not in every step

    # ---------------------------------------------------------------- training
    def _size_epochs(self, remaining: float, seconds_per_batch: float, val_seconds: float, epochs: int,
                     done: int = 0) -> None:
        """``--min-epochs`` under ``--time-limit``: where ``epochs`` more epochs of the current size
        and their validations would not fit ``remaining`` seconds, make every epoch from now on that
        many batches of a fresh shuffle (never fewer than ``done``, those the current epoch has
        trained). Epochs only shrink; every process takes process 0's decision."""
        full = len(self.train_loader)
        planned = epoch_batches(epochs, remaining, seconds_per_batch, full, val_seconds)
        if planned is not None:
            planned = max(planned, done)
        current = self.epoch_batches or full
        shrink = planned is not None and planned < current and self.dist.is_main
        planned = int(self.dist.all_sum(torch.tensor(planned if shrink else 0, device=self.device)).item())
        if planned:
            self.epoch_batches = planned
            if self.dist.is_main and current < full:
                # epochs already shrunk and told in full: a later re-sizing (the first epoch's probes, a
                # slower spell) is one short line
                print(f"\n  re-sized: each epoch is {planned} batches ({seconds_per_batch:.2f} s a batch, "
                      f"{remaining:.0f} s left)", flush=True)
            elif self.dist.is_main:
                a = self.args
                print(f"\ntime limit of {a.time_limit:.0f} s: {epochs} more epoch(s) of {current} batches would not fit "
                      f"({seconds_per_batch:.2f} s a batch, {remaining:.0f} s left); each epoch is {planned} batches "
                      f"of a fresh shuffle from now on ({planned * self.cfg.batch_size * self.dist.world_size} of the "
                      f"{len(self.train_set)} training scenes; --min-epochs {a.min_epochs})", flush=True)

    def _train_epoch(self, epoch: int, lr: float) -> Dict[str, float]:
        from tqdm import tqdm

        self.net.train()
        self.train_loader.sampler.set_epoch(epoch)
        self.lr = lr
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        totals = {k: 0.0 for k in LOSS_KEYS}
        batches, scenes, start = 0, 0, time.perf_counter()
        full = len(self.train_loader)
        # --min-epochs: the first epoch of a run judges the plan every 5 % of its steps (at least
        # 5) until it shrinks the epochs; later ones are judged before they start (run())
        probe = (max(5, math.ceil(0.05 * full)) if self.args.min_epochs > 1 and self.args.time_limit
                 and self.epoch_batches is None and epoch == 0 else 0)
        n_val = len(self.val_set) if self.val_set is not None else 0
        bar = tqdm(self.train_loader, desc=f"epoch {epoch + 1}/{self.cfg.epochs}", unit="batch",
                   total=min(full, self.epoch_batches or full),
                   disable=not self.dist.is_main or self.args.no_progress, dynamic_ncols=True)
        steps, split_from, val_seconds = 0, None, 0.0      # split_from: (batches, seconds) when steps split
        for loaded in bar:
            # short_run_batch_size: where --min-epochs shrank the epochs, a batch takes several steps
            for batch in self._step_batches(loaded):
                batch = batch.to(self.device, non_blocking=True)
                values, n = self._train_step(batch, epoch)
                steps += 1
                scenes += n
                for k in LOSS_KEYS:
                    totals[k] += values[k]
                if self.dist.is_main:
                    self._log_step(epoch, values, n)
                    bar.set_postfix(loss=f"{values['total']:.3f}", scenes_s=f"{scenes / (time.perf_counter() - start):.1f}")
            batches += 1
            if probe and batches % probe == 0 and batches < full:
                # the first probe that shrinks the epochs judges the rate so far; where batches then
                # take several steps (short_run_batch_size), later probes judge them again at the rate
                # of the split batches alone, which the first could not see
                now = time.perf_counter() - start
                per_batch = None
                if self.epoch_batches is None:
                    per_batch = now / batches
                    val_seconds = VAL_COST_RATIO * n_val * per_batch / self.cfg.batch_size
                elif split_from is not None and batches > split_from[0]:
                    per_batch = (now - split_from[1]) / (batches - split_from[0])
                if per_batch is not None:
                    self._size_epochs(self.args.time_limit - (start - self.run_start), per_batch, val_seconds,
                                      self.args.min_epochs, done=batches)
                    if self.epoch_batches is not None:
                        bar.total = self.epoch_batches
                        if split_from is None and self._splits_batches():
                            split_from = (batches, now)
            if self.epoch_batches is not None and batches >= self.epoch_batches:
                break                     # every process stops at the same batch: the count is shared
        bar.close()
        elapsed = time.perf_counter() - start
        row = {f"train_{k}": v / max(1, steps) for k, v in totals.items()}
        row.update(train_scenes=scenes, train_batches=batches, train_scenes_per_s=scenes / max(elapsed, 1e-9),
                   train_seconds=elapsed)
        return row

    def _splits_batches(self) -> bool:
        """Whether a loaded batch now takes several steps (:meth:`_step_batches`)."""
        small = self.cfg.short_run_batch_size
        return bool(small) and self.epoch_batches is not None and small < self.cfg.batch_size

    def _step_batches(self, batch) -> List:
        """The optimiser steps one loaded batch is trained as: itself, or, where ``--min-epochs`` has
        shrunk the epochs (``self.epoch_batches`` set) and ``cfg.short_run_batch_size`` is smaller
        than the batch, consecutive runs of its scenes of at most that many each. Every process
        takes as many steps (the count comes from ``cfg.batch_size``; a process whose batch holds
        fewer scenes than that count trains its batch as one step, and then so does every process)."""
        if not self._splits_batches():
            return [batch]
        parts = math.ceil(self.cfg.batch_size / self.cfg.short_run_batch_size)
        short = int(self.dist.all_sum(torch.tensor(int(batch.num_graphs < parts), device=self.device)).item())
        if short:
            return [batch]
        from torch_geometric.data import Batch

        scenes = batch.to_data_list()
        bounds = [round(i * len(scenes) / parts) for i in range(parts + 1)]
        return [Batch.from_data_list(scenes[a:b]) for a, b in zip(bounds, bounds[1:])]

    def _train_step(self, batch, epoch: int) -> Tuple[Dict[str, float], int]:
        """One optimiser step on ``batch`` (already on the device): the loss terms summed over every
        process, and the scenes the step saw over every process."""
        cut_histories(batch, self.cfg)                       # young_track_rate: 0 does nothing
        jitter_histories(batch, self.cfg)                    # history_noise: 0 does nothing
        with self.precision.autocast():
            out = self.net(batch)
        part = self.loss_fn.partial(out.float(), batch)      # losses in float32 whatever --amp
        counts = self.dist.all_sum(torch.stack([part[k] for k in FFINetLoss.COUNTS]).detach())
        terms = self.loss_fn.combine(part, dict(zip(FFINetLoss.COUNTS, counts)))
        # DDP averages gradients over processes: scale so that they sum instead
        self.optimizer.zero_grad(set_to_none=True)
        self.precision.scaler.scale(terms["total"] * self.dist.world_size).backward()
        logged = self.dist.all_sum(torch.stack([terms[k].detach() for k in LOSS_KEYS]))
        if not torch.isfinite(logged).all():
            raise TrainingStopped(f"non-finite loss at epoch {epoch + 1}, step {self.step + 1} "
                                  f"({dict(zip(LOSS_KEYS, logged.tolist()))}); stopped before any "
                                  f"checkpoint was overwritten; the last good one is {self.out / 'last.pt'}")
        self.precision.scaler.step(self.optimizer)     # a plain step unless --amp fp16
        self.precision.scaler.update()
        self.step += 1
        if self.ema is not None:
            self.ema.update(self.model, self.step)
        n = int(self.dist.all_sum(torch.tensor(batch.num_graphs, device=self.device)))
        return dict(zip(LOSS_KEYS, logged.tolist())), n

    def _log_step(self, epoch: int, values: Dict[str, float], scenes: int) -> None:
        path = self.out / "steps.csv"
        new = not path.exists()
        with open(path, "a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(["epoch", "step", "scenes", "lr", *LOSS_KEYS])
            w.writerow([epoch + 1, self.step, scenes, self.lr,
                        *[f"{values[k]:.8g}" for k in LOSS_KEYS]])

    def _drop_steps_after(self, step: int) -> None:
        """On resume, forget the logged steps of the epoch that was cut short."""
        path = self.out / "steps.csv"
        if not path.exists():
            return
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
        keep = rows[:1] + [r for r in rows[1:] if int(r[1]) <= step]
        with open(path.with_suffix(".csv.tmp"), "w", newline="") as f:
            csv.writer(f).writerows(keep)
        os.replace(path.with_suffix(".csv.tmp"), path)

    @property
    def evaluated_model(self) -> torch.nn.Module:
        """The weights validated and written as a checkpoint's ``model``: the average, where kept."""
        return self.ema.model if self.ema is not None else self.model

    def _validate(self) -> Dict[str, float]:
        if self.val_loader is None:
            return {}
        metrics = evaluate_model(self.evaluated_model, self.val_loader, self.device, progress=not self.args.no_progress,
                                 desc="validate", precision=self.precision)
        return {f"val_{k}": v for k, v in metrics.items()}

    def _write_epoch(self, row: Dict) -> None:
        path = self.out / "metrics.csv"
        keys = list(row)
        rows = self.history
        with open(path.with_suffix(".csv.tmp"), "w", newline="") as f:   # rewritten whole: resume-safe
            w = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow(r)
        os.replace(path.with_suffix(".csv.tmp"), path)

    def run(self) -> Dict:
        self.out.mkdir(parents=True, exist_ok=True)
        if self.dist.is_main:
            self.cfg.save(self.out / "config.json")
            self._drop_steps_after(self.step)
            if self.start_epoch:
                print(f"resuming {self.out} at epoch {self.start_epoch + 1}/{self.cfg.epochs} (step {self.step})")
            print(f"training on {self.device} x{self.dist.world_size} ({self.threads} CPU thread(s)): "
                  f"{len(self.train_set)} train scenes, "
                  f"{len(self.val_set) if self.val_set is not None else 0} val scenes, "
                  f"{self.model.num_parameters() / 1e6:.3f} M parameters, batch {self.cfg.batch_size}, "
                  f"{self.cfg.epochs} epochs (lr {self.cfg.lr:g} -> {self.cfg.lr_decayed:g} "
                  + (f"at epoch {self.cfg.lr_decay_epoch})" if self.cfg.lr_schedule == "step" else
                     f"by a {self.cfg.lr_schedule} schedule over the epochs that fit)"))
        run_start = self.run_start = time.perf_counter()
        self._build_kept_graphs()
        stopped_early = False
        costs: List[Tuple[float, int, float]] = []    # (training seconds, batches, the rest) an epoch
        budget_decayed = False
        for epoch in range(self.start_epoch, self.cfg.epochs):
            elapsed = time.perf_counter() - run_start
            if costs and self.args.time_limit and self.args.min_epochs > epoch:
                # --min-epochs: the epochs still owed, at this session's slowest batch rate
                per_batch, rest = slowest_costs(costs)
                self._size_epochs(self.args.time_limit - elapsed, per_batch, rest, self.args.min_epochs - epoch)
            # judged by the epochs so far: the longest, or, where --min-epochs resized them, their batch rate
            judge = ([next_epoch_seconds(costs, self.epoch_batches)] if self.epoch_batches is not None and costs
                     else [t + o for t, _, o in costs])
            stop, last_fit = budget_plan(self.args.time_limit, elapsed, judge)
            if self.dist.all_sum(torch.tensor(int(stop), device=self.device)).item():   # all ranks agree
                stopped_early = True
                if self.dist.is_main:
                    print(f"time limit of {self.args.time_limit:.0f} s: another epoch would pass it; "
                          f"stopping after epoch {epoch}")
                break
            if self.cfg.lr_schedule in PLANNED_SCHEDULES:
                planned = planned_epochs(self.cfg, epoch, self.args.time_limit, elapsed, judge)
                planned = int(self.dist.all_sum(torch.tensor(planned, device=self.device)).item()) // self.dist.world_size
                if self.args.time_limit:                      # --min-epochs sizes the epochs it owes to fit
                    planned = max(planned, min(self.cfg.epochs, self.args.min_epochs))
                lr, last_fit = PLANNED_SCHEDULES[self.cfg.lr_schedule](self.cfg, epoch, planned), False
            else:
                lr = self.cfg.lr_decayed if budget_decayed else learning_rate(self.cfg, epoch)
            # a budget that cuts the step schedule short keeps its decayed last epoch; an epoch that
            # --min-epochs still owes after this one is never the last: those were sized to fit (a
            # margin stricter than the sizing's once decayed two of a slow CPU's three epochs)
            owed = bool(self.args.time_limit) and epoch + 1 < self.args.min_epochs
            last_fit = last_fit and not owed and lr != self.cfg.lr_decayed and epoch + 1 < self.cfg.epochs
            if self.dist.all_sum(torch.tensor(int(last_fit), device=self.device)).item():
                lr, budget_decayed = self.cfg.lr_decayed, True
                if self.dist.is_main:
                    print(f"time limit of {self.args.time_limit:.0f} s: epoch {epoch + 1} is the last that fits; "
                          f"it runs at the decayed learning rate {lr:g}")
            epoch_start = time.perf_counter()
            row = {"epoch": epoch + 1, "step": 0, "lr": lr}
            row.update(self._train_epoch(epoch, lr))
            row["step"] = self.step
            if self.dist.is_main:
                val_start = time.perf_counter()
                row.update(self._validate())
                row["val_seconds"] = time.perf_counter() - val_start
                score = row.get(SELECT_METRIC, row["train_total"])
                improved = self.best is None or (math.isfinite(score) and score < self.best)
                if improved:
                    self.best = score
                self.history.append(row)
                extra = {"best": self.best, "history": self.history, "epoch_batches": self.epoch_batches}
                # best.pt first: last.pt records this epoch as the best, so a kill between the two
                # writes must leave the new best.pt (and the old last.pt, which redoes this epoch)
                if improved:
                    save_checkpoint(self.out / "best.pt", model=self.evaluated_model, optimizer=None,
                                    config=self.cfg, epoch=epoch + 1, step=self.step, extra=extra)
                save_checkpoint(self.out / "last.pt", model=self.evaluated_model, optimizer=self.optimizer,
                                config=self.cfg, epoch=epoch + 1, step=self.step, extra=extra,
                                train_model=self.model if self.ema is not None else None)
                self._write_epoch(row)
                shown = {k: row[k] for k in ("train_total", "val_brier_minFDE_k6", "val_minFDE_k6", "val_minFDE_k1",
                                             "val_avgMinFDE", "val_actorCR") if k in row}
                print(f"epoch {epoch + 1}: " + ", ".join(f"{k} {v:.3f}" for k, v in shown.items())
                      + (" (best)" if improved else ""))
            self.dist.barrier()
            costs.append((row["train_seconds"], row["train_batches"],
                          time.perf_counter() - epoch_start - row["train_seconds"]))
        summary = {"out": str(self.out), "epochs": self.cfg.epochs, "steps": self.step,
                   "best_val_brier_minFDE_k6" if self.val_set is not None else "best_train_loss": self.best,
                   "last": self.history[-1] if self.history else {},
                   "seconds_this_session": time.perf_counter() - run_start, "stopped_by_time_limit": stopped_early,
                   "epoch_batches": self.epoch_batches or len(self.train_loader),
                   "epoch_batches_full": len(self.train_loader),
                   "world_size": self.dist.world_size, "device": str(self.device), "amp": self.precision.amp,
                   "compile": bool(self.args.compile), "config": self.cfg.to_dict()}
        if self.dist.is_main:
            atomic_write_text(json.dumps(summary, indent=2, default=float) + "\n", self.out / "summary.json")
            plot_curves(self.history, self.out / "curves.png")
            written = [str(self.out / n) for n in ("best.pt", "last.pt") if (self.out / n).is_file()]
            missing = [n for n in ("best.pt", "last.pt") if not (self.out / n).is_file()]
            print(f"done: checkpoints {' and '.join(written) or 'none'}, logs {self.out / 'metrics.csv'}"
                  + (f" ({', '.join(missing)} not written: no epoch has a finite validation score)" if missing else ""))
        return summary


def plot_curves(history: List[Dict], path: Path) -> None:
    """Training loss and validation minADE / minFDE (K = 6) per epoch, as a PNG."""
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in history]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), dpi=110)
    for k in ("train_total", "train_reg", "train_end", "train_init"):
        axes[0].plot(epochs, [r[k] for r in history], marker="o", label=k[6:])
    axes[0].set(xlabel="epoch", ylabel="training loss", yscale="log")
    axes[0].legend(fontsize=8)
    for k in ("val_minADE_k6", "val_minFDE_k6", "val_avgMinFDE"):
        if k in history[0]:
            axes[1].plot(epochs, [r[k] for r in history], marker="o", label=k[4:])
    axes[1].set(xlabel="epoch", ylabel="validation error (m)")
    if axes[1].lines:
        axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m ffinet_pyg.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data-root", required=True, help="folder holding <split>/<scenario_id>/ folders")
    parser.add_argument("--train-split", default="train")
    parser.add_argument("--val-split", default="val", help="validated after every epoch when it exists")
    parser.add_argument("--train-scenes", type=positive_int, default=None,
                        help="train on the first N scenes of the training split (by scenario id) only")
    parser.add_argument("--out", required=True, help="run folder: checkpoints and logs")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    add_workers_arg(parser)
    parser.add_argument("--preprocess-workers", type=positive_int, default=os.cpu_count() or 1)
    parser.add_argument("--eval-batch-size", type=positive_int, default=16)
    parser.add_argument("--cache", default=None, help="scene cache root (default: see AV2Dataset)")
    parser.add_argument("--keep-in-memory", choices=["auto", "on", "off"], default="auto",
                        help="keep every scene graph once built and serve later epochs from memory (auto: when "
                             "the splits take at most a quarter of the available memory in every process)")
    parser.add_argument("--device", default=None, help="cpu, cuda, ... (default: CUDA when present)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--time-limit", type=positive_float, default=None,
                        help="seconds: start no epoch that would end after this (judged by the longest epoch so far); "
                             "the last epoch that fits runs at the decayed learning rate")
    parser.add_argument("--min-epochs", type=positive_int, default=1,
                        help="with --time-limit: where fewer than N whole epochs (each with its validation) would "
                             "fit, time the first steps and make every epoch a random subset of the training scenes, "
                             "short enough that N fit (default 1: epochs are always the whole split)")
    add_speed_args(parser)
    add_threads_arg(parser)
    add_config_args(parser)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    trainer = None
    try:
        trainer = Trainer(args)
        trainer.run()
    except (UserError, CheckpointError, ConfigError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except (TrainingStopped, SceneError) as exc:
        print(f"training stopped: {exc}", file=sys.stderr)
        return 1
    finally:   # also when the trainer failed half-way through being built
        (trainer.dist if trainer is not None else Distributed.from_env()).close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
