"""Benchmark: the training step of ``mtpgo train`` and the time per epoch on the standard data set.

Run ``python -m bench.training`` (``--help`` for options). On one thread, in the same run:

1. at each batch size of ``--batches`` (the paper's 128, the store's 32): one training step exactly as
   :func:`mtpgo.training.trainer.train` takes it (forward with teacher
   forcing, EWTA/NLL/speed-yaw loss of an NLL-phase epoch, backward, gradient clipping, Adam) on a batch
   of the standard rounD training split, with the closed-form EKF Jacobians (this implementation) and
   with the autodiff reference path (``jacobian="autodiff"``); it prints both, their ratio and the
   training throughput in scenes per second;
2. the time of one epoch over the whole standard training split at that batch size,
   extrapolated from the measured step time (steps per epoch x step time), plus the validation pass
   over ``--val-scenes`` scenes, measured;
3. the data path: how long the loader takes to assemble one batch of shuffled scenes with the
   project's collate (:meth:`SceneDataset.__getitems__` + :func:`mtpgo.collate.collate_batch`)
   and with PyG's ``Batch.from_data_list`` over one ``Data`` per scene (the baseline), and their ratio.

Times are process CPU time (on this shared 2-core machine wall-clock medians swing 3x between identical
runs; one thread, so CPU time is close to wall time on an idle core), medians over ``--reps`` steps after
one warm-up step (which also compiles the kernels of :mod:`mtpgo.models.compiled`; ``MTPGO_COMPILE=0``
times the eager path).
The standard data set must exist (``mtpgo reproduce`` or :func:`mtpgo.training.standard.ensure_standard`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils.data import Subset
from torch_geometric.data import Batch

from mtpgo.collate import collate_batch
from mtpgo.data.cache import load_split
from mtpgo.data.dataset import SceneDataset
from mtpgo.models.build import build_model
from mtpgo.models.compiled import COMPILE_ENV, compile_enabled
from mtpgo.models.config import ModelConfig
from mtpgo.models.losses import training_loss
from mtpgo.training.bounds import input_bounds
from mtpgo.training.config import TrainConfig
from mtpgo.training.evaluate import evaluate_model
from mtpgo.training.standard import cache_dir


def _median(fn: Callable[[], None], reps: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return statistics.median(times)


def _step_fn(config: ModelConfig, batch: Batch, train_cfg: TrainConfig) -> Callable[[], None]:
    torch.manual_seed(0)
    model = build_model(config).train()
    opt = torch.optim.Adam(model.parameters(), lr=train_cfg.lr)
    weights = dataclasses.replace(train_cfg.schedule(100).at(30), teacher_forcing=0.5)

    def step() -> None:
        pred = model(batch, teacher_forcing=weights.teacher_forcing)
        loss, _ = training_loss(pred.pi, pred.mean, pred.cov, pred.kin, batch.y, batch.fut_mask, weights)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), train_cfg.grad_clip)
        opt.step()

    return step


def _batch_assembly(train: SceneDataset, sizes: list[int], reps: int) -> None:
    """Print the time to assemble a batch of shuffled scenes, ours against PyG's, at each size."""
    print(f"{'batch':>6}{'collate [ms]':>14}{'PyG [ms]':>10}{'ratio':>8}")
    gen = torch.Generator().manual_seed(0)
    for size in sizes:
        order = torch.randperm(len(train), generator=gen)[:size].tolist()
        ours = _median(lambda o=order: collate_batch(train.__getitems__(o)), max(reps, 20))  # type: ignore[misc]
        pyg = _median(lambda o=order: Batch.from_data_list([train[i] for i in o]), max(reps, 20))  # type: ignore[misc]
        print(f"{size:>6}{ours * 1e3:>14.2f}{pyg * 1e3:>10.2f}{pyg / ours:>8.1f}")


def main() -> None:
    """Parse arguments, run, print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="2xi-rk4,st-rk4,node2-rk4", help="comma-separated motion-solver")
    parser.add_argument(
        "--batches", default="128,32", help="comma-separated scenes per step (paper: 128; the store: 32)"
    )
    parser.add_argument("--reps", type=int, default=3)
    parser.add_argument("--val-scenes", type=int, default=256)
    parser.add_argument("--data", type=Path, default=cache_dir())
    args = parser.parse_args()
    torch.set_num_threads(1)
    train = load_split(args.data, "round", "train")
    val = Subset(load_split(args.data, "round", "val"), range(args.val_scenes))
    _batch_assembly(train, [int(b) for b in args.batches.split(",")], args.reps)
    compiled = "compiled kernels" if compile_enabled() else f"eager ({COMPILE_ENV}=0)"
    print(f"rounD standard set: {len(train)} training scenes; GAT+ dense, {compiled}; "
          f"CPU s, 1 thread, median of {args.reps}")  # fmt: skip
    print(
        f"{'model':<12}{'batch':>6}{'step closed':>13}{'scenes/s':>10}{'step autodiff':>15}{'ratio':>8}"
        f"{'epoch [min]':>13}{'val [s]':>9}"
    )
    for name in args.models.split(","):
        motion, solver = name.split("-")
        config = ModelConfig(
            dataset="round",
            motion=motion,
            solver=solver,
            input_bounds=input_bounds(train, motion),
        )
        cfg = TrainConfig(model=config)
        model = build_model(config)
        start = time.process_time()
        evaluate_model(model, val)
        val_s = time.process_time() - start
        for size in (int(b) for b in args.batches.split(",")):
            batch = collate_batch([train[i] for i in range(size)])
            steps = math.ceil(len(train) / size)
            times = {}
            for jac in ("closed", "autodiff"):
                times[jac] = _median(
                    _step_fn(dataclasses.replace(config, jacobian=jac), batch, cfg), args.reps
                )
            epoch_min = (steps * times["closed"] + val_s) / 60.0
            ratio = times["autodiff"] / times["closed"]
            print(
                f"{name:<12}{size:>6}{times['closed']:>13.2f}{size / times['closed']:>10.1f}"
                f"{times['autodiff']:>15.2f}{ratio:>8.2f}{epoch_min:>13.1f}{val_s:>9.1f}"
            )


if __name__ == "__main__":
    main()
