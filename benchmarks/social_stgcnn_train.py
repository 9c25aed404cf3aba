"""Training throughput of Social-STGCNN (windows per second, one CPU thread by default).

Times the authors' optimisation step (forward, bivariate NLL over agents with known futures,
backward, SGD) over shuffled minibatches of padded windows, excluding data loading; then
inference (forecast and 20 samples) on the same windows.

    python benchmarks/social_stgcnn_train.py --dataset eth_ucy --scene zara1
    python benchmarks/social_stgcnn_train.py --dataset followme --horizon 3s
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from followme_core.api import open_dataset
from followme_plugins.predictors.social_stgcnn import SocialStgcnnPredictor, SocialStgcnnSettings, network_inputs
from followme_plugins.predictors.social_stgcnn_network import window_nll
from followme_plugins.trainers.nll import AgentFutures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default="eth_ucy")
    parser.add_argument("--scene", default="zara1", help="for eth_ucy")
    parser.add_argument("--horizon", default=None, help="default: the data set's first")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dataset = open_dataset(args.dataset, **({"scene": args.scene} if args.dataset == "eth_ucy" else {}))
    horizon = args.horizon or next(iter(dataset.horizons))
    agents = AgentFutures.of(dataset.windows("train", horizon).batch)
    windows = agents.windows
    torch.manual_seed(0)
    predictor = SocialStgcnnPredictor()
    network = predictor.build(SocialStgcnnSettings(pred_len=windows.pred_len, obs_len=windows.obs_len), "benchmark")
    optimizer = torch.optim.SGD(network.parameters(), lr=0.01)
    order = np.random.default_rng(0).permutation(len(windows))
    minibatches = [windows[order[(i * args.batch_size) % len(windows) :][: args.batch_size]] for i in range(args.steps)]
    started = time.perf_counter()
    for minibatch in minibatches:
        rows, num = agents.rows(minibatch), minibatch.obs.shape[2]
        obs, mask, _ = network_inputs(minibatch)
        mean, std, corr = network(obs, mask)
        target = torch.from_numpy(agents.targets[rows, :, :num].astype(np.float32))
        loss = window_nll(target, mean, std, corr, torch.from_numpy(agents.known[rows, :num]))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    train_seconds = time.perf_counter() - started
    trained = sum(len(m) for m in minibatches)
    started = time.perf_counter()
    for batch in windows.batches(512):
        predictor.predict(batch, 20, 0)
    predict_seconds = time.perf_counter() - started
    print(
        json.dumps(
            {
                "dataset": args.dataset,
                "scene": args.scene if args.dataset == "eth_ucy" else None,
                "horizon": horizon,
                "threads": args.threads,
                "batch_size": args.batch_size,
                "mean_agents_per_window": round(float(windows.mask.sum(1).mean()), 1),
                "padded_agents": windows.obs.shape[2],
                "train_windows_per_s": round(trained / train_seconds, 1),
                "predict_windows_per_s_k20": round(len(windows) / predict_seconds, 1),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
