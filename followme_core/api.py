"""The small core API the CLI is a thin layer over; usable from Python the same way."""

from __future__ import annotations

import inspect
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from followme_core import __version__
from followme_core.train.distributed import is_main_process, run_workers
from followme_core.errors import CheckpointError, OptionError
from followme_core.interfaces import Dataset, Metric, Predictor, TrainablePredictor, TrainConfig, TrainReport
from followme_core.paths import atomic_write_bytes
from followme_core.plugin_system.manager import get_plugin_manager

RUN_FILE = "run.json"


def open_dataset(name: str, **options: Any) -> Dataset:
    """The registered data set ``name`` built with ``options`` (data_dir, cache_dir, windows, ...)."""
    return get_plugin_manager().create("dataset", name, **options)


def create_predictor(name: str, checkpoint: str | Path | None = None, frame_rate: float | None = None, **options: Any) -> Predictor:
    """The registered predictor ``name``; with ``checkpoint``, its trained parameters loaded from there.

    ``frame_rate`` (the data's, frames per second) goes to predictors whose factory takes one, and
    a loaded predictor made for another rate is refused.
    """
    factory = get_plugin_manager().get("predictor", name).factory
    if frame_rate is not None and "frame_rate" in inspect.signature(factory).parameters:
        options.setdefault("frame_rate", frame_rate)
    predictor = factory(**options)
    if checkpoint is not None:
        if not isinstance(predictor, TrainablePredictor):
            raise OptionError(f"predictor {name!r} is not trainable and reads no checkpoint")
        path = Path(checkpoint)
        if not path.is_dir():
            raise CheckpointError(f"{path}: no such run folder")
        predictor = type(predictor).load(path)
    made_for = getattr(predictor, "frame_rate", None)
    if frame_rate is not None and made_for is not None and abs(made_for - frame_rate) > 1e-9:
        raise OptionError(f"predictor {name!r} was made for {made_for:g} Hz data; these windows are {frame_rate:g} Hz")
    return predictor


def create_metrics(names: list[str] | None = None) -> dict[str, Metric]:
    """Metrics by name; every registered metric when ``names`` is None."""
    manager = get_plugin_manager()
    return {name: manager.create("metric", name) for name in (names if names is not None else manager.names("metric"))}


def train_predictor(
    predictor_name: str, dataset: Dataset, config: TrainConfig, trainer_name: str | None = None, command: str = ""
) -> TrainReport:
    """Fit ``predictor_name`` on the train split (selecting on val) and save it to ``config.out_dir``.

    Writes the trained parameters and ``run.json`` (settings, trainer summary, version) there.
    """
    predictor = create_predictor(predictor_name, frame_rate=dataset.frame_rate)
    if not isinstance(predictor, TrainablePredictor):
        raise OptionError(f"predictor {predictor_name!r} has nothing to train")
    trainer_name = trainer_name or predictor.default_trainer
    trainer = get_plugin_manager().create("trainer", trainer_name, config=config)
    main = is_main_process()
    if main:
        print(f"followme: loading {dataset.name} train/val windows at {config.horizon}", file=sys.stderr)
    train = dataset.windows("train", config.horizon)
    val = dataset.windows("val", config.horizon)
    report = trainer.fit(predictor, train.batch, val.batch)
    if not main:
        return report
    config.out_dir.mkdir(parents=True, exist_ok=True)
    predictor.save(config.out_dir)
    run = {
        "predictor": predictor_name,
        "trainer": trainer_name,
        "dataset": dataset.name,
        "protocol": train.protocol,
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(config).items()},
        "summary": report.summary,
        "predictor_settings": predictor.describe(),
        "followme_version": __version__,
        "command": command,
    }
    atomic_write_bytes(config.out_dir / RUN_FILE, json.dumps(run, indent=2).encode())
    return report


def train_in_workers(num_workers: int, predictor_name: str, dataset_name: str, dataset_options: dict[str, Any], config: TrainConfig,
                     trainer_name: str | None = None, command: str = "") -> None:
    """``train_predictor`` in ``num_workers`` local data-parallel workers (DDP); rank 0 saves the run."""
    run_workers(num_workers, _train_worker, predictor_name, dataset_name, dataset_options, config, trainer_name, command)


def _train_worker(predictor_name: str, dataset_name: str, dataset_options: dict[str, Any], config: TrainConfig,
                  trainer_name: str | None, command: str) -> None:
    train_predictor(predictor_name, open_dataset(dataset_name, **dataset_options), config, trainer_name, command)


def import_sources() -> dict[str, tuple[str, str]]:
    """The foreign checkpoint formats that ``import_checkpoint`` reads: name -> (predictor, what it is)."""
    manager = get_plugin_manager()
    return {source: (name, description) for name in manager.names("predictor")
            for source, description in getattr(manager.get("predictor", name).factory, "import_sources", {}).items()}


def import_checkpoint(source: str, file: str | Path, dataset: Dataset, horizon: str, out: str | Path, command: str = "") -> dict[str, Any]:
    """Turn ``file``, a checkpoint in the foreign format ``source``, into a run folder ``out`` that
    ``followme eval --checkpoint`` reads, for ``dataset`` at ``horizon``; returns its ``run.json``."""
    sources = import_sources()
    if source not in sources:
        formats = ", ".join(f"{name} ({description})" for name, (_, description) in sources.items())
        raise OptionError(f"--from: {source!r} is not a known checkpoint format; available: {formats or 'none'}")
    predictor_name = sources[source][0]
    predictor = create_predictor(predictor_name, frame_rate=dataset.frame_rate)
    provenance = predictor.import_checkpoint(source, Path(file), dataset.pred_len(horizon))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    predictor.save(out)
    run = {
        "predictor": predictor_name, "trainer": None, "dataset": dataset.name,
        "config": {"out_dir": str(out), "horizon": horizon, "seed": None},
        "summary": {"imported_from": source, "file": provenance.get("file"), "file_sha256": provenance.get("file_sha256")},
        "imported": provenance, "predictor_settings": predictor.describe(), "followme_version": __version__, "command": command,
    }
    atomic_write_bytes(out / RUN_FILE, json.dumps(run, indent=2).encode())
    return run


def read_run(path: str | Path) -> dict[str, Any]:
    """The ``run.json`` of a training run folder."""
    file = Path(path) / RUN_FILE
    try:
        return json.loads(file.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{file}: not a training run (no {RUN_FILE})") from None
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{file}: damaged ({exc})") from None
