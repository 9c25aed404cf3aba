"""The small core API the CLI is a thin layer over; usable from Python (a notebook) the same way.

Every ``followme`` command is a call here: ``train``, ``evaluate``, ``score``, ``export_model``,
``plot_predictions``, ``analyze_errors`` (+ ``write_error_analysis``), ``analyze_fusion`` (+
``write_fusion_analysis``), ``calibrate_spread`` (``calibrate``), ``lead_plan_check`` (``analyze lead-plan``), ``load_model`` +
``read_scene`` (``predict``), ``import_tracks`` (``data import``), ``open_dataset(...).info()``
(``data info``), ``plugin_report`` and ``register_plugin_commands`` (``plugins``, plugin commands),
``simulate`` (+ ``save_rollouts``, ``plot_rollouts``; ``simulate``). Importing it imports no torch.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import os
import shlex
import sys
from contextlib import nullcontext
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from followme_core import __version__
from followme_core.train import CONFIG_FILE, STATE_FILE
from followme_core.train.distributed import is_main_process, run_workers
from followme_core.errors import CheckpointError, DataError, OptionError, PluginError
from followme_core.data.track_import import import_tracks  # noqa: F401 (followme data import)
from followme_core.scene import Batch, Scene
from followme_core.interfaces import (
    AnalysablePredictor,
    Dataset,
    Metric,
    Predictor,
    TrainablePredictor,
    TrainConfig,
    TrainReport,
    metric_unit,
)
from followme_core.lead_plan import LeadPlan, require_plan_form
from followme_core.locks import folder_lock
from followme_core.metric_context import MetricContext
from followme_core.paths import atomic_write_bytes, check_writable, write_json  # noqa: F401 (check_writable: for the CLI)
from followme_core.plugin_system.manager import KINDS, get_plugin_manager
from followme_core.runtime import card_path, model_scene, read_scene  # noqa: F401 (for the CLI and notebooks)
from followme_core.sample_spread import LATERAL_SCALE_GRID, ROUTE_SNAP_GRID, SPREAD_GRID, calibrate
from followme_core.scoring.displacement import best_of_k_ade
from followme_core.scoring.evaluation import evaluate as score_windows
from followme_core.scoring.evaluation import predict_checked, split_by_context
from followme_core.scoring.reports import Evaluation, fusion_analysis, predictions, score_file
from followme_core.scoring.selection import select_windows, window_id
from followme_core.whatif import Candidate, WhatIfResult
from followme_core.whatif import optimise as optimise_plan  # noqa: F401 (followme whatif --optimise, route planners)
from followme_core.whatif import whatif  # noqa: F401 (followme whatif, route planners)
from followme_core.whatif import no_reaction_measures, outside_variation  # noqa: F401 (followme whatif --json)

RUN_FILE = "run.json"
#: Where ``calibrate_spread`` records its choice, beside the checkpoint.
CALIBRATION_FILE = "calibration.json"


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


def create_predictor(
    name: str, checkpoint: str | Path | None = None, frame_rate: float | None = None, length_unit: str | None = None, **options: Any
) -> Predictor:
    """The registered predictor ``name`` built with ``options``; with ``checkpoint``, its trained parameters loaded from there.

    The data's ``frame_rate`` (frames per second) and ``length_unit`` ("ft", "m") go to factories
    that declare a parameter of that name, and a loaded predictor made for another rate is refused.
    An option the factory does not accept is an OptionError listing those it does.
    """
    factory = get_plugin_manager().get("predictor", name).factory
    if checkpoint is not None and options:
        raise OptionError(
            f"predictor {name!r}: options ({', '.join(options)}) do not apply to a trained run; its settings come from {checkpoint}"
        )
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
    if (
        default is None
        or default is inspect.Parameter.empty
        or isinstance(value, type(default))
        and not (isinstance(value, bool) and not isinstance(default, bool))
    ):
        return value
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    raise OptionError(f"predictor {name!r} option {key}: expected {type(default).__name__} (like its default {default!r}), got {value!r}")


def create_metrics(names: Sequence[str] | None = None) -> dict[str, Metric]:
    """Metrics by name (or alias); every registered metric when ``names`` is None. PluginError names
    every unknown one and lists the available ones."""
    manager = get_plugin_manager()
    available = manager.names("metric")
    unknown = [name for name in names or () if not _registered(manager, name)]
    if unknown:
        raise PluginError(f"unknown metric(s) {', '.join(unknown)}; available: {', '.join(available)}")
    return {name: manager.create("metric", name) for name in (names if names is not None else available)}


def _registered(manager: Any, name: str) -> bool:
    try:
        manager.get("metric", name)
    except PluginError:
        return False
    return True


def train_predictor(
    predictor_name: str,
    dataset: Dataset,
    config: TrainConfig,
    trainer_name: str | None = None,
    command: str = "",
    predictor_options: dict[str, Any] | None = None,
) -> TrainReport:
    """Fit ``predictor_name`` (built with ``predictor_options``) on the train split, selecting on
    val, and save it to ``config.out_dir``.

    Writes the trained parameters and ``run.json`` (settings, trainer summary, version) there.
    """
    predictor = create_predictor(
        predictor_name, frame_rate=dataset.frame_rate, length_unit=dataset.length_unit, **(predictor_options or {})
    )
    if not isinstance(predictor, TrainablePredictor):
        raise OptionError(f"predictor {predictor_name!r} has nothing to train")
    check_plan_support(predictor, dataset)
    if config.threads is not None:
        set_torch_threads(config.threads)
    main = is_main_process()
    # One process per run folder: a second train into it is refused while this one runs (rank 0 holds it).
    with folder_lock(config.out_dir, "train") if main else nullcontext():
        trainer_name = trainer_name or predictor.default_trainer
        trainer = get_plugin_manager().create("trainer", trainer_name, config=config)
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


def default_threads(workers: int | None = None) -> int:
    """Torch threads per training process: half this process's usable cores, shared among ``workers``
    (default: torchrun's ``LOCAL_WORLD_SIZE`` workers on this machine, else 1).

    Leaving cores free keeps an epoch from collapsing when another process competes for them
    (STGCNN epochs went from 2.3 s to 54-61 s with all of two cores taken and one busy).
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    workers = workers or int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    return max(1, cores // (2 * workers))


def set_torch_threads(threads: int) -> None:
    """Use ``threads`` intra-op threads in torch, where torch is installed (numpy trainers need none)."""
    if threads < 1:
        raise OptionError(f"threads: must be at least 1, got {threads}")
    if importlib.util.find_spec("torch") is not None:
        import torch

        torch.set_num_threads(threads)


def train_in_workers(
    num_workers: int,
    predictor_name: str,
    dataset_name: str,
    dataset_options: dict[str, Any],
    config: TrainConfig,
    trainer_name: str | None = None,
    command: str = "",
    predictor_options: dict[str, Any] | None = None,
) -> None:
    """``train_predictor`` in ``num_workers`` local data-parallel workers (DDP); rank 0 saves the run.

    The windows are made (and cached) here first, so the workers memory-map one cached copy
    instead of each building its own.
    """
    dataset = open_dataset(dataset_name, **dataset_options)
    for split in ("train", "val"):
        dataset.windows(split, config.horizon)
    del dataset
    run_workers(num_workers, _train_worker, predictor_name, dataset_name, dataset_options, config, trainer_name, command, predictor_options)


def _train_worker(
    predictor_name: str,
    dataset_name: str,
    dataset_options: dict[str, Any],
    config: TrainConfig,
    trainer_name: str | None,
    command: str,
    predictor_options: dict[str, Any] | None,
) -> None:
    train_predictor(predictor_name, open_dataset(dataset_name, **dataset_options), config, trainer_name, command, predictor_options)


def import_sources() -> dict[str, tuple[str, str]]:
    """The foreign checkpoint formats that ``import_checkpoint`` reads: name -> (predictor, what it is)."""
    manager = get_plugin_manager()
    return {
        source: (name, description)
        for name in manager.names("predictor")
        for source, description in getattr(manager.get("predictor", name).factory, "import_sources", {}).items()
    }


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
    with folder_lock(out, "import-checkpoint"):
        held = [name for name in (RUN_FILE, STATE_FILE, CONFIG_FILE) if (out / name).exists()]
        if held:
            raise OptionError(f"{out}: already holds a run ({', '.join(held)}); choose another --out (train refuses it too)")
        out.mkdir(parents=True, exist_ok=True)
        predictor.save(out)
        return _write_imported_run(out, predictor, predictor_name, dataset, horizon, source, provenance, command)


def _write_imported_run(
    out: Path,
    predictor: Predictor,
    predictor_name: str,
    dataset: Dataset,
    horizon: str,
    source: str,
    provenance: dict[str, Any],
    command: str,
) -> dict[str, Any]:
    run = {
        "predictor": predictor_name,
        "trainer": None,
        "dataset": dataset.name,
        "config": {"out_dir": str(out), "horizon": horizon, "seed": None},
        "summary": {"imported_from": source, "file": provenance.get("file"), "file_sha256": provenance.get("file_sha256")},
        "imported": provenance,
        "predictor_settings": predictor.describe(),
        "followme_version": __version__,
        "command": command,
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


def export_model(
    out: str | Path,
    checkpoint: str | Path | None = None,
    predictor: str | None = None,
    horizon: str | None = None,
    dataset_options: dict[str, Any] | None = None,
    dtype: str = "float32",
    score: bool = True,
    num_samples: int = 20,
    seed: int = 0,
    command: str = "",
    predictor_options: dict[str, Any] | None = None,
    exporter: str = "torchscript",
) -> dict[str, Any]:
    """``followme export``: a trained run (``checkpoint``) or an untrained ``predictor`` at ``horizon``
    to the ONNX graph ``out``, scored on the test split when ``score``, and its card written once beside it. Returns the card."""
    from followme_core.runtime import OnnxPredictor, export

    if (checkpoint is None) == (predictor is None):
        raise OptionError("export: give exactly one of a checkpoint (a run folder) or a predictor name")
    options = dict(dataset_options or {})
    extra: dict[str, Any] = {}
    if checkpoint is not None:
        run = read_run(checkpoint)
        predictor, horizon = run["predictor"], run["config"]["horizon"]
        options["name"] = run["dataset"]
        extra = {"source_checkpoint": str(checkpoint), "training_command": run.get("command"), "training_summary": run.get("summary")}
    elif horizon is None:
        raise OptionError("export: a horizon is needed with a predictor name")
    dataset = open_dataset(options.pop("name", "followme"), **options)
    model = create_predictor(predictor, checkpoint, dataset.frame_rate, dataset.length_unit, **(predictor_options or {}))
    out = Path(out)
    windows = dataset.windows("test", horizon)
    card = export.export_onnx(
        model,
        out,
        horizon,
        windows.protocol["obs_len"],
        dataset.pred_len(horizon),
        dataset.frame_rate,
        {"dataset": dataset.name, "neighbour_radius": windows.protocol["neighbour_radius"], **extra},
        dtype,
        card_file=False,
        exporter=exporter,
    )
    if score:
        # Every metric by name: one the data lacks the context for is an error rather than left off the card.
        metrics = get_plugin_manager().names("metric")
        result = evaluate(OnnxPredictor(out, card=card), dataset, "test", horizon, metrics, num_samples, seed).report
        card["test_metrics"] = {
            "split": "test",
            "n_windows": result["n_windows"],
            "num_samples": num_samples,
            "seed": seed,
            "protocol": result["protocol"],
            "metrics": result["metrics"],
            "units": result["units"],
            "measured_with": shlex.join(
                [
                    "followme",
                    "eval",
                    "--predictor",
                    "onnx",
                    "--model",
                    str(out),
                    "--horizon",
                    horizon,
                    "--dataset",
                    dataset.name,
                    "--samples",
                    str(num_samples),
                    "--seed",
                    str(seed),
                    "--json",
                ]
            ),
        }
    card["export_command"] = command
    export.write_card(out, card)  # once, complete
    return card


# The commands' work, callable from Python (a notebook) as the CLI calls it.


def train(
    predictor_name: str,
    config: TrainConfig,
    dataset_name: str = "followme",
    dataset_options: dict[str, Any] | None = None,
    trainer_name: str | None = None,
    command: str = "",
    predictor_options: dict[str, Any] | None = None,
    workers: int = 1,
) -> dict[str, Any] | None:
    """``followme train``: fit and save to ``config.out_dir``, in ``workers`` local DDP workers or, under
    torchrun, as one of its workers. Returns the run's ``run.json``; None on workers other than rank 0."""
    from followme_core.train import distributed

    dataset_options = dataset_options or {}
    if workers > 1:
        train_in_workers(workers, predictor_name, dataset_name, dataset_options, config, trainer_name, command, predictor_options)
    elif distributed.launched_by_torchrun():
        distributed.init_process_group()
        try:
            train_predictor(predictor_name, open_dataset(dataset_name, **dataset_options), config, trainer_name, command, predictor_options)
            main = is_main_process()
        finally:
            distributed.destroy_process_group()
        if not main:
            return None
    else:
        train_predictor(predictor_name, open_dataset(dataset_name, **dataset_options), config, trainer_name, command, predictor_options)
    return read_run(config.out_dir)


def _dataset(dataset: Dataset | str) -> Dataset:
    return open_dataset(dataset) if isinstance(dataset, str) else dataset


def _predictor(predictor: Predictor | str, dataset: Dataset) -> Predictor:
    return (
        create_predictor(predictor, frame_rate=dataset.frame_rate, length_unit=dataset.length_unit)
        if isinstance(predictor, str)
        else predictor
    )


def evaluate(
    predictor: Predictor | str,
    dataset: Dataset | str = "followme",
    split: str = "test",
    horizon: str = "3s",
    metrics: list[str] | None = None,
    num_samples: int = 20,
    seed: int = 0,
    batch_size: int = 512,
    keep_samples: bool = False,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: str | None = None,
    warn: Callable[[str], None] | None = None,
) -> Evaluation:
    """``followme eval``: ``metrics`` (default: every registered metric the data has the context for;
    ``warn`` hears of the others) of ``predictor`` on ``split`` at ``horizon``; ``.report`` is the
    ``--json`` output, ``.save_samples(path)`` the ``--save-samples`` file. A metric asked for by name that the
    data lacks the context for is an OptionError. ``progress(done, total)`` hears after each batch how many of
    the split's windows are scored.

    Examples:
        >>> api.evaluate("kalman", "synthetic", horizon="3s").report["metrics"]["ade"]  # feet
    """
    data = _dataset(dataset)
    model = _predictor(predictor, data)
    scored = create_metrics(metrics)
    require_plan_form(model.name, model.plan_form, data.name, data.plan_forms)
    windows = data.windows(split, horizon)
    source = f"data set {data.name!r}"
    context = MetricContext.from_batch(windows.batch, data.frame_rate, data.length_unit, source)
    if metrics is None:
        scored, skipped = split_by_context(scored, context)
        for problem in skipped:
            if warn is not None:
                warn(f"skipped: {problem}")
    total = len(windows.batch)
    result = score_windows(
        model,
        windows.batch,
        scored,
        num_samples,
        seed,
        batch_size,
        keep_samples=keep_samples,
        progress=None if progress is None else lambda done: progress(done, total),
        frame_rate=data.frame_rate,
        length_unit=data.length_unit,
        source=source,
    )
    report = {
        "predictor": model.describe(),
        "checkpoint": checkpoint,
        "dataset": data.name,
        "split": split,
        "horizon": horizon,
        "num_samples": num_samples,
        "seed": seed,
        "n_windows": result.n_windows,
        "protocol": windows.protocol,
        "windows_report": windows.report.to_dict(),
        "metrics": result.metrics,
        "units": {name: metric_unit(metric, data.length_unit) for name, metric in scored.items()},
    }
    return Evaluation(report, windows, context, result.samples)


def calibrate_spread(
    predictor: str,
    checkpoint: str | Path,
    dataset: Dataset | str = "followme",
    horizon: str = "3s",
    grid: Sequence[float] = SPREAD_GRID,
    num_samples: int = 20,
    seed: int = 0,
    batch_size: int = 512,
    write: bool = True,
    route_snap_grid: Sequence[float] = ROUTE_SNAP_GRID,
    lateral_scale_grid: Sequence[float] = LATERAL_SCALE_GRID,
) -> dict[str, Any]:
    """``followme calibrate``: the sample spread (followme_core.sample_spread) of the trained
    ``predictor`` in ``checkpoint`` with the lowest best-of-``num_samples`` ADE on the validation
    split at ``horizon``, tried over ``grid``, and for a model that reads the lead's plan
    (``stgcnn-plan``) the route snap and lateral scale (pairs of ``route_snap_grid`` and
    ``lateral_scale_grid``, ``sample_spread.choose_across``) at that spread; with ``write``, stored in
    the checkpoint (the weights unchanged) and the choice in its ``calibration.json``. Returns that
    record (the pair under ``across_path``).

    >>> api.calibrate_spread("stgcnn-plan", "runs/plan-3s", horizon="3s")["spread"]
    """
    data = _dataset(dataset)
    model = create_predictor(predictor, checkpoint, data.frame_rate, data.length_unit)
    val = data.windows("val", horizon).batch
    choice = calibrate(model, val, num_samples, seed, grid, batch_size, route_snap_grid, lateral_scale_grid)
    record = {
        **choice.to_json(),
        "split": "val",
        "n_windows": len(val),
        "num_samples": num_samples,
        "seed": seed,
        "horizon": horizon,
        "dataset": data.name,
    }
    if write:
        assert isinstance(model, TrainablePredictor)  # create_predictor loads only those from a checkpoint
        model.save(Path(checkpoint))
        write_json(Path(checkpoint) / CALIBRATION_FILE, record)
    return record


def score(
    file: str | Path, metrics: list[str] | None = None, length_unit: str | None = None, warn: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """``followme score``: ``metrics`` (default every registered metric the file has the context for) of the
    ``gt``/``samples`` arrays saved in ``file`` (.npz), in ``length_unit`` (default the file's, else ft)."""
    return score_file(file, create_metrics(metrics), length_unit, every_metric=metrics is None, warn=warn)


def analyze_errors(
    predictors: Mapping[str, Predictor],
    dataset: Dataset | str = "followme",
    split: str = "test",
    horizon: str = "3s",
    num_samples: int = 20,
    seed: int = 0,
    progress: Callable[[str, int], None] | None = None,
) -> dict[str, Any]:
    """``followme analyze errors``: per predictor (label -> predictor), best-of-K ADE/FDE per group of windows
    (the labels the data set attaches as ``Batch.metadata``, FollowMe's manoeuvre, traffic and lead speed) and
    the best sample's longitudinal and lateral error, in the data's unit, under ``errors``: label -> grouping ->
    group -> numbers; ``progress(label, windows)`` hears as each predictor starts. ``write_error_analysis`` draws them."""
    from followme_core.scoring.analysis import error_breakdown

    data = _dataset(dataset)
    batch = data.windows(split, horizon).batch
    numbers = {}
    for label, predictor in predictors.items():
        if progress is not None:
            progress(label, len(batch))
        breakdown = error_breakdown(predictions(predictor, batch, num_samples, seed), batch)
        numbers[label] = {grouping: {value: asdict(e) for value, e in values.items()} for grouping, values in breakdown.items()}
    return {"dataset": data.name, "split": split, "horizon": horizon, "num_samples": num_samples, "seed": seed, "errors": numbers}


def write_error_analysis(report: Mapping[str, Any], out: str | Path) -> None:
    """``analyze_errors``' bar chart to ``out`` (.png, .pdf, .svg) and its numbers beside it (.json)."""
    from followme_core.scoring.plotting import plot_error_breakdown

    write_json(Path(out).with_suffix(".json"), report["errors"])
    plot_error_breakdown(report["errors"], Path(out))


def analyze_fusion(
    checkpoint: str | Path, split: str = "test", num_samples: int = 20, seed: int = 0, **dataset_options: Any
) -> dict[str, Any]:
    """``followme analyze fusion``: the paper's behaviour analysis of a trained model with a fusion
    block, on the data set it was trained on; ``write_fusion_analysis`` draws it."""
    run = read_run(checkpoint)
    predictor = create_predictor(run["predictor"], checkpoint)
    if not isinstance(predictor, AnalysablePredictor):
        raise OptionError(f"predictor {run['predictor']!r} has no fusion block to analyse")
    dataset = open_dataset(run["dataset"], **dataset_options)
    return {"checkpoint": str(checkpoint), **fusion_analysis(predictor, dataset, split, run["config"]["horizon"], num_samples, seed)}


def write_fusion_analysis(summary: Mapping[str, Any], out: str | Path) -> None:
    """``analyze_fusion``'s figure to ``out`` and its numbers beside it (.json)."""
    from followme_core.scoring.plotting import plot_fusion

    write_json(Path(out).with_suffix(".json"), summary)
    plot_fusion(summary, Path(out))


def plot_predictions(
    predictors: Mapping[str, Predictor],
    out: str | Path,
    dataset: Dataset | str = "followme",
    split: str = "test",
    horizon: str = "3s",
    window_ids: Sequence[str] = (),
    random: int | None = None,
    worst: int | None = None,
    num_samples: int = 20,
    seed: int = 0,
) -> list[str]:
    """``followme plot``: observed vehicles, the truth and K samples per predictor on the chosen
    windows (named ``FILE:FRAME``, ``random`` ones, or the ``worst`` by the first predictor's ADE), drawn to ``out``.
    Returns the windows' names."""
    from followme_core.scoring.plotting import plot_windows

    batch = _dataset(dataset).windows(split, horizon).batch
    first = next(iter(predictors.values()))
    chosen = batch[
        select_windows(
            batch, window_ids, random, worst, seed, lambda: best_of_k_ade(predictions(first, batch, num_samples, seed), batch.future)
        )
    ]
    drawn = {label: predict_checked(p, chosen, num_samples, seed) for label, p in predictors.items()}
    plot_windows(chosen, drawn, Path(out), {label: best_of_k_ade(s, chosen.future) for label, s in drawn.items()})
    return [window_id(chosen, i) for i in range(len(chosen))]


def lead_plan_check(dataset: Dataset | str, horizon: str = "8s", splits: Sequence[str] = ("train", "val", "test")) -> dict[str, Any]:
    """``followme analyze lead-plan``: per split, whether the lead drives a plan (its speed residual against the ego's gap)."""
    from followme_core.scoring.lead_plan_check import lead_reaction_check

    data = _dataset(dataset)
    recordings = [r for split in data.splits for r in data.recordings(split)]
    checks = {}
    for split in splits:
        windows = data.windows(split, horizon)
        checks[split] = lead_reaction_check(
            windows.batch, recordings, data.plan_group, data.frame_rate, windows.protocol["obs_len"]
        ).to_dict()
    return {"dataset": data.name, "horizon": horizon, "checks": checks}


def load_model(path: str | Path, threads: int = 1) -> Predictor:
    """An exported ``.onnx`` model with its card, run by onnxruntime (no torch): ``followme predict``'s model."""
    from followme_core.runtime import OnnxPredictor

    return OnnxPredictor(path, threads)


def plot_scene(scene: Scene, samples: Mapping[str, np.ndarray], out: str | Path) -> None:
    """One observed ``scene`` and each label's samples ``[K, T_pred, 2]`` drawn to ``out`` (``followme predict --plot``)."""
    from followme_core.scoring.plotting import plot_windows

    pred_len = next(iter(samples.values())).shape[1]
    plot_windows(Batch.from_scenes([scene], pred_len=pred_len), {label: s[None] for label, s in samples.items()}, Path(out))


def register_plugin_commands(group: Any) -> None:
    """Let every plugin add its commands to the click ``group`` (its ``register_commands`` hook)."""
    get_plugin_manager().call_each("register_commands", cli=group)


def plugin_report() -> dict[str, Any]:
    """``followme plugins --json``: every registered thing per kind (predictors with their options), every plugin, the failures."""
    manager = get_plugin_manager()

    def describe(kind: str, entry: Any) -> dict[str, Any]:
        return {**entry.to_dict(), **({"options": predictor_option_names(entry.name)} if kind == "predictor" else {})}

    return {
        "kinds": {kind: [describe(kind, e) for e in manager.entries(kind)] for kind in KINDS},
        "plugins": [
            {"name": name, "distribution": dist, "version": version, "builtin": builtin, "hooks": manager.plugin_hooks(name)}
            for name, (dist, version, builtin) in manager.plugin_origins().items()
        ],
        "failed": [f.__dict__ for f in manager.failures],
        "warnings": list(manager.warnings),
    }


def scene_from_recording(path: str | Path, start_frame: int, pred_len: int, frame_rate: float = 10.0) -> Scene:
    """The window of recording ``path`` (``[T, N, 5]`` ``.npy``, row 1 the lead) whose first observed
    frame is ``start_frame``, with the lead's recorded plan and both true futures; cut as the data
    sets cut theirs (FollowMe's protocol: 10 observed frames, neighbours within 1000 ft)."""
    from followme_core.data.recordings import load_recording
    from followme_core.data.windows import WindowProtocol, windows_from_recordings
    from followme_core.lead_plan import plan_first_frame

    path = Path(path)
    recording = load_recording(path)
    protocol = WindowProtocol(pred_len=pred_len, stride=1, lead_plan_from=plan_first_frame(frame_rate), frame_rate=frame_rate)
    last_start = len(recording) - protocol.obs_len - pred_len - 1
    if not 0 <= start_frame <= last_start:
        raise OptionError(
            f"frame: {path.name} has windows of {protocol.obs_len} + {pred_len} frames starting at 0 .. {last_start}, not {start_frame}"
        )
    windows = windows_from_recordings([(path.name, recording)], protocol, lambda name, rec, starts: starts == start_frame)
    return windows.batch.scene(0)


def read_space_time_plan(path: str | Path, pred_len: int | None = None, frame_rate: float | None = None) -> LeadPlan:
    """A plan file's space-time plan (``followme whatif --plan``, ``followme predict --lead-plan``); the route form, which
    has no clock, is a one-line error."""
    from followme_core.lead_plan import load_plan_file

    plan = load_plan_file(path, pred_len, frame_rate)
    if not isinstance(plan, LeadPlan):
        raise DataError(f'{path}: the space-time form ("positions" per frame) is needed here; this file holds the route form')
    return plan


def whatif_candidates(
    base: Candidate, others: Sequence[Candidate] = (), edits: Mapping[str, Sequence[float]] | None = None
) -> list[Candidate]:
    """``followme whatif``'s candidates: ``base`` (the recorded plan), ``others``, and ``base`` edited by every
    combination of ``edits`` (edit name -> values; see ``followme_core.plan_edits``)."""
    from followme_core.whatif import edited_candidates

    return [base, *others, *(edited_candidates(base.plan, edits, include_base=False) if edits else [])]


def training_plan_variation(model_path: str | Path | None = None, run_dir: str | Path | None = None) -> dict[str, Any] | None:
    """The plan variation a model was trained on, ``{"ranges": {edit: [low, high]}, "source": ...}``, for flagging
    ``whatif`` edits outside it: the model card's ``plan_variation`` where the card (of ``model_path``) has one,
    else the ``plan_variation`` of the data set its card or run (``run_dir``'s run.json) names; None for an
    untrained predictor or a data set that does not say."""
    if model_path is not None:
        from followme_core.runtime import read_card

        record, origin = read_card(Path(model_path)), f"model card {card_path(Path(model_path))}"
    elif run_dir is not None:
        record, origin = read_run(run_dir), f"run {run_dir}"
    else:
        return None
    if record.get("plan_variation"):
        return {"ranges": {k: list(v) for k, v in record["plan_variation"].items()}, "source": origin}
    name = record.get("dataset")
    manager = get_plugin_manager()
    entry = manager.get("dataset", name) if isinstance(name, str) and name in manager.names("dataset") else None
    variation = getattr(entry.factory, "plan_variation", None) if entry is not None else None
    if variation is None:
        return None
    return {"ranges": {k: list(v) for k, v in variation.items()}, "source": f"data set {name!r} ({origin} names it)"}


def recorded_plan(
    recording: str | Path, start_frame: int, pred_len: int, edits: Mapping[str, float] | None = None, frame_rate: float = 10.0
) -> LeadPlan:
    """``followme plan``: the lead's recorded plan of the window of ``recording`` whose first observed frame
    is ``start_frame`` (as ``scene_from_recording`` cuts it), edited by ``edits`` (edit name -> one value,
    see ``followme_core.plan_edits``), for a plan file ``followme whatif --plan`` and ``predict --lead-plan`` read."""
    from followme_core.whatif import edited_candidates

    plan = scene_from_recording(recording, start_frame, pred_len, frame_rate).lead_plan
    if not edits:
        return plan
    (edited,) = edited_candidates(plan, {name: [value] for name, value in edits.items()}, include_base=False)
    return edited.plan


def write_plan(plan: LeadPlan, out: str | Path) -> None:
    """Write ``plan`` (one window) as a plan file (space-time JSON form, docs/lead-plan.md)."""
    from followme_core.lead_plan import plan_to_dict

    atomic_write_bytes(Path(out), json.dumps(plan_to_dict(plan)).encode())


def plot_whatif(scene: Scene, plans: Sequence[LeadPlan], results: Sequence[WhatIfResult], out: str | Path, title: str = "") -> None:
    """Each candidate's lead path and predicted ego samples on the map of ``scene`` (``followme whatif --plot``)."""
    from followme_core.scoring.plotting import plot_whatif as draw

    draw(scene, plans, results, Path(out), title)


def default_simulator(threads: int = 1) -> Predictor:
    """The shipped simulator model (``models_onnx/simulator.onnx`` with its card), run by onnxruntime: the checkout's
    (an editable install), else the working directory's ``models_onnx/`` (a clone with a wheel installed)."""
    from followme_core.simulation import rollout

    candidates = [rollout.DEFAULT_SIMULATOR, Path.cwd() / "models_onnx" / rollout.DEFAULT_SIMULATOR.name]
    found = next((path for path in candidates if path.is_file()), None)
    if found is None:
        raise CheckpointError(
            f"{rollout.DEFAULT_SIMULATOR}: the default simulator model is not installed (nor in ./models_onnx/); "
            "run from a clone of the project, or pass --model FILE.onnx or --predictor NAME[@RUN]"
        )
    return load_model(found, threads)


def simulate(
    recording: str | Path,
    model: Predictor | str | Path | None = None,
    *,
    start_frame: int = 0,
    edits: Mapping[str, Sequence[float]] | None = None,
    drivers: int = 32,
    replan_s: float = 1.0,
    seed: int = 0,
    threads: int = 1,
    lane_width_ft: float = 12.0,
    frame_rate: float = 10.0,
) -> Any:
    """Closed-loop rollouts of ``drivers`` simulated drivers over the route of ``recording`` (``[T, N, 5]`` .npy,
    row 1 the lead) with their route-level measures (``followme simulate``): a ``simulation.measures.Simulation``.

    Candidates: the recorded plan, then the whole-route plan edited by every combination of ``edits``
    (edit name -> values, as ``whatif``'s). ``model``: a plan-reading predictor, an exported ``.onnx``,
    or None for the shipped simulator (``default_simulator``). See ``simulation.rollout.simulate``.
    """
    from followme_core.data.recordings import load_recording
    from followme_core.simulation.measures import Simulation, recorded_driver_measures, rollout_measures
    from followme_core.simulation.rollout import simulate as roll_out
    from followme_core.whatif import edit_grid

    path = Path(recording)
    array = load_recording(path)
    predictor = default_simulator(threads) if model is None else model
    candidates = [{}, *(edit_grid(edits) if edits else [])]
    rollouts = roll_out(
        predictor,
        array,
        path.stem,
        drivers=drivers,
        start_frame=start_frame,
        replan_s=replan_s,
        seed=seed,
        edits=candidates,
        frame_rate=frame_rate,
        threads=threads,
    )
    return Simulation(
        rollouts,
        rollout_measures(rollouts, array, lane_width_ft),
        recorded_driver_measures(rollouts, array, lane_width_ft),
        array[:, 1, :2],
        lane_width_ft,
        seed,
    )


def save_rollouts(rollouts: Any, path: str | Path) -> None:
    """``followme simulate --save``: the rollouts as ``.npz`` (``ego``, ``frames``, ``lead``, ``labels``; no pickle)."""
    from followme_core.simulation.rollout import save_rollouts as write

    write(rollouts, path)


def check_plotting() -> None:
    """A one-line MissingDependencyError unless the plot extra (matplotlib) is installed."""
    from followme_core.simulation.plotting import check_plotting as check

    check()


def plot_rollouts(simulation: Any, out: str | Path) -> None:
    """``followme simulate --plot``: the route with every driver's path and the lead's, one panel per candidate."""
    from followme_core.simulation.plotting import plot_rollouts as draw

    draw(simulation.rollouts, simulation.route, Path(out))


#: The shipped models folder (beside the packages in a checkout).
SHIPPED_MODELS = Path(__file__).resolve().parents[1] / "models_onnx"
#: ``followme realism --baseline NAME``: simulators a model must beat (docs/realism.md).
REALISM_BASELINES = {
    "constant-velocity": "the ego's last velocity held between re-plans: ignores the lead (the null baseline)",
    "route-follow": "drives on along the lead's route at the ego's own speed",
    "idm": "the intelligent driver model behind the lead's plan, its shipped parameters (a fitted run: --predictor idm@RUN)",
    "open-loop-plan": "the shipped open-loop models_onnx/stgcnn-plan-3s.onnx rolled out as is",
    "replay": "the other real drivers of the route and condition, re-placed on this recording's lead (no engine)",
}


def _realism_simulator(simulator: Predictor | str | Path | None, baseline: str | None, threads: int) -> Predictor | None:
    """The predictor that drives the rollouts; None for the replay baseline."""
    if (simulator is None) == (baseline is None):
        raise OptionError("realism: give one simulator (--model FILE.onnx, --predictor NAME[@RUN]) or one --baseline")
    if baseline is None:
        return simulator if isinstance(simulator, Predictor) else load_model(simulator, threads)
    if baseline not in REALISM_BASELINES:
        raise OptionError(f"baseline: {baseline!r} is not one of {', '.join(REALISM_BASELINES)}")
    if baseline == "replay":
        return None
    if baseline == "open-loop-plan":
        return load_model(SHIPPED_MODELS / "stgcnn-plan-3s.onnx", threads)
    return create_predictor(baseline, frame_rate=_followme_frame_rate())


def _followme_frame_rate() -> float:
    """The FollowMe recordings' frame rate (Hz), the data set's own: realism reads those recordings only."""
    from followme_plugins.datasets.followme import FollowMeDataset

    return float(FollowMeDataset.frame_rate)


def _realism_rollouts(
    model: Predictor, recording: np.ndarray, name: str, baseline: str | None, drivers: int, replan_s: float, seed: int, threads: int
) -> Any:
    """``recording`` driven by ``model`` as realism scores it: ``drivers`` drivers from its start (``simulation.rollout.simulate``);
    the constant-velocity baseline, which reads no plan, drives too."""
    from followme_core.simulation.rollout import simulate as roll_out

    return roll_out(
        model, recording, name, drivers=drivers, replan_s=replan_s, seed=seed, threads=threads, require_plan=baseline != "constant-velocity"
    )


def _followme_recordings(
    data_dir: str | Path | None, wanted: Callable[[dict[str, Any]], bool] | None = None
) -> tuple[dict[str, np.ndarray], dict[str, str], dict[str, dict[str, Any]]]:
    """The FollowMe recordings of every split whose conditions are ``wanted`` (all where None): file stem ->
    ``[T, N, 5]``, its split, and its conditions (``recording_conditions``)."""
    from followme_core.data.recordings import load_recording
    from followme_plugins.datasets.followme import recording_conditions

    dataset = open_dataset("followme", data_dir=None if data_dir is None else str(data_dir))
    recordings, splits, conditions = {}, {}, {}
    for split in dataset.splits:
        for path in dataset.files(split):
            found = recording_conditions(path.name)
            if wanted is None or wanted(found):
                recordings[path.stem], splits[path.stem], conditions[path.stem] = load_recording(path), split, found
    return recordings, splits, conditions


def _recording_key(name: str | Path) -> str:
    """A recording's name without folder and suffixes: ``PID06_NSF_CPS_YES30_LR_20210506162356``."""
    return Path(name).name.removesuffix(".npy").removesuffix(".daq.csv")


def _condition_label(conditions: Mapping[str, Any]) -> str:
    return f"{conditions['route']} {conditions['traffic']} {conditions['speed_mph']} mph"


def realism(
    simulator: Predictor | str | Path | None = None,
    *,
    baseline: str | None = None,
    split: str = "test",
    drivers: int = 16,
    seed: int = 0,
    subsets: int = 8,
    resamples: int = 2000,
    replan_s: float = 1.0,
    threads: int = 1,
    data_dir: str | Path | None = None,
    recordings: Sequence[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Realism of a simulator against the real FollowMe drivers (``followme realism``, docs/realism.md).

    Every recording of ``split`` (or those named in ``recordings``, file stems) is rolled out with
    ``drivers`` simulated drivers from its start (``simulation.rollout.simulate``; ``baseline="replay"``:
    the other real drivers re-placed, no engine), and its real driver is scored under them, under the
    R = n - 1 other real drivers of its route and condition (all splits: the ceiling) and under R
    copies of one of them (the floor), per feature and as the meta score
    (``simulation.realism.score_recording``). Returns per recording and over the split (means with
    bootstrap intervals over recordings, ``resamples`` with ``seed``), JSON-ready.
    """
    from followme_core.simulation import realism as definition

    model = _realism_simulator(simulator, baseline, threads)
    arrays, splits, conditions = _followme_recordings(data_dir)
    labels = {name: _condition_label(c) for name, c in conditions.items()}
    if split not in set(splits.values()):
        raise OptionError(f"split: {split!r} is not one of {', '.join(sorted(set(splits.values())))}")
    names = sorted(name for name in arrays if splits[name] == split)
    if recordings:
        wanted = {_recording_key(r) for r in recordings}
        unknown = sorted(wanted - {_recording_key(n) for n in names})
        if unknown:
            raise OptionError(f"recordings: {unknown[0]} is not a recording of the {split} split")
        names = [n for n in names if _recording_key(n) in wanted]
    needed = {labels[name] for name in names}  # only the routes and conditions scored are placed
    real = definition.real_drivers({n: a for n, a in arrays.items() if labels[n] in needed}, labels, _followme_frame_rate())
    results = []
    for done, name in enumerate(names):
        others = [real.traces[other] for other in real.others(name)]
        if model is None:
            simulated, first = definition.replay_rollouts(name, real)
        else:
            rollouts = _realism_rollouts(model, arrays[name], name, baseline, drivers, replan_s, seed, threads)
            simulated, first = definition.placed_rollouts(rollouts, real)
        results.append(definition.score_recording(real.traces[name], others, simulated, labels[name], first, subsets, seed))
        if progress is not None:
            progress(done + 1, len(names))
    summary = definition.summarise(results, resamples, seed)
    described = {"baseline": baseline} if baseline else {"model": model.describe() if hasattr(model, "describe") else str(simulator)}
    return {
        "simulator": described,
        "split": split,
        **definition.summary_dict(summary),
        "settings": {**definition.definition_dict(), "drivers": drivers, "replan_s": replan_s, "seed": seed, "subsets": subsets},
    }


def real_driver_facts(data_dir: str | Path | None = None, resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """What the real FollowMe drivers do that a simulator must reproduce (``followme realism --facts``,
    docs/realism.md), over every recording of every split: the placement of each route and condition
    (reference, offsets, the lead's timing spread), the paired effect of the lead's speed (40 minus
    30 mph) on the per-recording median time gap and distance gap of the participants who drove both
    (``simulation.realism.paired_speed_effect``, bootstrap over participants), and the spread of the
    per-recording median time gaps within each route and condition. The held-out studies compare a
    simulator's effect (the same function over its rollouts' medians) with these."""
    from followme_core.simulation import realism as definition
    from followme_core.simulation.placement import place_route

    arrays, splits, conditions = _followme_recordings(data_dir)
    labels = {name: _condition_label(c) for name, c in conditions.items()}
    placement = {}
    for condition in sorted(set(labels.values())):
        group = {name: arrays[name][:, 1, :2] for name in arrays if labels[name] == condition}
        placed = place_route(group, _followme_frame_rate())
        placement[condition] = {
            "recordings": len(group),
            "reference": placed.reference,
            "offsets_ft": placed.offsets_ft,
            "timing_spread_s": placed.timing_spread_s,
        }
    medians = {name: definition.following_medians(a[None, :, 0, :2], a[:, 1, :2], _followme_frame_rate()) for name, a in arrays.items()}
    return {
        "recordings": len(arrays),
        "placement": placement,
        "speed_effect": definition.paired_speed_effect(medians, conditions, resamples, seed),
        "time_gap_spread": definition.condition_spread(medians, labels, "time_gap_s"),
        "distance_gap_spread": definition.condition_spread(medians, labels, "distance_gap_ft"),
        "per_recording": {name: {**medians[name], "split": splits[name], "condition": labels[name]} for name in sorted(arrays)},
    }


def rollouts_realism(
    rollouts: Any, recording: np.ndarray, data_dir: str | Path | None = None, subsets: int = 8, seed: int = 0
) -> dict[str, Any]:
    """``followme simulate --json``'s ``realism`` entry: the unedited candidate's meta realism (``value``)
    beside the human ceiling (``human``: the recording's real driver under the other real drivers of its
    route and condition) and the floor, with R and the normalised score (docs/realism.md). ``rollouts``:
    ``simulation.rollout.Rollouts`` of ``recording`` (``[T, N, 5]``, or its ``.npy`` file). Where the recording is not a FollowMe one
    (its name does not say its condition), the other drivers are not found or there are fewer rollouts than
    R, the scores are None and ``note`` says why."""
    from followme_core.errors import DataNotFoundError
    from followme_core.simulation import realism as definition
    from followme_plugins.datasets.followme import recording_conditions

    from followme_core.data.recordings import load_recording

    if not isinstance(recording, np.ndarray):
        recording = load_recording(Path(recording))
    empty = {"value": None, "human": None, "floor": None, "normalised": None, "references": 0}
    if "recorded" not in rollouts.labels:
        return {**empty, "note": "no unedited candidate to score"}
    try:
        label = _condition_label(recording_conditions(rollouts.recording))
        arrays, _, conditions = _followme_recordings(data_dir, lambda found: _condition_label(found) == label)
    except (DataError, DataNotFoundError) as exc:
        return {**empty, "note": str(exc)}
    key = _recording_key(rollouts.recording)
    group = {name: array for name, array in arrays.items() if _condition_label(conditions[name]) == label and _recording_key(name) != key}
    group[rollouts.recording] = np.asarray(recording)
    if len(group) < 2:
        return {**empty, "note": f"no other real driver of {label} in the data set"}
    if rollouts.drivers < len(group) - 1:
        return {
            **empty,
            "note": f"{rollouts.drivers} simulated drivers, fewer than the R = {len(group) - 1} real drivers they are compared with",
        }
    real = definition.real_drivers(group, dict.fromkeys(group, label), rollouts.frame_rate)
    simulated, first = definition.placed_rollouts(rollouts, real, rollouts.labels.index("recorded"))
    others = [real.traces[name] for name in real.others(rollouts.recording)]
    scored = definition.score_recording(real.traces[rollouts.recording], others, simulated, label, first, subsets, seed)
    meta = (scored.simulator["meta"], scored.ceiling["meta"], scored.floor["meta"])
    return {
        "value": meta[0],
        "human": meta[1],
        "floor": meta[2],
        "normalised": definition.normalised(*meta),
        "references": scored.references,
        "condition": label,
        "per_feature": {"simulator": scored.simulator, "human": scored.ceiling, "floor": scored.floor},
    }


def speed_effect(
    simulator: Predictor | str | Path | None = None,
    *,
    baseline: str | None = None,
    drivers: int = 16,
    seed: int = 0,
    resamples: int = 2000,
    replan_s: float = 1.0,
    threads: int = 1,
    data_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """The simulator's effect of the lead's speed beside the real drivers' (``followme realism --effect``):
    every recording of the participants who drove at both 30 and 40 mph (all splits) rolled out with
    ``drivers`` drivers; per recording the median over drivers of each driver's median time gap and
    distance gap, over the frames after the warm start and ``SETTLE_S`` (the real driver's over the same
    frames); then ``paired_speed_effect`` of both and their ratio (1: the simulator reproduces the real
    effect). The held-out studies run this with simulators trained on one speed only."""
    from followme_core.simulation import realism as definition

    model = _realism_simulator(simulator, baseline, threads)
    if model is None:
        raise OptionError("speed effect: the replay baseline has no drivers of its own (it replays the real ones)")
    speeds: dict[int, set[int]] = {}
    arrays, _, conditions = _followme_recordings(data_dir)
    for c in conditions.values():
        speeds.setdefault(int(c["participant"]), set()).add(int(c["speed_mph"]))
    names = sorted(name for name, c in conditions.items() if {30, 40} <= speeds[int(c["participant"])])
    simulated, real = {}, {}
    for done, name in enumerate(names):
        rollouts = _realism_rollouts(model, arrays[name], name, baseline, drivers, replan_s, seed, threads)
        first = rollouts.warm_frames + definition.settle_frames(rollouts.frame_rate)
        simulated[name] = definition.following_medians(rollouts.ego[0][:, first:], rollouts.lead[0][first:], rollouts.frame_rate)
        frames = rollouts.frames[first:]
        real[name] = definition.following_medians(arrays[name][None, frames, 0, :2], arrays[name][frames, 1, :2], rollouts.frame_rate)
        if progress is not None:
            progress(done + 1, len(names))
    chosen = {name: conditions[name] for name in names}
    sim_effect = definition.paired_speed_effect(simulated, chosen, resamples, seed)
    real_effect = definition.paired_speed_effect(real, chosen, resamples, seed)
    ratio = {m: sim_effect["measures"][m]["effect"] / real_effect["measures"][m]["effect"] for m in real_effect["measures"]}
    described = {"baseline": baseline} if baseline else {"model": model.describe()}
    return {
        "simulator": described,
        "recordings": len(names),
        "simulated": sim_effect,
        "real": real_effect,
        "ratio": ratio,
        "settings": {"drivers": drivers, "replan_s": replan_s, "seed": seed, "settle_s": definition.SETTLE_S},
    }
