"""Predict one scene with a shipped model, using nothing but numpy and onnxruntime.

    python examples/embed.py models_onnx/kalman-3s.onnx scene.npy
    python examples/embed.py models_onnx/stgcnn-plan-3s.onnx scene.npy plan.json   # a model that reads the lead's plan
scene.npy: the data set's [T_obs, N, 5] layout (x, y in feet; one-hot ego/lead/other; row 0 the ego).
plan.json: {"first_frame": -120, "positions": [[x, y], ...], "valid": [...]}, one row per frame through the horizon.
"""

import json
import sys

import numpy as np
import onnxruntime

model_path, scene_path = sys.argv[1], sys.argv[2]
card = json.load(open(model_path.removesuffix(".onnx") + ".json"))
session = onnxruntime.InferenceSession(model_path, providers=["CPUExecutionProvider"])

scene = np.load(scene_path, allow_pickle=False)  # [T_obs, N, 5]
# As the data set's windows: the ego, the lead and the vehicles whose mean distance to the ego is below the card's radius.
distance = np.linalg.norm(scene[:, :, :2] - scene[:, :1, :2], axis=-1).mean(0)
scene = scene[:, (distance < card.get("neighbour_radius", 1000.0)) | (scene[0, :, 4] == 0)]
origin = scene[-1, 0, :2]  # the contract: positions relative to the ego's last observed one
feeds = {
    "obs": scene[None, :, :, :2] - origin,
    "classes": scene[None, 0, :, 2:].argmax(-1),
    "mask": np.ones((1, scene.shape[1])),
    "noise": np.random.default_rng(0).standard_normal((1, 20, *card["noise"]["dims"])),
}
if "plan" in card["inputs"]:  # the lead's planned positions, frames card["plan"]["first_frame"] .. pred_len
    if len(sys.argv) < 4:
        sys.exit(f"{model_path} reads the lead's plan: pass plan.json as the third argument")
    plan = json.load(open(sys.argv[3]))
    assert plan["first_frame"] == card["plan"]["first_frame"], "the plan must start at the card's first_frame"
    feeds["plan"] = np.asarray(plan["positions"])[None] - origin
    feeds["plan_valid"] = np.asarray(plan.get("valid", [True] * len(plan["positions"])))[None]
(future,) = session.run(["future"], {name: feeds[name].astype(card["inputs"][name]["dtype"]) for name in card["inputs"]})
if card["outputs"]["future"].get("kind") == "displacements":  # per-frame steps: sum them in float64
    future = np.cumsum(future.astype(np.float64), axis=2)
samples = future[0] + origin  # [K, T_pred, 2] feet, map frame
print(f"{card['predictor']} {card['horizon']}: 20 samples, mean final position {samples[:, -1].mean(0).round(1)} ft")
