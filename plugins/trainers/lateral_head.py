"""Fitting a plan network's lateral head (``stgcnn_variants.plan.LateralHead``) after IMLE.

IMLE pulls each window's closest sample towards the truth and trains no mean across the lead's
path: on FollowMe validation at 5 s, the mean of the shipped plan model's 20 samples was 0.97 ft off
the true offset from the route-follow line on average, the line itself 0.91 ft. The head learns that
offset from what the network already has (how the path turns, the samples' mean offset, the ego's
observation), with the network frozen: an L1 fit on the train split, from the prediction noise of
every window, keeping the epoch with the lowest validation error. ``calibrate`` then chooses how far
the samples' mean is snapped onto the head's line. Importing this module does not import torch.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from followme_core import Batch, OptionError
from followme_core.errors import TrainingDivergedError
from followme_plugins.predictors.stgcnn import centred, window_noise

if TYPE_CHECKING:
    import torch

    from followme_plugins.predictors.stgcnn_variants.plan import Network

#: The fit's settings: AdamW on the L1 error, minibatches of windows, validated every few epochs.
#: Chosen once on 5 s validation (an MLP of this size reached 0.50-0.52 ft by epoch 100 there).
EPOCHS = 100
LR = 1e-3
WEIGHT_DECAY = 1e-2
BATCH_SIZE = 128
VALIDATE_EVERY = 5


@dataclass(frozen=True)
class LateralFit:
    """What ``fit_lateral_head`` did: the epoch kept and, on the validation windows, the mean absolute
    error (feet) of the offset from the route-follow line given by the head, by the samples' mean, and by
    the line itself (offset 0)."""

    epochs: int
    best_epoch: int
    val_error_ft: float
    val_error_samples_mean_ft: float
    val_error_line_ft: float
    train_windows: int
    val_windows: int
    seconds: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def lateral_examples(
    network: Network, windows: Batch, num_samples: int, seed: int, batch_size: int = 512
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``Network.lateral_examples`` on ``windows`` (the head's inputs ``[B, F]``, the true and the samples'
    mean offsets ``[B, T_pred]``, feet), from the prediction noise of ``num_samples`` samples at ``seed``."""
    import torch

    if windows.future is None:
        raise OptionError("lateral head: the windows it is fit on need the ego's future")
    parts = []
    with torch.no_grad():
        for part in windows.batches(batch_size):
            noise = window_noise(part, num_samples, network.input_channels, seed)
            future = torch.from_numpy(centred(part.future, part).astype("float32"))
            parts.append(network.lateral_examples(*network.batch_inputs(part), noise, future))
    inputs, truth, samples_mean = (torch.cat(column) for column in zip(*parts))
    return inputs, truth, samples_mean


def fit_lateral_head(network: Network, train: Batch, val: Batch, num_samples: int = 20, seed: int = 0) -> LateralFit:
    """Fit ``network``'s lateral head on ``train`` (everything else frozen), keeping the epoch with the
    lowest validation L1 error on ``val``; the head's start is drawn from ``seed``."""
    import torch

    from followme_core.train.loop import epoch_order

    head = network.lateral_head
    if head is None:
        raise OptionError("lateral head: this network has none (built without PlanNetworkSettings.lateral_head)")
    started = time.perf_counter()
    network.eval()
    x_train, y_train, _ = lateral_examples(network, train, num_samples, seed)
    x_val, y_val, samples_mean = lateral_examples(network, val, num_samples, seed)
    with torch.no_grad():
        head.centre.copy_(x_train.mean(0))
        head.scale.copy_(x_train.std(0).clamp_min(1e-6))
    with torch.random.fork_rng(devices=[]):  # the caller's generator is left as it was
        torch.manual_seed(seed)
        for layer in head.mlp:
            if isinstance(layer, torch.nn.Linear):
                layer.reset_parameters()
    optimizer = torch.optim.AdamW(head.parameters(), lr=LR, weight_decay=WEIGHT_DECAY)

    def val_error() -> float:
        with torch.no_grad():
            return float((head(x_val) - y_val).abs().mean())

    best_error, best_epoch, best_state = float("inf"), 0, None
    for epoch in range(EPOCHS):
        order = torch.from_numpy(epoch_order(len(x_train), seed, epoch))
        for start in range(0, len(order), BATCH_SIZE):
            rows = order[start : start + BATCH_SIZE]
            loss = (head(x_train[rows]) - y_train[rows]).abs().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        if (epoch + 1) % VALIDATE_EVERY == 0 and (error := val_error()) < best_error:
            best_error, best_epoch, best_state = error, epoch + 1, {k: v.clone() for k, v in head.state_dict().items()}
    if best_state is None:
        raise TrainingDivergedError("lateral head: its validation error was not a finite number at any check")
    head.load_state_dict(best_state)
    return LateralFit(
        EPOCHS,
        best_epoch,
        best_error,
        float((samples_mean - y_val).abs().mean()),
        float(y_val.abs().mean()),
        len(train),
        len(val),
        round(time.perf_counter() - started, 1),
    )
