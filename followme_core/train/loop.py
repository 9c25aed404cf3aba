"""The torch training loop every torch trainer reuses: epochs, minibatches, checkpoints, resume.

A run folder holds, beside what the trainer saves at the end:

- ``train_state.pt``: model, optimizer, scheduler and best-model state dicts plus the history,
  written with torch.save through a temporary file and a rename after every epoch, so a kill at
  any moment leaves the previous epoch's state loadable; read with ``weights_only=True``.
- ``train_log.jsonl``: one JSON object per finished epoch, rewritten from that state.
- ``train_config.json``: the run's settings; ``resume`` refuses a folder whose settings differ.
- ``train_curves.png``: loss and validation scores per epoch (with the ``plot`` extra).

Randomness is keyed to (seed, epoch, window), never to the process: the shuffle of epoch e is
drawn from (seed, e), and the trainer's ``loss`` gets the epoch to key its noise. So the same
seed gives the same model, and a resumed run the same model as an uninterrupted one.

Data-parallel runs (followme_core.train.distributed) use the same loop: every worker draws the same
global minibatch, trains on its share (every world_size-th window of it) through
``DistributedDataParallel``, which averages the gradients, and only rank 0 writes files and
progress. Each share's loss is weighted by its size, so the step equals the one-worker step on
the whole minibatch up to floating-point summation order (for losses that are means over
windows and models without batch statistics); a final minibatch smaller than the number of
workers is skipped by all of them.
"""

from __future__ import annotations

import io
import json
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from followme_core.train.distributed import rank_and_world_size
from followme_core.errors import CheckpointError, MissingDependencyError, OptionError, TrainingDivergedError
from followme_core.paths import atomic_write_bytes
from followme_core.scene import Batch

STATE_FILE = "train_state.pt"
LOG_FILE = "train_log.jsonl"
CONFIG_FILE = "train_config.json"
CURVES_FILE = "train_curves.png"

#: ``loss(minibatch, epoch) -> (scalar loss to minimise, named floats to log)``.
LossFunction = Callable[[Batch, int], tuple[torch.Tensor, Mapping[str, float]]]
#: ``validate() -> scores`` (e.g. best-of-20 ADE/FDE in feet) of the model as it is now.
Validation = Callable[[], Mapping[str, float]]


@dataclass(frozen=True)
class LoopSettings:
    """How to optimise.

    Attributes:
        epochs: passes over the training windows.
        batch_size: windows per optimiser step.
        optimizer: ``sgd``, ``adam`` or ``adamw``.
        lr: initial learning rate.
        schedule: ``step`` (lr x ``gamma`` every ``step_epochs``), ``cosine`` (to 0 at the last epoch) or ``constant``.
        weight_decay, momentum: optimiser settings (momentum for sgd only).
        grad_clip: clip the gradient's global norm to this, or None.
        select_on: the validation score (lower is better) that picks the best model.
        select_every_windows: where set, the model is scored for selection (by the ``select``
            callable given to ``fit``) after every this many training windows within an epoch,
            and only then, instead of at the end of each epoch; the paper's train.py uses 2000.
        select_from_epoch: the first epoch (0-based) whose scores may select a model; until one
            is selected the latest epoch's model stands in.
        select_min_gain: the relative improvement over the selected model's score that a new
            score needs (the paper's train.py: 0.03, i.e. 3% lower).
        drop_last: skip each epoch's last minibatch when it is smaller than ``batch_size`` (the
            paper's train.py never steps on it; at 8 s it would be a full-lr step on 5 windows).
    """

    epochs: int
    batch_size: int
    optimizer: str = "sgd"
    lr: float = 1e-3
    schedule: str = "constant"
    step_epochs: int = 40
    gamma: float = 0.1
    weight_decay: float = 0.0
    momentum: float = 0.0
    grad_clip: float | None = None
    select_on: str = "ade"
    select_every_windows: int | None = None
    select_from_epoch: int = 0
    select_min_gain: float = 0.0
    drop_last: bool = False

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1:
            raise OptionError(f"epochs and batch_size: must be at least 1, got {self.epochs} and {self.batch_size}")
        if self.optimizer not in ("sgd", "adam", "adamw"):
            raise OptionError(f"optimizer: {self.optimizer!r} is not one of sgd, adam, adamw")
        if self.schedule not in ("step", "cosine", "constant"):
            raise OptionError(f"schedule: {self.schedule!r} is not one of step, cosine, constant")
        if self.select_every_windows is not None and self.select_every_windows < 1:
            raise OptionError(f"select_every_windows: must be at least 1, got {self.select_every_windows}")
        if not 0.0 <= self.select_min_gain < 1.0:
            raise OptionError(f"select_min_gain: must be in [0, 1), got {self.select_min_gain}")


@dataclass
class FitResult:
    """What the loop did; the model holds the best-on-validation weights afterwards."""

    best_epoch: int
    best_scores: dict[str, float]
    history: list[dict[str, Any]] = field(default_factory=list)
    resumed_from_epoch: int = 0
    seconds: float = 0.0


def make_optimizer(model: torch.nn.Module, settings: LoopSettings) -> torch.optim.Optimizer:
    params = model.parameters()
    if settings.optimizer == "sgd":
        return torch.optim.SGD(params, lr=settings.lr, momentum=settings.momentum, weight_decay=settings.weight_decay)
    if settings.optimizer == "adam":
        return torch.optim.Adam(params, lr=settings.lr, weight_decay=settings.weight_decay)
    return torch.optim.AdamW(params, lr=settings.lr, weight_decay=settings.weight_decay)


def make_scheduler(optimizer: torch.optim.Optimizer, settings: LoopSettings) -> torch.optim.lr_scheduler.LRScheduler:
    """Stepped once per epoch."""
    if settings.schedule == "step":
        return torch.optim.lr_scheduler.StepLR(optimizer, settings.step_epochs, settings.gamma)
    if settings.schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, settings.epochs)
    return torch.optim.lr_scheduler.ConstantLR(optimizer, factor=1.0, total_iters=0)


def epoch_order(num_windows: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled window order of ``epoch``, keyed to (seed, epoch)."""
    return np.random.default_rng([seed, epoch]).permutation(num_windows)


def read_torch_file(file: Path) -> dict[str, Any]:
    """A dict saved with torch.save, unpickled with ``weights_only=True``; CheckpointError if unreadable."""
    try:
        data = file.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"{file}: missing") from None
    if not data.startswith(b"PK\x03\x04"):
        raise CheckpointError(f"{file}: {'an empty file' if not data else 'not a PyTorch checkpoint'}; expected the zip archive "
                              "torch.save writes, holding a followme state dict")
    try:
        content = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises a variety of types for truncated or foreign files
        # torch's own text advises weights_only=False, i.e. running the file's code: never shown.
        raise CheckpointError(f"{file}: a truncated or foreign PyTorch file ({type(exc).__name__}), not a followme state dict "
                              "of tensors, numbers and strings") from None
    if not isinstance(content, dict):
        raise CheckpointError(f"{file}: expected a dict of state, got {type(content).__name__}")
    return content


def save_network(run_dir: Path, stem: str, record: Mapping[str, Any], state_dict: Mapping[str, torch.Tensor]) -> None:
    """``STEM.pt`` (the state dict with the JSON ``record`` that rebuilds the network) and a readable ``STEM.json``."""
    run_dir = Path(run_dir)
    _write_torch_file(run_dir / f"{stem}.pt", {"record": json.dumps(record), "state_dict": dict(state_dict)})
    atomic_write_bytes(run_dir / f"{stem}.json", _json_bytes(record))


def load_network(run_dir: Path, stem: str, file_format: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """The record and state dict ``save_network`` wrote; CheckpointError when missing, damaged or of another format."""
    file = Path(run_dir) / f"{stem}.pt"
    content = read_torch_file(file)
    try:
        record = json.loads(content["record"])
        found = record["format"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{file}: no network record ({type(exc).__name__}: {exc})") from None
    if found != file_format:
        raise CheckpointError(f"{file}: format {found!r}, expected {file_format!r}")
    return record, content["state_dict"]


def _write_torch_file(file: Path, content: dict[str, Any]) -> None:
    buffer = io.BytesIO()
    torch.save(content, buffer)
    atomic_write_bytes(file, buffer.getvalue())


class _LossModule(torch.nn.Module):
    """Lets DistributedDataParallel drive a trainer's loss function: its forward is the loss, over ``model``."""

    def __init__(self, model: torch.nn.Module, loss: LossFunction) -> None:
        super().__init__()
        self.model = model
        self.loss = loss

    def forward(self, batch: Batch, epoch: int) -> tuple[torch.Tensor, Mapping[str, float]]:
        return self.loss(batch, epoch)


def _global_mean(value: torch.Tensor, parts: Mapping[str, float], share: int, total: int, world_size: int) -> tuple[float, dict[str, float]]:
    """The minibatch's loss and parts as one worker on all of it would log them."""
    if world_size == 1:
        return value.item(), dict(parts)
    import torch.distributed as dist

    packed = torch.tensor([value.item(), *parts.values()], dtype=torch.float64) * share
    dist.all_reduce(packed)
    packed /= total
    return float(packed[0]), dict(zip(parts, packed[1:].tolist()))


def _json_bytes(value: Any) -> bytes:
    return json.dumps(value, indent=2, sort_keys=True).encode()


class _Progress:
    """One line on stderr: redrawn during an epoch on a terminal, printed once per epoch otherwise."""

    def __init__(self, epochs: int, steps: int) -> None:
        self.epochs, self.steps = epochs, steps
        self.live = sys.stderr.isatty()

    def step(self, epoch: int, step: int, loss: float) -> None:
        if self.live:
            bar = "#" * (20 * step // self.steps)
            print(f"\repoch {epoch + 1}/{self.epochs} [{bar:<20}] loss {loss:.4g}", end="", file=sys.stderr, flush=True)

    def epoch(self, record: Mapping[str, Any], best_epoch: int) -> None:
        scores = "  ".join(f"val {k} {v:.3f}" for k, v in record["val"].items())
        line = f"epoch {record['epoch'] + 1}/{self.epochs} loss {record['loss']:.4g}  {scores}  (best epoch {best_epoch + 1})"
        print(("\r" if self.live else "") + line + "\x1b[K" * self.live, file=sys.stderr, flush=True)


def fit(
    model: torch.nn.Module,
    loss: LossFunction,
    train: Batch,
    validate: Validation,
    settings: LoopSettings,
    seed: int,
    run_dir: Path,
    resume: bool = False,
    run_config: Mapping[str, Any] | None = None,
    select: Validation | None = None,
) -> FitResult:
    """Train ``model`` on ``train``, keep the epoch with the lowest ``validate()[settings.select_on]``.

    With ``settings.select_every_windows``, ``select()`` (default ``validate``) scores the model
    within epochs instead and the selection follows ``settings.select_*`` (the paper's rule).
    ``run_config`` (JSON-ready) is saved beside the log together with ``settings`` and ``seed``;
    with ``resume`` the run continues from ``run_dir``'s last checkpoint, which must have been
    made with the same configuration. Returns with the best model's weights loaded.
    """
    started = time.perf_counter()
    rank, world_size = rank_and_world_size()
    main = rank == 0
    run_dir = Path(run_dir)
    config = {"loop": asdict(settings), "seed": seed, "train_windows": len(train), **(run_config or {})}
    optimizer = make_optimizer(model, settings)
    scheduler = make_scheduler(optimizer, settings)
    state_file = run_dir / STATE_FILE
    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {"epoch": -1, "scores": {}, "state_dict": None, "provisional": True}
    checks = settings.select_every_windows
    if resume:
        history, best = _restore(run_dir, config, model, optimizer, scheduler)
    elif state_file.exists():
        raise OptionError(f"{run_dir}: already holds a training run; pass --resume to continue it or choose another --out")
    elif main:
        atomic_write_bytes(run_dir / CONFIG_FILE, _json_bytes(config))
    resumed_from = len(history)
    if world_size > 1:
        from torch.nn.parallel import DistributedDataParallel

        step_loss: Callable[[Batch, int], tuple[torch.Tensor, Mapping[str, float]]] = DistributedDataParallel(_LossModule(model, loss))
    else:
        step_loss = loss

    smallest = settings.batch_size if settings.drop_last else world_size
    starts = [s for s in range(0, len(train), settings.batch_size) if min(settings.batch_size, len(train) - s) >= smallest]
    steps = len(starts)
    if not steps:
        raise OptionError(f"batch_size: {settings.batch_size} leaves no full minibatch of the {len(train)} training windows (drop_last)")
    progress = _Progress(settings.epochs, steps) if main else None
    for epoch in range(len(history), settings.epochs):
        model.train()
        order = epoch_order(len(train), seed, epoch)
        total, parts_total, check_log = 0.0, {}, []
        epoch_started = time.perf_counter()
        for step, start in enumerate(starts):
            minibatch = order[start : start + settings.batch_size]
            share = minibatch[rank::world_size]
            value, parts = step_loss(train[share], epoch)
            if not torch.isfinite(value):
                kept = f"{state_file} holds epoch {len(history)}" if history else "no epoch was saved"
                raise TrainingDivergedError(f"training diverged: loss {value.item()} at epoch {epoch + 1}, step {step + 1}; {kept}")
            optimizer.zero_grad(set_to_none=True)
            (value * (len(share) * world_size / len(minibatch))).backward()
            if settings.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
            optimizer.step()
            step_value, step_parts = _global_mean(value.detach(), parts, len(share), len(minibatch), world_size)
            total += step_value
            for name, part in step_parts.items():
                parts_total[name] = parts_total.get(name, 0.0) + float(part)
            if progress is not None:
                progress.step(epoch, step + 1, total / (step + 1))
            seen = start + len(minibatch)
            if checks and epoch >= settings.select_from_epoch and seen // checks > start // checks:
                model.eval()
                check = _scores(select or validate, settings.select_on)
                model.train()
                selected = _improves(check, best, settings)
                if selected:
                    best = _snapshot(model, epoch, check)
                check_log.append({"windows": seen, **check, "selected": selected})
        train_seconds = time.perf_counter() - epoch_started
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        model.eval()
        scores = _scores(validate, None if checks else settings.select_on)
        record = {"epoch": epoch, "loss": total / steps, **{k: v / steps for k, v in parts_total.items()}, "lr": lr, "val": scores,
                  "workers": world_size, "train_seconds": round(train_seconds, 3), **({"checks": check_log} if checks else {})}
        history.append(record)
        if not checks and epoch >= settings.select_from_epoch and _improves(scores, best, settings):
            best = _snapshot(model, epoch, scores)
        elif best["provisional"]:
            best = {**_snapshot(model, epoch, scores), "provisional": True}
        if not main:
            continue
        _write_torch_file(state_file, {
            "config": json.dumps(config, sort_keys=True),
            "history": json.dumps(history),
            "best": json.dumps({"epoch": best["epoch"], "scores": best["scores"], "provisional": best["provisional"]}),
            "model": model.state_dict(),
            "best_model": best["state_dict"],
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
        })
        atomic_write_bytes(run_dir / LOG_FILE, "".join(json.dumps(r) + "\n" for r in history).encode())
        progress.epoch(record, best["epoch"])

    if main:
        _plot_curves(history, run_dir / CURVES_FILE)
    model.load_state_dict(best["state_dict"])
    return FitResult(best["epoch"], best["scores"], history, resumed_from, time.perf_counter() - started)


def _scores(validate: Validation, required: str | None) -> dict[str, float]:
    scores = {name: float(v) for name, v in validate().items()}
    if required is not None and required not in scores:
        raise OptionError(f"select_on: validation gives {sorted(scores)}, not {required!r}")
    return scores


def _improves(scores: Mapping[str, float], best: Mapping[str, Any], settings: LoopSettings) -> bool:
    """Whether ``scores`` select a new model: the first, or lower than the selected one by ``select_min_gain``."""
    if best["provisional"]:
        return True
    return scores[settings.select_on] < best["scores"][settings.select_on] * (1.0 - settings.select_min_gain)


def _snapshot(model: torch.nn.Module, epoch: int, scores: Mapping[str, float]) -> dict[str, Any]:
    return {"epoch": epoch, "scores": dict(scores), "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "provisional": False}


def _plot_curves(history: list[dict[str, Any]], out: Path) -> None:
    from followme_core.scoring.plotting import plot_training_curves

    try:
        plot_training_curves(history, out)
    except MissingDependencyError as exc:
        print(f"followme: no training curves ({exc})", file=sys.stderr)


def _restore(
    run_dir: Path, config: Mapping[str, Any], model: torch.nn.Module, optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Load the last checkpoint of ``run_dir`` into the model, optimizer and scheduler."""
    state_file = run_dir / STATE_FILE
    if not state_file.exists():
        raise CheckpointError(f"{state_file}: nothing to resume (no checkpoint); start the run without --resume")
    state = read_torch_file(state_file)
    try:
        saved_config = json.loads(state["config"])
        if saved_config != json.loads(json.dumps(config, sort_keys=True)):
            changed = sorted(k for k in {*saved_config, *config} if saved_config.get(k) != config.get(k))
            raise CheckpointError(f"{run_dir}: --resume with other settings than the run was started with ({', '.join(changed)})")
        history = json.loads(state["history"])
        best = json.loads(state["best"])
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{state_file}: not a checkpoint of this model ({type(exc).__name__}: {exc})") from None
    best["state_dict"] = state["best_model"]
    best.setdefault("provisional", False)
    print(f"followme: resuming {run_dir} after epoch {len(history)}", file=sys.stderr)
    return history, best
