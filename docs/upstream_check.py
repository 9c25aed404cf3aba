"""Our `paper` training step against the paper's own code, on the same weights, noise and windows.

    python docs/upstream_check.py UPSTREAM_CLONE PUBLISHED_DIR HORIZON [--windows 16] [--seeds 40]

UPSTREAM_CLONE is a checkout of github.com/abduallahmohamed/FollowMe (its model.py is imported
from there; nothing of it is copied here), PUBLISHED_DIR ../shared/data/followme/published.
Prints JSON: (1) the published weights through our training loss on our training windows (K =
20, our noise) and our one-sample validation loss, to set beside the published curves; (2) the
largest differences of outputs, loss and gradients between the upstream model.py with train.py's
loss and ours on the first ``--windows`` training windows; (3) the first step's loss of our
initialisation and of the upstream model.py's for seeds 0 .. ``--seeds`` - 1 (our loss, each
seed's first minibatch and noise). CPU, one thread; a few minutes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from followme_core import TrainConfig
from followme_core.api import open_dataset
from followme_core.train.loop import epoch_order
from followme_plugins.predictors.stgcnn import NetworkSettings, StgcnnPredictor, network_inputs, window_noise
from followme_plugins.predictors.stgcnn_import import UPSTREAM_NAMES
from followme_plugins.predictors.stgcnn_variants.paper import Network as PaperNetwork
from followme_plugins.trainers.imle import TRAIN_STREAM, ImleTrainer

FRAMES = {"3s": 30, "5s": 50, "8s": 80}


class FixedNoise:
    """Stands in for model.py's MultivariateNormal, so its forward pass takes our noise."""

    value: torch.Tensor

    def sample(self, shape: tuple[int, ...]) -> torch.Tensor:
        return self.value


def upstream_input(batch, i: int) -> torch.Tensor:
    """Window ``i`` as dataset.py hands it to model.py: ``[1, T_obs, N, 5]`` displacements and one-hot classes, first frame zero."""
    n = int(batch.mask[i].sum())
    positions = torch.from_numpy(batch.obs[i, :, :n].astype(np.float64))
    x = torch.zeros(1, positions.shape[0], n, 5)
    x[0, 1:, :, :2] = (positions[1:] - positions[:-1]).float()
    x[0, 1:, :, 2:] = torch.eye(3)[torch.from_numpy(batch.classes[i, :n].astype(np.int64))]
    return x


def upstream_loss(model, batch, noise: torch.Tensor, frames: int, triplet_weight: float) -> tuple[torch.Tensor, torch.Tensor]:
    """train.py's loss over ``batch`` (mean over windows) and the outputs ``[B, 20, T, 2]``, with ``noise [B, 20, 2]``."""
    fixed = FixedNoise()
    model.local.noise = fixed
    mse = torch.nn.MSELoss()
    total, outputs = 0.0, []
    for i in range(len(batch)):
        x = upstream_input(batch, i)
        last = torch.from_numpy(batch.obs[i, -1, 0].astype(np.float64))
        target = torch.diff(torch.cat([last[None], torch.from_numpy(batch.future[i].astype(np.float64))]), dim=0).float()[None]
        futures = []
        for k in range(noise.shape[1]):
            fixed.value = noise[i, k][None]
            futures.append(model(x))
        pred = torch.cat(futures, 0)
        error = ((pred - target) ** 2).sum(dim=(-1, -2))
        _, indices = torch.sort(error)
        triplet = mse(pred[indices[0]], pred[indices[1]]) - mse(pred[indices[0]], pred[indices[-1]])
        total = total + error.min() / (frames * 2) + triplet_weight * triplet
        outputs.append(pred)
    return total / len(batch), torch.stack(outputs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("upstream", type=Path)
    parser.add_argument("published", type=Path)
    parser.add_argument("horizon", choices=FRAMES)
    parser.add_argument("--windows", type=int, default=16)
    parser.add_argument("--seeds", type=int, default=40)
    args = parser.parse_args()
    sys.path.insert(0, str(args.upstream))
    from model import FollowMeSTGCNN

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    frames = FRAMES[args.horizon]
    dataset = open_dataset("followme")
    train, val = dataset.windows("train", args.horizon).batch, dataset.windows("val", args.horizon).batch
    trainer = ImleTrainer(TrainConfig(out_dir=Path("unused"), horizon=args.horizon, recipe="paper"))
    predictor = StgcnnPredictor()
    predictor.import_checkpoint("followme-paper", args.published / f"FMSTGCNN_{frames}.npz", frames)
    network = predictor.network
    out: dict[str, object] = {"horizon": args.horizon, "triplet_weight": trainer.recipe.triplet_weight, "train_windows": len(train)}

    with torch.no_grad():
        parts = []
        order = epoch_order(len(train), 0, 0)
        for start in range(0, len(train) - 127, 128):
            batch = train[order[start : start + 128]]
            parts.append(trainer.batch_loss(network, batch, window_noise(batch, 20, 2, 0, TRAIN_STREAM))[1])
        val_total = sum(trainer.batch_loss(network, b, window_noise(b, 1, 2, 0, 0))[1]["fit"] * len(b) for b in val.batches(256))
    out["published_weights"] = {
        "train_loss": float(np.mean([p["fit"] + trainer.recipe.triplet_weight * p["triplet"] for p in parts])),
        "triplet_per_window": float(np.mean([p["triplet"] for p in parts])),
        "val_loss_one_sample": val_total / len(val),
    }

    upstream = FollowMeSTGCNN(pred_time=frames)
    upstream.load_state_dict({name: network.state_dict()[ours].clone() for name, ours in UPSTREAM_NAMES.items()})
    batch = train[np.arange(args.windows)]
    noise = window_noise(batch, 20, 2, 0, TRAIN_STREAM)
    network.zero_grad()
    ours_loss, _ = trainer.batch_loss(network, batch, noise)
    ours_loss.backward()
    theirs_loss, theirs_out = upstream_loss(upstream, batch, noise, frames, trainer.recipe.triplet_weight)
    theirs_loss.backward()
    ours_out = network.predict_steps(*network_inputs(batch), noise)[0].detach()
    params = dict(network.named_parameters())
    out["same_weights_noise_windows"] = {
        "windows": args.windows,
        "max_output_difference_ft": float((theirs_out.detach() - ours_out).abs().max()),
        "loss_ours": ours_loss.item(),
        "loss_upstream": theirs_loss.item(),
        "max_relative_gradient_difference": max(
            float((params[UPSTREAM_NAMES[name]].grad - p.grad).abs().max() / p.grad.abs().max()) for name, p in upstream.named_parameters()
        ),
    }

    first = []
    with torch.no_grad():
        for seed in range(args.seeds):
            batch = train[epoch_order(len(train), seed, 0)[:128]]
            noise = window_noise(batch, 20, 2, seed, TRAIN_STREAM)
            torch.manual_seed(seed)
            ours = PaperNetwork(NetworkSettings("paper", pred_len=frames))
            torch.manual_seed(seed)
            theirs = FollowMeSTGCNN(pred_time=frames)
            mapped = PaperNetwork(NetworkSettings("paper", pred_len=frames))
            mapped.load_state_dict({o: theirs.state_dict()[u] for u, o in UPSTREAM_NAMES.items()})
            first.append((trainer.batch_loss(ours, batch, noise)[0].item(), trainer.batch_loss(mapped, batch, noise)[0].item()))
    ours_first, theirs_first = np.array(first).T
    out["first_step_loss"] = {
        "seeds": args.seeds,
        "ours_median_quartiles": np.percentile(ours_first, [50, 25, 75]).round(1).tolist(),
        "upstream_median_quartiles": np.percentile(theirs_first, [50, 25, 75]).round(1).tolist(),
        "upstream_lower": int((theirs_first < ours_first).sum()),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
