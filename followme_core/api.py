"""The small core API the CLI is a thin layer over; usable from Python the same way."""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from followme_core import __version__
from followme_core.train.distributed import is_main_process, run_workers
from followme_core.errors import CheckpointError, OptionError
from followme_core.interfaces import Dataset, Metric, Predictor, TrainablePredictor, TrainConfig, TrainReport
from followme_core.lead_plan import require_plan_form
from followme_core.paths import atomic_write_bytes
from followme_core.plugin_system.manager import get_plugin_manager

RUN_FILE = "run.json"


def open_dataset(name: str, **options: Any) -> Dataset:
    """The registered data set ``name`` built with ``options`` (data_dir, cache_dir, windows, ...)."""
    return get_plugin_manager().create("dataset", name, **options)


#: Factory parameters filled from the data, never from user options.
DATA_PARAMETERS = ("frame_rate", "length_unit")


def predictor_option_names(name: str) -> list[str] | None:
    """The options predictor ``name``'s factory accepts (its keyword parameters less the data's
    ``frame_rate`` and ``length_unit``); None when it takes any (``**kwargs``)."""
    parameters = inspect.signature(get_plugin_manager().get("predictor", name).factory).parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return None
    return [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in DATA_PARAMETERS]


def create_predictor(name: str, checkpoint: str | Path | None = None, frame_rate: float | None = None, length_unit: str | None = None,
                     **options: Any) -> Predictor:
    """The registered predictor ``name`` built with ``options``; with ``checkpoint``, its trained parameters loaded from there.

    The data's ``frame_rate`` (frames per second) and ``length_unit`` ("ft", "m") go to factories
    that declare a parameter of that name, and a loaded predictor made for another rate is refused.
    An option the factory does not accept is an OptionError listing those it does.
    """
    factory = get_plugin_manager().get("predictor", name).factory
    if checkpoint is not None and options:
        raise OptionError(f"predictor {name!r}: options ({', '.join(options)}) do not apply to a trained run; its settings come from {checkpoint}")
    accepted = predictor_option_names(name)
    unknown = [key for key in options if accepted is not None and key not in accepted]
    if unknown:
        raise OptionError(f"predictor {name!r} has no option {', '.join(unknown)}; it accepts: {', '.join(accepted or []) or 'none'}")
    options = {key: _coerce_option(name, factory, key, value) for key, value in options.items()}
    for key, value in (("frame_rate", frame_rate), ("length_unit", length_unit)):
        if value is not None and key in inspect.signature(factory).parameters:
            options[key] = value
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


def check_plan_support(predictor: Predictor, dataset: Dataset) -> None:
    """One-line OptionError when ``predictor`` needs a lead-plan form that ``dataset`` does not provide."""
    require_plan_form(predictor.name, predictor.plan_form, dataset.name, dataset.plan_forms)


def _coerce_option(name: str, factory: Any, key: str, value: Any) -> Any:
    """``value`` as the type of the parameter's default (an int is a float where a float is wanted); OptionError otherwise."""
    parameter = inspect.signature(factory).parameters.get(key)
    default = None if parameter is None else parameter.default
    if default is None or default is inspect.Parameter.empty or isinstance(value, type(default)) and not (
            isinstance(value, bool) and not isinstance(default, bool)):
        return value
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    raise OptionError(f"predictor {name!r} option {key}: expected {type(default).__name__} (like its default {default!r}), got {value!r}")


def create_metrics(names: list[str] | None = None) -> dict[str, Metric]:
    """Metrics by name; every registered metric when ``names`` is None."""
    manager = get_plugin_manager()
    return {name: manager.create("metric", name) for name in (names if names is not None else manager.names("metric"))}


def train_predictor(
    predictor_name: str, dataset: Dataset, config: TrainConfig, trainer_name: str | None = None, command: str = "",
    predictor_options: dict[str, Any] | None = None,
) -> TrainReport:
    """Fit ``predictor_name`` (built with ``predictor_options``) on the train split, selecting on
    val, and save it to ``config.out_dir``.

    Writes the trained parameters and ``run.json`` (settings, trainer summary, version) there.
    """
    predictor = create_predictor(predictor_name, frame_rate=dataset.frame_rate, length_unit=dataset.length_unit, **(predictor_options or {}))
    if not isinstance(predictor, TrainablePredictor):
        raise OptionError(f"predictor {predictor_name!r} has nothing to train")
    check_plan_support(predictor, dataset)
    if config.threads is not None:
        set_torch_threads(config.threads)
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
        "predictor_options": predictor_options or {},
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


def default_threads(workers: int = 1) -> int:
    """Torch threads per training process: half this process's usable cores, shared among ``workers``.

    Leaving cores free keeps an epoch from collapsing when another process competes for them
    (STGCNN epochs went from 2.3 s to 54-61 s with all of two cores taken and one busy).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, cores // (2 * workers))


def set_torch_threads(threads: int) -> None:
    """Use ``threads`` intra-op threads in torch, where torch is installed (numpy trainers need none)."""
    if threads < 1:
        raise OptionError(f"threads: must be at least 1, got {threads}")
    if importlib.util.find_spec("torch") is not None:
        import torch

        torch.set_num_threads(threads)


def train_in_workers(num_workers: int, predictor_name: str, dataset_name: str, dataset_options: dict[str, Any], config: TrainConfig,
                     trainer_name: str | None = None, command: str = "", predictor_options: dict[str, Any] | None = None) -> None:
    """``train_predictor`` in ``num_workers`` local data-parallel workers (DDP); rank 0 saves the run.

    The windows are made (and cached) here first, so the workers memory-map one cached copy
    instead of each building its own.
    """
    dataset = open_dataset(dataset_name, **dataset_options)
    for split in ("train", "val"):
        dataset.windows(split, config.horizon)
    del dataset
    run_workers(num_workers, _train_worker, predictor_name, dataset_name, dataset_options, config, trainer_name, command, predictor_options)


def _train_worker(predictor_name: str, dataset_name: str, dataset_options: dict[str, Any], config: TrainConfig,
                  trainer_name: str | None, command: str, predictor_options: dict[str, Any] | None) -> None:
    train_predictor(predictor_name, open_dataset(dataset_name, **dataset_options), config, trainer_name, command, predictor_options)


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
