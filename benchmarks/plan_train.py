"""Training cost of the plan model: one IMLE optimiser step of recipe ``plan`` (stgcnn-plan) against
``default`` (stgcnn) on the same FollowMe train windows, alternating in one run. Prints a table and
the ratio.

    python benchmarks/plan_train.py [--horizon 3s] [--steps 10] [--threads 2]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from followme_core import TrainConfig
from followme_core.api import create_predictor, open_dataset
from followme_core.train.loop import make_optimizer
from followme_plugins.predictors.stgcnn import window_noise
from followme_plugins.trainers.imle import TRAIN_STREAM, ImleTrainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", default="3s")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)  # as ImleTrainer.fit trains

    train = open_dataset("followme").windows("train", args.horizon).batch
    order = np.random.default_rng(0).permutation(len(train))
    runs = {}
    for recipe, name in (("default", "stgcnn"), ("plan", "stgcnn-plan")):
        trainer = ImleTrainer(TrainConfig(out_dir=Path("unused"), horizon=args.horizon, recipe=recipe))
        predictor = create_predictor(name)
        torch.manual_seed(0)
        network = predictor.build(predictor.network_settings(trainer.recipe.variant, train), recipe)
        runs[recipe] = (trainer, network, make_optimizer(network, trainer.loop_settings()), [])
    batch_size = runs["default"][0].loop_settings().batch_size
    for step in range(args.steps + 1):
        batch = train[order[(step * batch_size) % len(train) :][:batch_size]]
        for trainer, network, optimizer, seconds in runs.values():
            started = time.perf_counter()
            noise = window_noise(batch, trainer.recipe.samples, network.input_channels, 0, TRAIN_STREAM)
            loss, _ = trainer.batch_loss(network, batch, noise)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            if step:  # the first step warms up
                seconds.append(time.perf_counter() - started)
    print(f"IMLE training step, FollowMe train {args.horizon}, batch {batch_size}, K = 20, {args.threads} threads, {args.steps} steps each")
    print(f"| {'recipe':<8} | parameters | median s/step |")
    print(f"| {'-' * 8} | ---------: | ------------: |")
    medians = {}
    for recipe, (_, network, _, seconds) in runs.items():
        medians[recipe] = float(np.median(seconds))
        print(f"| {recipe:<8} | {sum(p.numel() for p in network.parameters()):>10} | {medians[recipe]:>13.3f} |")
    ratio = medians["plan"] / medians["default"]
    print(f"ratio plan / default: {ratio:.2f}x")


if __name__ == "__main__":
    main()
