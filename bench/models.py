"""Benchmark: MTP-GO rollout and training-step time, closed-form vs autodiff EKF Jacobians.

Run ``python -m bench.models`` (``--help`` for options). For each model (``<motion>-<solver>``) it
measures, on one thread and in the same run for both Jacobian modes:

- rollout time per scene at batch 1 and at batch ``--batch`` (inference mode);
- one training step at batch ``--batch``: forward + mixture NLL + backward + gradient clipping + Adam;
- the time of the rollout spent inside the motion model's EKF time update (``propagate``: solver
  step + Jacobian + covariance update), and its share, so one can tell whether the network or the
  dynamics dominate and what the Jacobian mode changes on the part it affects.

Scenes are synthetic (:func:`mtpgo.models.random_scenes.random_batch`): ``--agents`` agents each, 15
history steps (rounD) and 25 future steps. It prints a table and the autodiff / closed-form ratios.
Times are process CPU time (see :func:`_clock`), medians over the repetitions.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch_geometric.data import Batch

from mtpgo.models.build import build_model
from mtpgo.models.losses import nll_loss
from mtpgo.models.motion import JACOBIANS
from mtpgo.models.predictor import MTPGO
from mtpgo.models.random_scenes import random_batch
from mtpgo.scene import HISTORY_STEPS


def _clock() -> float:
    """Process CPU time [s].

    On a shared machine it does not count the time other processes hold the core (wall-clock medians
    swung 3x between identical runs here); one thread, so CPU ~ wall.
    """
    return time.process_time()


def _median_time(fn: Callable[[], Any], reps: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(reps):
        start = _clock()
        fn()
        times.append(_clock() - start)
    return statistics.median(times)


def _rollout(model: MTPGO, batch: Batch) -> Callable[[], Any]:
    def run() -> Any:
        with torch.inference_mode():
            return model(batch)

    return run


def _train_step(model: MTPGO, batch: Batch) -> Callable[[], None]:
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    target, mask = batch.y[..., :2], batch.fut_mask

    def run() -> None:
        opt.zero_grad(set_to_none=True)
        pred = model(batch)
        nll_loss(pred.pi, pred.mean, pred.cov, target, mask).backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    return run


def _propagate_time(model: MTPGO, batch: Batch) -> tuple[float, float]:
    """Seconds of one inference rollout spent in ``motion.propagate``, and the rollout's total."""
    spent = [0.0]
    original = model.motion.propagate

    def timed(*args: Any, **kwargs: Any) -> Any:
        start = _clock()
        out = original(*args, **kwargs)
        spent[0] += _clock() - start
        return out

    model.motion.propagate = timed  # type: ignore[method-assign]
    try:
        run = _rollout(model, batch)
        run()
        spent[0] = 0.0
        start = _clock()
        run()
        total = _clock() - start
    finally:
        del model.motion.propagate
    return spent[0], total


def bench_model(
    name: str, batch_size: int, agents: int, reps: int, train_reps: int
) -> dict[str, dict[str, float]]:
    """Measure one ``<motion>-<solver>`` model in both Jacobian modes; seconds and shares per mode."""
    motion, solver = name.split("-", 1)
    history = HISTORY_STEPS["round"]
    one = random_batch(0, agents=(agents,), history=history)
    many = random_batch(1, agents=(agents,) * batch_size, history=history)
    out: dict[str, dict[str, float]] = {}
    for jac in JACOBIANS:
        torch.manual_seed(0)
        model = build_model({"dataset": "round", "motion": motion, "solver": solver, "jacobian": jac}).eval()
        ekf_1, total_1 = _propagate_time(model, one)
        ekf_b, total_b = _propagate_time(model, many)
        row = {
            "rollout_1": _median_time(_rollout(model, one), reps),
            "rollout_b": _median_time(_rollout(model, many), max(1, reps // 4)) / batch_size,
            "ekf_1": ekf_1,
            "ekf_b": ekf_b / batch_size,
            "share_1": ekf_1 / total_1,
            "share_b": ekf_b / total_b,
        }
        model.train()
        row["train"] = _median_time(_train_step(model, many), train_reps)
        out[jac] = row
    return out


def _print_table(results: dict[str, dict[str, dict[str, float]]], b: int) -> None:
    head = (
        f"{'model':<10} {'jacobian':<9} {'ms/scene b=1':>12} {f'ms/scene b={b}':>14} {'train step s':>12} "
        f"{'EKF ms b=1':>10} {f'EKF ms/scene b={b}':>18} {'EKF share b=1':>13} {f'b={b}':>6}"
    )
    print(head)
    print("-" * len(head))
    for name, modes in results.items():
        for jac, r in modes.items():
            print(
                f"{name:<10} {jac:<9} {1e3 * r['rollout_1']:>12.2f} {1e3 * r['rollout_b']:>14.3f} "
                f"{r['train']:>12.3f} {1e3 * r['ekf_1']:>10.2f} {1e3 * r['ekf_b']:>18.3f} "
                f"{r['share_1']:>13.0%} {r['share_b']:>6.0%}"
            )
    print()
    print("autodiff / closed-form time ratios (> 1: closed form faster)")
    cols = ["rollout b=1", f"rollout b={b}", "train step", "EKF b=1", f"EKF b={b}"]
    print(f"{'model':<10} " + " ".join(f"{c:>12}" for c in cols))
    for name, modes in results.items():
        c, a = modes["closed"], modes["autodiff"]
        ratios = [a[k] / c[k] for k in ("rollout_1", "rollout_b", "train", "ekf_1", "ekf_b")]
        print(f"{name:<10} " + " ".join(f"{r:>11.2f}x" for r in ratios))


def main(argv: Sequence[str] | None = None) -> None:
    """Time the models of ``--models`` and print the tables."""
    parser = argparse.ArgumentParser(prog="python -m bench.models", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--models", nargs="+", default=["2xi-rk4", "st-rk4", "node2-rk4"], help="<motion>-<solver>"
    )
    parser.add_argument("--batch", type=int, default=128, help="scenes per batch (default 128)")
    parser.add_argument("--agents", type=int, default=9, help="agents per scene (default 9)")
    parser.add_argument("--reps", type=int, default=8, help="timed batch-1 rollouts (batch-N: reps / 4)")
    parser.add_argument("--train-reps", type=int, default=2, help="timed training steps (after one warm-up)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} thread, {args.agents} agents/scene, "
        f"{HISTORY_STEPS['round']} + 25 steps, hidden 64, M = 8, GAT+ dense; median process CPU times"
    )
    start = _clock()
    results = {
        name: bench_model(name, args.batch, args.agents, args.reps, args.train_reps) for name in args.models
    }
    _print_table(results, args.batch)
    print(f"\n(benchmark took {_clock() - start:.0f} s of CPU time)")


if __name__ == "__main__":
    main()
