"""Torch-free inference: an exported ``.onnx`` model and its JSON card, run with onnxruntime.

The contract between ``followme export`` and this runtime (written in every card):

- inputs (a model may leave out ``classes`` and ``mask`` if it does not use them)
  ``obs`` ``[batch, T_obs, vehicles, 2]``, positions in feet relative to each window's last
  observed ego position (the subtraction is done here, in float64, so absolute map coordinates
  of thousands of feet lose no precision in float32); ``classes`` ``[batch, vehicles]`` int64
  (0 ego, 1 lead, 2 other); ``mask`` ``[batch, vehicles]`` (1 real, 0 padding); ``noise``
  ``[batch, samples, *noise_dims]`` standard normal draws;
- for models that read the lead's plan (the card's ``plan`` says so): ``plan`` ``[batch, P, 2]``,
  the lead's planned positions (one row per frame, ``plan.first_frame`` through ``pred_len``)
  relative to the same origin, and ``plan_valid`` ``[batch, P]`` (1 valid, 0 padding);
- output ``future`` ``[batch, samples, T_pred, 2]`` feet relative to the same origin, or, where
  the card's ``outputs.future.kind`` is "displacements", per-frame displacements that the runtime
  sums in float64 (accumulated positions of hundreds of feet would lose digits in float32);
- for plan models, optionally, a second graph beside the model (the card's ``candidates``: its
  ``file``, ``NAME.candidates.onnx``, and its ``inputs`` and ``outputs``) that predicts each window
  on C candidate plans at once (``followme whatif``): the same inputs, but ``plan``
  ``[batch, candidates, P, 2]`` and ``plan_valid`` ``[batch, candidates, P]``, and ``future``
  ``[batch, candidates, samples, T_pred, 2]``, where ``future[:, c]`` equals the model's output with
  ``plan[:, c]`` (same obs and noise); the scene's part of the network runs once per window, not
  once per candidate. ``OnnxPredictor.predict_plans`` uses it, and runs a model without one on the
  scene repeated once per plan.

Floating inputs and the output are float32, or float64 where the card says so (for models whose
outputs reach hundreds of feet, where float32's resolution is a few 1e-5 ft).

Noise is drawn per window with ``followme_core.seeding`` (keyed by seed, source and start frame),
so a seed gives the same samples here as in the torch predictor the model was exported from.
Imports numpy and onnxruntime only.

Single-window calls (the embedded, latency-bound case) run on sessions specialised to their
vehicle and sample counts (onnxruntime's free-dimension overrides), made on first use and kept:
with every size fixed, onnxruntime folds the graph's shape arithmetic away (a 3 s FollowMe-STGCNN
run of 20 samples and 2 vehicles: 0.145 instead of 0.199 ms). Batches run on the one dynamic session.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from followme_core.errors import CheckpointError, DataError, OptionError, ShapeError
from followme_core.interfaces import Predictor, check_lead_row
from followme_core.scene import Batch, Scene
from followme_core.seeding import standard_normal
from followme_core.validation import as_float_array

if TYPE_CHECKING:
    from followme_core.lead_plan import LeadPlan

#: Most shape-specialised sessions an OnnxPredictor keeps (vehicle count x sample count).
MAX_SPECIALISED_SESSIONS = 32

CARD_FORMAT = "followme-onnx/1"
INPUTS = ("obs", "classes", "mask", "plan", "plan_valid", "noise")
REQUIRED_INPUTS = ("obs", "noise")
OUTPUT_KINDS = ("positions", "displacements")
OUTPUT = "future"
_ORT_TYPES = {"tensor(float)": "float32", "tensor(int64)": "int64", "tensor(double)": "float64", "tensor(bool)": "bool"}


def card_path(model_path: Path) -> Path:
    """The model card that ships beside ``model_path``: ``NAME.onnx`` -> ``NAME.json``."""
    return Path(model_path).with_suffix(".json")


def candidates_path(model_path: Path) -> Path:
    """The candidate-plans graph that ships beside a plan model ``model_path``: ``NAME.onnx`` -> ``NAME.candidates.onnx``."""
    return Path(model_path).with_suffix(".candidates.onnx")


def read_card(model_path: Path) -> dict[str, Any]:
    path = card_path(model_path)
    try:
        card = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: model card missing; every .onnx ships with its card beside it (NAME.json)") from None
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{path}: model card is not valid JSON ({exc})") from None
    return checked_card(card, path)


def checked_card(card: dict[str, Any], path: Path) -> dict[str, Any]:
    """``card`` (of the card file ``path``) if it has every key the runtime reads and a consistent horizon."""
    if card.get("format") != CARD_FORMAT:
        raise CheckpointError(f"{path}: card format {card.get('format')!r}, this runtime reads {CARD_FORMAT!r}")
    for key in ("predictor", "horizon", "obs_len", "pred_len", "frame_rate", "inputs", "outputs", "noise"):
        if key not in card:
            raise CheckpointError(f"{path}: model card has no {key!r}")
    _check_horizon(card, path)
    return card


def horizon_seconds(horizon: str) -> float | None:
    """``"3s"`` -> 3.0, ``"4.8s"`` -> 4.8; None for a name that is not a duration in seconds."""
    match = re.fullmatch(r"(\d+(?:\.\d+)?)s", str(horizon))
    return float(match.group(1)) if match else None


def _check_horizon(card: dict[str, Any], path: Path) -> None:
    """The card's horizon must be its pred_len frames at its frame rate (an edited card is refused)."""
    seconds = horizon_seconds(card["horizon"])
    if seconds is None:
        raise CheckpointError(f"{path}: the card's horizon {card['horizon']!r} is not a duration such as '3s'")
    frames = seconds * float(card["frame_rate"])
    if abs(frames - int(card["pred_len"])) > 1e-6:
        raise CheckpointError(
            f"{path}: the card's horizon {card['horizon']} at {card['frame_rate']:g} Hz is {frames:g} frames, "
            f"but the model predicts pred_len {card['pred_len']} frames"
        )


def _check_card_against_graph(card: dict[str, Any], session: Any, path: Path) -> None:
    """Names, dtypes and fixed sizes of the graph's inputs and outputs must be the card's."""
    _check_graph_io(card, session, path)
    if card["inputs"]["obs"]["shape"][1] != card["obs_len"] or card["outputs"][OUTPUT]["shape"][2] != card["pred_len"]:
        raise CheckpointError(f"{path}: the card's obs_len/pred_len disagree with its input/output shapes")
    if ("plan" in card["inputs"]) != ("plan_valid" in card["inputs"]) or (
        "plan" in card["inputs"] and "first_frame" not in card.get("plan", {})
    ):
        raise CheckpointError(
            f"{path}: a model reading the lead's plan needs the inputs plan and plan_valid and the card's plan.first_frame"
        )
    if "candidates" in card and "plan" not in card["inputs"]:
        raise CheckpointError(f"{path}: the card names a candidate-plans graph, but the model reads no plan")


def _check_graph_io(card: dict[str, Any], session: Any, path: Path) -> None:
    """The graph's input and output names, dtypes and fixed sizes must be those of ``card``'s ``inputs`` and
    ``outputs`` (the model card's, or its ``candidates`` section's), and the output kind a known one."""
    graph = {"inputs": session.get_inputs(), "outputs": session.get_outputs()}
    for side, expected_names in (("inputs", INPUTS), ("outputs", (OUTPUT,))):
        declared = card[side]
        actual = {arg.name: arg for arg in graph[side]}
        required = REQUIRED_INPUTS if side == "inputs" else expected_names
        if set(declared) != set(actual) or not set(required) <= set(actual) <= set(expected_names):
            raise CheckpointError(
                f"{path}: graph {side} {sorted(actual)} disagree with the card's {sorted(declared)} (allowed {list(expected_names)})"
            )
        for name, spec in declared.items():
            arg = actual[name]
            dtype = _ORT_TYPES.get(arg.type, arg.type)
            if dtype != spec["dtype"]:
                raise CheckpointError(f"{path}: {name} is {dtype} in the graph, {spec['dtype']} in the card")
            if len(arg.shape) != len(spec["shape"]):
                raise CheckpointError(f"{path}: {name} has {len(arg.shape)} dimensions in the graph, {len(spec['shape'])} in the card")
            for graph_dim, card_dim in zip(arg.shape, spec["shape"]):
                if isinstance(card_dim, int) and isinstance(graph_dim, int) and graph_dim != card_dim:
                    raise CheckpointError(f"{path}: {name} has shape {arg.shape} in the graph, {spec['shape']} in the card")
    if card["outputs"][OUTPUT].get("kind", "positions") not in OUTPUT_KINDS:
        raise CheckpointError(f"{path}: output kind {card['outputs'][OUTPUT]['kind']!r} is not one of {', '.join(OUTPUT_KINDS)}")


class OnnxPredictor(Predictor):
    """A predictor exported by ``followme export``, run by onnxruntime on the CPU.

    Args:
        model: path of the ``.onnx`` file; its card ``NAME.json`` must be beside it.
        threads: intra-op threads for onnxruntime (1 suits many small calls on a 2-core CPU).
        specialise: run single-window calls on sessions specialised to their shapes (see the
            module docstring); False runs everything on the dynamic session.
        card: the model's card, when it is not (yet) written beside the model (``followme export``
            scores the graph before it writes the card once); checked as a card read from disk.
        candidates: run ``predict_plans`` on the card's candidate-plans graph where it names one
            (loaded on first use); False runs it on the scene repeated once per plan, as for a model
            exported without one.
    """

    name = "onnx"

    def __init__(
        self,
        model: str | Path | None = None,
        threads: int = 1,
        specialise: bool = True,
        card: dict[str, Any] | None = None,
        candidates: bool = True,
    ) -> None:
        if model is None:
            raise OptionError("onnx: pass the model file (--model models_onnx/NAME.onnx)")
        self.path = Path(model)
        if not self.path.is_file():
            raise CheckpointError(f"{self.path}: no such model file")
        self.card = read_card(self.path) if card is None else checked_card(card, card_path(self.path))
        self.threads = threads
        self.session = self._new_session({})
        _check_card_against_graph(self.card, self.session, self.path)
        #: Each window's noise is standard normal of shape ``[samples, *noise_dims]``.
        self.noise_dims = tuple(int(d) for d in self.card["noise"]["dims"])
        self._input_dtypes = [(name, np.dtype(spec["dtype"])) for name, spec in self.card["inputs"].items()]
        #: The graph's symbolic dimensions: (input, axis, name) for each.
        self._free_dims = [
            (arg.name, axis, d) for arg in self.session.get_inputs() for axis, d in enumerate(arg.shape) if isinstance(d, str)
        ]
        self.specialise = specialise
        #: "space-time" when the model reads the lead's plan (``Batch.lead_plan``), else None.
        self.plan_form = "space-time" if "plan" in self.card["inputs"] else None
        #: Sessions by the sizes of ``_free_dims``.
        self._specialised: dict[tuple[int, ...], Any] = {}
        self.use_candidates_graph = candidates and "candidates" in self.card
        self._candidates_session: Any = None

    @classmethod
    def load(cls, path: str | Path, threads: int = 1) -> OnnxPredictor:
        return cls(path, threads)

    def _new_session(self, fixed_dims: dict[str, int], path: Path | None = None) -> Any:
        import onnxruntime

        path = self.path if path is None else path
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = self.threads
        options.inter_op_num_threads = 1
        for name, size in fixed_dims.items():
            options.add_free_dimension_override_by_name(name, size)
        try:
            return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors for damaged or missing files
            raise CheckpointError(f"{path}: not a loadable ONNX model ({type(exc).__name__}: {exc})") from None

    def _session_for(self, feeds: dict[str, np.ndarray]) -> Any:
        """The session for ``feeds``: specialised to their sizes for one window, else the dynamic one."""
        if not self.specialise or len(feeds["obs"]) != 1:
            return self.session
        sizes = tuple(feeds[arg].shape[axis] for arg, axis, _ in self._free_dims)
        session = self._specialised.get(sizes)
        if session is None:
            if len(self._specialised) >= MAX_SPECIALISED_SESSIONS:
                return self.session
            fixed = {name: size for (_, _, name), size in zip(self._free_dims, sizes)}
            session = self._specialised[sizes] = self._new_session(fixed)
        return session

    @property
    def specialised_session_count(self) -> int:
        """How many shape-specialised sessions this predictor has made so far."""
        return len(self._specialised)

    @property
    def horizon(self) -> str:
        return self.card["horizon"]

    @property
    def frame_rate(self) -> float | None:
        return self.card.get("frame_rate")

    @property
    def pred_len(self) -> int:
        return int(self.card["pred_len"])

    @property
    def obs_len(self) -> int:
        return int(self.card["obs_len"])

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "model": str(self.path),
            "predictor": self.card["predictor"],
            "horizon": self.horizon,
            "threads": self.threads,
        }

    def predict(self, batch: Batch, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        """``[B, K, T_pred, 2]`` absolute positions in feet for ``batch``."""
        return self.predict_with_noise(batch, standard_normal(seed, batch, (num_samples, *self.noise_dims)))

    def predict_with_noise(self, batch: Batch, noise: np.ndarray) -> np.ndarray:
        """``[B, K, T_pred, 2]`` absolute positions in feet for ``batch`` on the given standard normal draws
        ``noise [B, K, *noise_dims]`` (K samples per window): ``predict`` with noise the caller draws, as the
        closed-loop simulation does from each driver's own stream."""
        noise = np.asarray(noise)
        if noise.ndim != 2 + len(self.noise_dims) or noise.shape[0] != len(batch) or tuple(noise.shape[2:]) != self.noise_dims:
            dims = ", ".join(str(d) for d in self.noise_dims)
            raise ShapeError(f"noise: {self.path.name} reads noise [{len(batch)}, K{', ' if dims else ''}{dims}], got shape {noise.shape}")
        feeds = self._scene_feeds(batch, noise)
        if self.plan_form is not None:
            feeds["plan"], feeds["plan_valid"] = self._plan_feeds(getattr(batch, "lead_plan", None), batch.last_ego_position)
        feeds = self._typed(feeds)
        (future,) = self._session_for(feeds).run([OUTPUT], feeds)
        return absolute_positions(self.card, future, batch.last_ego_position)

    def predict_plans(self, scene: Scene, plans: LeadPlan, num_samples: int = 20, seed: int = 0) -> np.ndarray:
        """``[C, K, T_pred, 2]`` absolute positions in feet of ``scene``'s ego on each of the C windows of
        ``plans``: ``predict`` of ``Batch.for_plans(scene, plans)``, in one call of the candidate-plans
        graph where the card names one (the scene's part once), else of that batch on the model."""
        if self.plan_form is None:
            raise OptionError(f"{self.path.name}: takes no lead plan, so candidate plans cannot change its prediction")
        session = self._candidates()
        if session is None:
            return self.predict(Batch.for_plans(scene, plans), num_samples, seed)
        batch = Batch.from_scenes([replace(scene, future=None, lead_plan=None, lead_future=None)], plans.pred_len)
        feeds = self._scene_feeds(batch, standard_normal(seed, batch, (num_samples, *self.noise_dims)))
        plan, valid = self._plan_feeds(plans, batch.last_ego_position)
        (future,) = session.run([OUTPUT], self._typed({**feeds, "plan": plan[None], "plan_valid": valid[None]}))
        return absolute_positions(self.card["candidates"], future, batch.last_ego_position[:, None])[0]

    def _candidates(self) -> Any:
        """The candidate-plans graph's session, made and checked against the card on first use; None without one."""
        if self.use_candidates_graph and self._candidates_session is None:
            path = self.path.parent / self.card["candidates"]["file"]
            session = self._new_session({}, path)
            _check_graph_io(self.card["candidates"], session, path)
            self._candidates_session = session
        return self._candidates_session

    def _scene_feeds(self, batch: Batch, noise: np.ndarray) -> dict[str, np.ndarray]:
        """The graph's inputs but the plan for ``batch`` and ``noise`` (float64), after checking that the model can predict it."""
        if batch.pred_len != self.pred_len:
            raise OptionError(f"{self.path.name}: predicts {self.pred_len} frames ({self.horizon}); the windows ask for {batch.pred_len}")
        if batch.obs_len != self.obs_len:
            raise ShapeError(f"obs: {self.path.name} observes {self.obs_len} frames, got {batch.obs_len}")
        if self.card.get("needs_lead_row", False):
            check_lead_row(self.path.name, batch)
        return {
            "obs": (batch.obs - batch.last_ego_position[:, None, None]) * batch.mask[:, None, :, None],
            "classes": batch.classes,
            "mask": batch.mask,
            "noise": noise,
        }

    def _typed(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The inputs the graph reads, in its dtypes."""
        return {name: feeds[name].astype(dtype) for name, dtype in self._input_dtypes}

    def _plan_feeds(self, plan: LeadPlan | None, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``plan [B, P, 2]`` relative to the last observed ego positions ``origin [B or 1, 2]`` (float64) and ``plan_valid [B, P]``."""
        if plan is None:
            raise OptionError(
                f"{self.path.name}: needs the lead's plan (space-time), which these windows do not carry (--lead-plan plan.json)"
            )
        first = self.card["plan"]["first_frame"]
        if plan.first_frame != first:
            raise ShapeError(
                f"lead plan: {self.path.name} reads plans from frame {first} through {self.pred_len}, got one from frame {plan.first_frame}"
            )
        return plan.positions - origin[:, None], plan.valid

    def predict_scene(
        self, scene: Scene | np.ndarray, num_samples: int = 20, seed: int = 0, lead_plan: LeadPlan | None = None
    ) -> np.ndarray:
        """``[K, T_pred, 2]`` absolute positions in feet for one scene, given as a Scene or the
        data set's ``[T_obs, N, 5]`` array (x, y, one-hot ego/lead/other; row 0 the ego).
        ``lead_plan`` (one window, map frame) replaces the scene's own, for models that read the plan."""
        if not isinstance(scene, Scene):
            scene = Scene.from_array(as_float_array("scene", scene, (self.obs_len, None, 5)))
        if lead_plan is not None:
            scene = replace(scene, lead_plan=lead_plan)
        return self.predict(Batch.from_scenes([scene], pred_len=self.pred_len), num_samples, seed)[0]


def absolute_positions(card: dict[str, Any], future: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """The graph's ``future [B, K, T, 2]`` (or the candidates graph's ``[B, C, K, T, 2]``, with its section of the
    card) as float64 positions in the map frame: ``relative_positions`` plus the last observed ego positions
    ``origin [B, 2]`` (``[B, 1, 2]`` for the candidates graph), added in place."""
    positions = relative_positions(card, future)
    positions += origin[..., None, None, :]
    return positions


def relative_positions(card: dict[str, Any], future: np.ndarray) -> np.ndarray:
    """The graph's ``future [B, K, T, 2]`` (or the candidates graph's ``[B, C, K, T, 2]``, with its section of the
    card) as float64 positions relative to the last observed ego position, in a new array.

    Displacements are summed with each coordinate's frames contiguous (numpy sums along an axis whose
    elements lie two apart about three times slower), so the positions come back in that layout: a
    view ``[..., T, 2]`` of ``[..., 2, T]``."""
    if card["outputs"][OUTPUT].get("kind", "positions") != "displacements":
        return future.astype(np.float64)
    positions = np.ascontiguousarray(np.swapaxes(future, -1, -2), dtype=np.float64)
    np.cumsum(positions, axis=-1, out=positions)
    return np.swapaxes(positions, -1, -2)


def read_scene(path: str | Path) -> Scene:
    """A scene from ``.npy`` (the data set's ``[T_obs, N, 5]`` layout) or ``.json``
    (``{"positions": [T_obs][N][2] feet, "classes": [N]}`` or ``{"scene": [T_obs][N][5]}``); DataError says what is wrong."""
    from followme_core.data.numpy_files import read_npy

    path = Path(path)
    if path.suffix == ".npy":
        return Scene.from_array(read_npy(path, DataError))
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (ValueError, OSError) as exc:
        raise DataError(f"{path}: cannot read a scene as JSON ({exc})") from None
    if not isinstance(data, dict) or not ({"positions", "classes"} <= data.keys() or "scene" in data):
        raise DataError(f'{path}: expected {{"positions": [T][N][2], "classes": [N]}} or {{"scene": [T][N][5]}}')
    return (
        Scene.from_array(np.asarray(data["scene"], float)) if "scene" in data else scene_from_positions(data["positions"], data["classes"])
    )


def scene_from_positions(positions: Sequence[Sequence[Sequence[float]]] | np.ndarray, classes: Sequence[int]) -> Scene:
    """A Scene from observed positions ``[T_obs, N, 2]`` (feet) and class ids ``[N]``."""
    return Scene(as_float_array("positions", positions, (None, None, 2)), np.asarray(classes))
