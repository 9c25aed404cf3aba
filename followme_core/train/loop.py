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
from dataclasses import MISSING, asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from followme_core.train import CONFIG_FILE, LOG_FILE, STATE_FILE
from followme_core import __version__
from followme_core.train.distributed import rank_and_world_size
from followme_core.errors import CheckpointError, MissingDependencyError, OptionError, TrainingDivergedError
from followme_core.paths import atomic_write_bytes
from followme_core.scene import Batch
from followme_core.train.recipe import BestOnValidation, LoopSettings, Selection

CURVES_FILE = "train_curves.png"

#: ``loss(minibatch, epoch) -> (scalar loss to minimise, named floats to log)``.
LossFunction = Callable[[Batch, int], tuple[torch.Tensor, Mapping[str, float]]]
#: ``validate() -> scores`` (e.g. best-of-20 ADE/FDE in feet) of the model as it is now.
Validation = Callable[[], Mapping[str, float]]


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
        raise CheckpointError(
            f"{file}: {'an empty file' if not data else 'not a PyTorch checkpoint'}; expected the zip archive "
            "torch.save writes, holding a followme state dict"
        )
    try:
        content = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises a variety of types for truncated or foreign files
        # torch's own text advises weights_only=False, i.e. running the file's code: never shown.
        raise CheckpointError(
            f"{file}: a truncated or foreign PyTorch file ({type(exc).__name__}), not a followme state dict of tensors, numbers and strings"
        ) from None
    if not isinstance(content, dict):
        raise CheckpointError(f"{file}: expected a dict of state, got {type(content).__name__}")
    return content


def unfinished_run(run_dir: Path) -> str:
    """What to say of a run folder whose training has not finished (a checkpoint to resume, no model yet)."""
    try:
        done = len((run_dir / LOG_FILE).read_text().splitlines())
        of = f" of {json.loads((run_dir / CONFIG_FILE).read_text())['loop']['epochs']}"
    except (OSError, ValueError, KeyError, TypeError):
        done, of = "?", ""
    return f"{run_dir}: unfinished ({done}{of} epochs): finish it with the same `followme train` and --resume, then use it"


def save_network(run_dir: Path, stem: str, record: Mapping[str, Any], state_dict: Mapping[str, torch.Tensor]) -> None:
    """``STEM.pt`` (the state dict with the JSON ``record`` that rebuilds the network) and a readable ``STEM.json``."""
    run_dir = Path(run_dir)
    _write_torch_file(run_dir / f"{stem}.pt", {"record": json.dumps(record), "state_dict": dict(state_dict)})
    atomic_write_bytes(run_dir / f"{stem}.json", _json_bytes(record))


def load_network(run_dir: Path, stem: str, file_format: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """The record and state dict ``save_network`` wrote; CheckpointError when missing, damaged or of another format."""
    file = Path(run_dir) / f"{stem}.pt"
    if not file.exists() and (Path(run_dir) / STATE_FILE).exists():
        raise CheckpointError(unfinished_run(Path(run_dir)))
    content = read_torch_file(file)
    try:
        record = json.loads(content["record"])
        found = record["format"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{file}: no network record ({type(exc).__name__}: {exc})") from None
    if found != file_format:
        try:
            made_by = f"followme {json.loads((Path(run_dir) / 'run.json').read_text())['followme_version']}"
        except (OSError, ValueError, KeyError, TypeError):
            made_by = "another followme version"
        raise CheckpointError(
            f"{file}: format {found!r} (made by {made_by}), this version reads {file_format!r}: train it again or use that version"
        )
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


def _global_mean(
    value: torch.Tensor, parts: Mapping[str, float], share: int, total: int, world_size: int
) -> tuple[float, dict[str, float]]:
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
        self.started, self.first_epoch = time.perf_counter(), None

    def time_left(self, epoch: int) -> str:
        """The time the epochs after ``epoch`` will take at this process's mean epoch time so far."""
        if self.first_epoch is None:
            self.first_epoch = epoch
        left = self.epochs - epoch - 1
        if left == 0:
            return ""
        seconds = (time.perf_counter() - self.started) / (epoch - self.first_epoch + 1) * left
        return f", about {seconds / 60:.0f} min left" if seconds >= 90 else f", about {seconds:.0f} s left"

    def step(self, epoch: int, step: int, loss: float) -> None:
        if self.live:
            bar = "#" * (20 * step // self.steps)
            print(f"\repoch {epoch + 1}/{self.epochs} [{bar:<20}] loss {loss:.4g}", end="", file=sys.stderr, flush=True)

    def epoch(self, record: Mapping[str, Any], best_epoch: int) -> None:
        scores = "  ".join(f"val {k} {v:.3f}" for k, v in record["val"].items())
        left = self.time_left(record["epoch"])
        line = f"epoch {record['epoch'] + 1}/{self.epochs} loss {record['loss']:.4g}  {scores}  (best epoch {best_epoch + 1}{left})"
        print(("\r" if self.live else "") + line + "\x1b[K" * self.live, file=sys.stderr, flush=True)


@dataclass
class _Kept:
    """The model the selection keeps; ``provisional`` while none is selected and the latest epoch's stands in."""

    epoch: int = -1
    scores: dict[str, float] = field(default_factory=dict)
    state_dict: dict[str, torch.Tensor] | None = None
    provisional: bool = True

    @classmethod
    def of(cls, model: torch.nn.Module, epoch: int, scores: Mapping[str, float], provisional: bool = False) -> _Kept:
        return cls(epoch, dict(scores), {k: v.detach().clone() for k, v in model.state_dict().items()}, provisional)

    @property
    def selected_scores(self) -> dict[str, float] | None:
        return None if self.provisional else self.scores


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
    selection: Selection | None = None,
    check: Validation | None = None,
    run_config_defaults: Mapping[str, Any] | None = None,
) -> FitResult:
    """Train ``model`` on ``train`` and keep the model ``selection`` (default: best ``ade`` on validation) picks.

    ``validate()`` scores the model after every epoch; within-epoch checks (``selection.checks_after``)
    score it with ``check()`` (default ``validate``). ``run_config`` (JSON-ready) is saved beside the
    log together with ``settings``, ``selection`` and ``seed``; with ``resume`` the run continues from
    ``run_dir``'s last checkpoint, which must have been made with the same configuration, except for
    settings the version that made it did not have, where the current value is that setting's
    default (``run_config_defaults``, the loop's own from ``LoopSettings``): a later release adds a
    setting with the default that does what the earlier ones did. Returns with the kept model's
    weights loaded.
    """
    started = time.perf_counter()
    selection = selection or BestOnValidation()
    rank, world_size = rank_and_world_size()
    run_dir = Path(run_dir)
    config = {"loop": asdict(settings), "selection": selection.describe(), "seed": seed, "train_windows": len(train), **(run_config or {})}
    defaults = {"loop": field_defaults(LoopSettings), **(run_config_defaults or {})}
    optimizer = make_optimizer(model, settings)
    scheduler = make_scheduler(optimizer, settings)
    history, kept = _start(run_dir, config, defaults, model, optimizer, scheduler, resume, write=rank == 0)
    resumed_from = len(history)
    epochs = _Epochs(model, loss, train, settings, selection, check or validate, seed, run_dir / STATE_FILE)
    progress = _Progress(settings.epochs, len(epochs.starts)) if rank == 0 else None
    for epoch in range(len(history), settings.epochs):
        record, kept = epochs.train(epoch, optimizer, kept, progress, saved=len(history))
        record["lr"] = optimizer.param_groups[0]["lr"]
        scheduler.step()
        model.eval()
        record["val"] = _scores(validate, selection.on if selection.at_epoch_end else None)
        history.append(record)
        if selection.at_epoch_end and selection.eligible(epoch) and selection.keeps(record["val"], kept.selected_scores):
            kept = _Kept.of(model, epoch, record["val"])
        elif kept.provisional:
            kept = _Kept.of(model, epoch, record["val"], provisional=True)
        if rank == 0:
            _save(run_dir, config, history, kept, model, optimizer, scheduler)
            progress.epoch(record, kept.epoch)
    if rank == 0:
        _plot_curves(history, run_dir / CURVES_FILE)
    model.load_state_dict(kept.state_dict)
    return FitResult(kept.epoch, kept.scores, history, resumed_from, time.perf_counter() - started)


class _Epochs:
    """One epoch's optimiser steps over shuffled minibatches, and the selection's within-epoch checks."""

    def __init__(
        self,
        model: torch.nn.Module,
        loss: LossFunction,
        train: Batch,
        settings: LoopSettings,
        selection: Selection,
        check: Validation,
        seed: int,
        state_file: Path,
    ) -> None:
        self.rank, self.world_size = rank_and_world_size()
        self.model, self.train_windows, self.settings, self.selection, self.check = model, train, settings, selection, check
        self.seed, self.state_file = seed, state_file
        if self.world_size > 1:
            from torch.nn.parallel import DistributedDataParallel

            self.loss: LossFunction = DistributedDataParallel(_LossModule(model, loss))
        else:
            self.loss = loss
        size = settings.batch_size
        smallest = size if settings.drop_last else self.world_size
        self.starts = [s for s in range(0, len(train), size) if min(size, len(train) - s) >= smallest]
        if not self.starts:
            raise OptionError(f"batch_size: {size} leaves no full minibatch of the {len(train)} training windows (drop_last)")

    def train(
        self, epoch: int, optimizer: torch.optim.Optimizer, kept: _Kept, progress: _Progress | None, saved: int
    ) -> tuple[dict[str, Any], _Kept]:
        """The epoch's record (mean loss and parts, checks, time) and the model kept after it."""
        model, settings, rank, world_size = self.model, self.settings, self.rank, self.world_size
        model.train()
        order = epoch_order(len(self.train_windows), self.seed, epoch)
        total, parts_total, check_log = 0.0, {}, []
        started = time.perf_counter()
        for step, start in enumerate(self.starts):
            minibatch = order[start : start + settings.batch_size]
            share = minibatch[rank::world_size]
            value, parts = self.loss(self.train_windows[share], epoch)
            if not torch.isfinite(value):
                held = f"{self.state_file} holds epoch {saved}" if saved else "no epoch was saved"
                raise TrainingDivergedError(f"training diverged: loss {value.item()} at epoch {epoch + 1}, step {step + 1}; {held}")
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
            if self.selection.checks_after(epoch, start, seen):
                model.eval()
                scores = _scores(self.check, self.selection.on)
                model.train()
                selected = self.selection.keeps(scores, kept.selected_scores)
                if selected:
                    kept = _Kept.of(model, epoch, scores)
                check_log.append({"windows": seen, **scores, "selected": selected})
        steps = len(self.starts)
        record = {
            "epoch": epoch,
            "loss": total / steps,
            **{k: v / steps for k, v in parts_total.items()},
            "workers": world_size,
            "train_seconds": round(time.perf_counter() - started, 3),
        }
        if not self.selection.at_epoch_end:
            record["checks"] = check_log
        return record, kept


def _scores(validate: Validation, required: str | None) -> dict[str, float]:
    scores = {name: float(v) for name, v in validate().items()}
    if required is not None and required not in scores:
        raise OptionError(f"selection: validation gives {sorted(scores)}, not {required!r}")
    return scores


def _start(
    run_dir: Path,
    config: Mapping[str, Any],
    defaults: Mapping[str, Any],
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    resume: bool,
    write: bool,
) -> tuple[list[dict[str, Any]], _Kept]:
    """The history and kept model to continue from: restored with ``resume``, else none (the config written)."""
    if resume:
        return _restore(run_dir, config, defaults, model, optimizer, scheduler)
    if (run_dir / STATE_FILE).exists():
        raise OptionError(f"{run_dir}: already holds a training run; pass --resume to continue it or choose another --out")
    if write:
        atomic_write_bytes(run_dir / CONFIG_FILE, _json_bytes(config))
    return [], _Kept()


def _save(
    run_dir: Path,
    config: Mapping[str, Any],
    history: list[dict[str, Any]],
    kept: _Kept,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
) -> None:
    _write_torch_file(
        run_dir / STATE_FILE,
        {
            "config": json.dumps(config, sort_keys=True),
            "followme_version": __version__,
            "history": json.dumps(history),
            "best": json.dumps({"epoch": kept.epoch, "scores": kept.scores, "provisional": kept.provisional}),
            "model": model.state_dict(),
            "best_model": kept.state_dict,
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
        },
    )
    atomic_write_bytes(run_dir / LOG_FILE, "".join(json.dumps(r) + "\n" for r in history).encode())


def _plot_curves(history: list[dict[str, Any]], out: Path) -> None:
    from followme_core.scoring.plotting import plot_training_curves

    try:
        plot_training_curves(history, out)
    except MissingDependencyError as exc:
        print(f"followme: no training curves ({exc})", file=sys.stderr)


def field_defaults(cls: type) -> dict[str, Any]:
    """The declared defaults of dataclass ``cls``'s fields, JSON-ready (nested dataclasses as dicts), for ``fit``'s
    ``run_config_defaults``; fields without a default are left out."""
    defaults = {}
    for f in fields(cls):
        if f.default is not MISSING:
            defaults[f.name] = asdict(f.default) if is_dataclass(f.default) else f.default
        elif f.default_factory is not MISSING:
            value = f.default_factory()
            defaults[f.name] = asdict(value) if is_dataclass(value) else value
        if is_dataclass(f.type) and isinstance(f.type, type):
            defaults.setdefault(f.name, field_defaults(f.type))
    return json.loads(json.dumps(defaults))


def config_changes(
    saved: Mapping[str, Any], current: Mapping[str, Any], defaults: Mapping[str, Any], where: str = ""
) -> tuple[list[str], list[str]]:
    """How ``current`` differs from the ``saved`` configuration of a run: (changed settings, as dotted names with
    their saved and current values, ``loop.epochs: 3 -> 5``; settings the saved run lacks that ``current`` has at
    their ``defaults``, as dotted names)."""
    changed, added = [], []
    for key in sorted({*saved, *current}):
        name = f"{where}{key}"
        if key not in saved and key in current and key in defaults and current[key] == defaults[key]:
            added.append(name)
        elif isinstance(saved.get(key), dict) and isinstance(current.get(key), dict):
            more_changed, more_added = config_changes(saved[key], current[key], defaults.get(key) or {}, f"{name}.")
            changed += more_changed
            added += more_added
        elif saved.get(key) != current.get(key):
            was, now = (json.dumps(d[key]) if key in d else "unset" for d in (saved, current))
            changed.append(f"{name}: {was} -> {now}")
    return changed, added


def _restore(
    run_dir: Path,
    config: Mapping[str, Any],
    defaults: Mapping[str, Any],
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
) -> tuple[list[dict[str, Any]], _Kept]:
    """Load the last checkpoint of ``run_dir`` into the model, optimizer and scheduler."""
    state_file = run_dir / STATE_FILE
    if not state_file.exists():
        raise CheckpointError(f"{state_file}: nothing to resume (no checkpoint); start the run without --resume")
    state = read_torch_file(state_file)
    try:
        saved_config = json.loads(state["config"])
        version = state.get("followme_version")
        made_by = f"followme {version}" if version else "a followme before 0.2.0"
        changed, added = config_changes(saved_config, json.loads(json.dumps(config, sort_keys=True)), defaults)
        if changed and version != __version__:
            finish = f"pip install 'followme-drive=={version}'" if version else "the version that made it"
            raise CheckpointError(
                f"{run_dir}: made by {made_by}, whose settings differ from this version's ({', '.join(changed)}): "
                f"finish it with {finish} or start a new run"
            )
        if changed:
            raise CheckpointError(f"{run_dir}: --resume with other settings than the run was started with ({', '.join(changed)})")
        if added:
            print(f"followme: {run_dir} was made by {made_by}; resuming with {', '.join(added)} at their defaults", file=sys.stderr)
        history = json.loads(state["history"])
        best = json.loads(state["best"])
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{state_file}: not a checkpoint of this model ({type(exc).__name__}: {exc})") from None
    print(f"followme: resuming {run_dir} after epoch {len(history)}", file=sys.stderr)
    return history, _Kept(best["epoch"], best["scores"], state["best_model"], best.get("provisional", False))
