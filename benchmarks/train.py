"""Training throughput: our vectorised IMLE step against the paper's own per-window train.py loop, same windows, same run.

Ours: minibatches of the recipe's size, the K = 20 samples a batch dimension of one forward pass.
The paper's loop (abduallahmohamed/FollowMe train.py, reproduced here on the CPU): its
FollowMe-STGCNN (noise drawn inside the forward pass), a DataLoader of precomputed per-window
tensors with batch size 1 and shuffling, 20 sequential forward passes per window concatenated,
its loss (best-of-20 MSE plus the w_trip-weighted triplet term, three ``.item()`` per window),
the window losses summed into one graph and one SGD step (lr 1e-3) every 128 windows.
Its validation every 2000 windows is not timed, like ours. Both engines run with ``--threads``
torch threads (default 1, as the paper's loop was timed), printed with the table.
The engines take turns, ``--rounds`` times, so that on a loaded machine both see the same load.
Prints windows per second of each, their ratio, and the process's peak memory.

    python benchmarks/train.py [--recipe default|paper] [--horizon 3s] [--windows 512] [--loop-windows 129] [--rounds 3] [--threads 1]

With ``--nproc 1,2`` it measures data-parallel scaling instead: one epoch of the real training loop
(``followme train --nproc N``) per worker count, windows per second and scaling efficiency.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

from followme_core import TrainConfig
from followme_core.api import open_dataset
from followme_core.scene import Batch
from followme_core.train.loop import make_optimizer
from followme_core.train.recipe import LoopSettings
from followme_plugins.predictors.stgcnn import NetworkSettings, StgcnnPredictor, window_noise
from followme_plugins.trainers.imle import TRAIN_STREAM, ImleTrainer

from paper_loop import time_paper_loop


def train_windows(trainer: ImleTrainer, predictor: StgcnnPredictor, windows: Batch) -> float:
    """Seconds for one pass of our optimiser steps over ``windows``."""
    network = predictor.network
    settings: LoopSettings = trainer.loop_settings()
    optimizer = make_optimizer(network, settings)
    network.train()
    started = time.perf_counter()
    for batch in windows.batches(settings.batch_size):
        optimizer.zero_grad(set_to_none=True)
        loss, _ = trainer.batch_loss(network, batch, window_noise(batch, trainer.recipe.samples, network.input_channels, 0, TRAIN_STREAM))
        loss.backward()
        optimizer.step()
    return time.perf_counter() - started


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="default", choices=["default", "paper"])
    parser.add_argument("--horizon", default="3s")
    parser.add_argument("--dataset", default="followme")
    parser.add_argument("--windows", type=int, default=512, help="windows timed for our trainer per round")
    parser.add_argument("--loop-windows", type=int, default=129, help="windows timed for the paper's loop per round (one of its SGD steps)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds, each timing both engines in turn, so that both see the same load")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of both engines")
    parser.add_argument("--nproc", default=None, help="instead: data-parallel scaling, e.g. 1,2 (one epoch of the real loop each)")
    args = parser.parse_args(argv)
    if args.nproc is not None:
        return scaling(args, [int(n) for n in args.nproc.split(",")])
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as ImleTrainer.fit trains

    train = open_dataset(args.dataset).windows("train", args.horizon).batch
    order = np.random.default_rng(0).permutation(len(train))
    trainer = ImleTrainer(TrainConfig(out_dir=Path("unused"), horizon=args.horizon, recipe=args.recipe))
    torch.manual_seed(0)
    predictor = StgcnnPredictor()
    predictor.build(NetworkSettings(trainer.recipe.variant, pred_len=train.pred_len, obs_len=train.obs_len), args.recipe)

    train_windows(trainer, predictor, train[order[:16]])  # warm-up
    time_paper_loop(train[order[:8]])
    engines = (
        ("ours (vectorised)", args.windows, lambda w: train_windows(trainer, predictor, w)),
        ("paper's loop", args.loop_windows, time_paper_loop),
    )
    seconds = {label: 0.0 for label, _, _ in engines}
    for round_ in range(args.rounds):
        for label, count, timer in engines:
            seconds[label] += timer(train[order[round_ * count : (round_ + 1) * count]])
    rows = [
        (label, count * args.rounds, torch.get_num_threads(), seconds[label], count * args.rounds / seconds[label])
        for label, count, _ in engines
    ]
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print(
        f"training throughput, {args.dataset} train {args.horizon}, recipe {args.recipe}, K={trainer.recipe.samples}, "
        f"batch {trainer.loop_settings().batch_size}, torch {torch.__version__}, {os.cpu_count()} cores"
    )
    print(f"| {'method':<18} | windows | threads | seconds | windows/s |")
    print(f"| {'-' * 18} | ------: | ------: | ------: | --------: |")
    for label, count, threads, seconds, rate in rows:
        print(f"| {label:<18} | {count:>7} | {threads:>7} | {seconds:>7.2f} | {rate:>9.1f} |")
    print(f"ratio: {rows[0][4] / rows[1][4]:.1f}x; peak memory (max RSS): {peak_mib:.0f} MiB")


def scaling(args: argparse.Namespace, worker_counts: list[int]) -> None:
    """Windows per second of one training epoch with each number of DDP workers (gloo, this machine),
    timed inside the loop (``train_seconds`` of the epoch, validation excluded), and the scaling efficiency."""
    import json
    import tempfile

    from followme_core.api import train_in_workers, train_predictor
    from followme_core.train.loop import LOG_FILE

    dataset = open_dataset(args.dataset)
    rows = []
    for workers in worker_counts:
        out = Path(tempfile.mkdtemp()) / "run"
        config = TrainConfig(out_dir=out, horizon=args.horizon, epochs=1, recipe=args.recipe)
        if workers == 1:
            torch.set_num_threads(args.threads)
            train_predictor("stgcnn", dataset, config)
        else:
            train_in_workers(workers, "stgcnn", args.dataset, {}, config)
        record = json.loads((out / LOG_FILE).read_text().splitlines()[-1])
        windows = len(dataset.windows("train", args.horizon).batch)
        rows.append((workers, windows, record["train_seconds"], windows / record["train_seconds"], record["loss"]))
    base = rows[0][3] / rows[0][0]
    print(
        f"data-parallel training, {args.dataset} train {args.horizon}, recipe {args.recipe}, one epoch, gloo on this machine "
        f"({os.cpu_count()} cores), torch {torch.__version__}"
    )
    print("| workers | windows | seconds | windows/s | efficiency | epoch loss |")
    print("| ------: | ------: | ------: | --------: | ---------: | ---------: |")
    for workers, windows, seconds, rate, loss in rows:
        print(f"| {workers:>7} | {windows:>7} | {seconds:>7.2f} | {rate:>9.1f} | {rate / (base * workers):>10.2f} | {loss:>10.4g} |")


if __name__ == "__main__":
    sys.exit(main())
