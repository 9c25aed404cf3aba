"""Reading the FollowMe paper's own checkpoints into an ``stgcnn`` network (``followme import-checkpoint``).

The source ``followme-paper`` is the state dict of the authors' ``model.py`` (FollowMeSTGCNN), saved
without pickle as ``.npz`` float arrays under the upstream parameter names. Their network is the
``paper`` variant's; the names map one to one (``UPSTREAM_NAMES``), and the check refuses a file
unless every upstream tensor is used exactly once with the shape ours has. Imports torch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from followme_core.data.numpy_files import read_npz
from followme_core.errors import CheckpointError
from followme_core.paths import file_sha256
from followme_plugins.predictors.stgcnn import NetworkSettings
from followme_plugins.predictors.stgcnn_network import StgcnnNetwork
from followme_plugins.predictors.stgcnn_variants.paper import Network as PaperNetwork

SOURCE = "followme-paper"
UPSTREAM = {
    "repository": "https://github.com/abduallahmohamed/FollowMe",
    "licence": "MIT",
    "copyright": "Copyright (c) 2023 Abduallah Mohamed",
}
#: The converted files' manifest, looked for beside FILE: per file stem, the upstream file, its
#: SHA-256, the training arguments (args.pkl) and the kept check (constant_metrics.pkl).
MANIFEST = "checkpoints.json"

#: Upstream model.py parameter -> StgcnnNetwork parameter: every tensor of both, once.
UPSTREAM_NAMES = {
    "local.w": "noise_weight",
    "local.noise_cnn.weight": "noise_cnn.weight",
    "local.noise_cnn.bias": "noise_cnn.bias",
    "local.feat.weight": "spatial.conv.weight",
    "local.feat.bias": "spatial.conv.bias",
    "local.highway_input.weight": "spatial.residual.weight",
    "local.highway_input.bias": "spatial.residual.bias",
    "local.tpcnn.weight": "temporal.conv.weight",
    "local.tpcnn.bias": "temporal.conv.bias",
    "local.highway.weight": "temporal.residual.weight",
    "local.highway.bias": "temporal.residual.bias",
    "fusion_attn.cnn_locaclass_embedding.weight": "class_cnn.weight",
    "fusion_attn.cnn_locaclass_embedding.bias": "class_cnn.bias",
    "fusion_attn.cnn_fuse.weight": "fusion_cnn.weight",
    "fusion_attn.cnn_fuse.bias": "fusion_cnn.bias",
}


def read_arrays(file: Path) -> dict[str, np.ndarray]:
    """The arrays of ``file`` (.npz, never unpickled, sizes checked before decompressing); CheckpointError when missing,
    damaged, not an .npz or holding objects."""
    return read_npz(file, None, CheckpointError)


def mapped_state_dict(arrays: dict[str, np.ndarray], network: StgcnnNetwork, file: Path) -> dict[str, torch.Tensor]:
    """``arrays`` under ``network``'s names; CheckpointError naming the first tensor that is missing,
    extra, of another shape or not finite."""
    ours = network.state_dict()
    for upstream, name in UPSTREAM_NAMES.items():
        if upstream not in arrays:
            raise CheckpointError(f"{file}: no tensor {upstream!r} (the network's {name})")
        shape, expected = tuple(arrays[upstream].shape), tuple(ours[name].shape)
        if shape != expected:
            raise CheckpointError(
                f"{file}: {upstream} has shape {shape}, the {network.settings.pred_len}-frame network's {name} {expected}"
            )
        if not np.issubdtype(arrays[upstream].dtype, np.floating) or not np.isfinite(arrays[upstream]).all():
            raise CheckpointError(f"{file}: {upstream} is not finite floats ({arrays[upstream].dtype})")
    extra = sorted(set(arrays) - set(UPSTREAM_NAMES))
    if extra:
        raise CheckpointError(f"{file}: tensor {extra[0]!r} has no place in the network ({len(extra)} unused)")
    return {name: torch.from_numpy(arrays[upstream].astype(np.float32)) for upstream, name in UPSTREAM_NAMES.items()}


def import_followme_paper(file: Path, pred_len: int) -> tuple[StgcnnNetwork, dict[str, Any]]:
    """The ``paper`` network of the upstream checkpoint ``file`` predicting ``pred_len`` frames, and
    its provenance. The observed length is the file's (its noise CNN's output channels)."""
    file = Path(file)
    arrays = read_arrays(file)
    noise_cnn = arrays.get("local.noise_cnn.weight")
    if noise_cnn is None or noise_cnn.ndim != 4:
        raise CheckpointError(f"{file}: no 4-d tensor 'local.noise_cnn.weight'; not a FollowMe paper checkpoint")
    network = PaperNetwork(NetworkSettings("paper", pred_len=pred_len, obs_len=int(noise_cnn.shape[0])))
    network.load_state_dict(mapped_state_dict(arrays, network, file))
    provenance: dict[str, Any] = {
        "source": SOURCE,
        **UPSTREAM,
        "file": file.name,
        "file_sha256": file_sha256(file),
        "tensors": len(arrays),
        "parameters": int(sum(a.size for a in arrays.values())),
        "names": UPSTREAM_NAMES,
    }
    manifest = file.parent / MANIFEST
    if manifest.is_file():
        entry = json.loads(manifest.read_text()).get(file.stem)
        if entry is not None:
            provenance["upstream"] = entry
    return network, provenance
