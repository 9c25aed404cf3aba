"""benchmarks/paper_loop.py, the training benchmark's baseline, is the paper's own train.py loop:
its network's size, 20 forward passes per window, one SGD step per batch_size windows (issue 15, item 9)."""

import importlib.util
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the training benchmark needs the train extra")

from torch.optim.optimizer import register_optimizer_step_post_hook  # noqa: E402

from followme_core.testing import example_batch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: Parameters of abduallahmohamed/FollowMe model.py's FollowMeSTGCNN(obs_time=10, pred_time=30), counted from that file.
UPSTREAM_PARAMETERS_3S = 14013


def paper_loop():
    spec = importlib.util.spec_from_file_location("paper_loop", ROOT / "benchmarks" / "paper_loop.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_network_is_the_papers_size_and_shape():
    loop = paper_loop()
    network = loop.PaperStgcnn(10, 30)
    assert sum(p.numel() for p in network.parameters()) == UPSTREAM_PARAMETERS_3S
    batch = example_batch(num_windows=1, pred_len=30)
    obs, future = loop.paper_tensors(batch)[0]
    assert obs.shape == (10, 2, 5) and future.shape == (30, 1, 5)
    assert (obs[0, :, :2] == 0).all() and (obs[1:, :, :2] != 0).any()  # displacements, the first frame zero
    assert network(obs[None]).shape == (1, 30, 2)


def test_the_loop_runs_twenty_passes_per_window_and_steps_per_batch():
    loop = paper_loop()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the benchmark runs it; many tiny ops on two contended threads take 60x longer
    forwards, steps = [], []
    forward_hook = torch.nn.modules.module.register_module_forward_hook(
        lambda module, args, output: forwards.append(1) if isinstance(module, loop.PaperStgcnn) else None
    )
    step_hook = register_optimizer_step_post_hook(lambda optimizer, args, kwargs: steps.append(1))
    try:
        loop.time_paper_loop(example_batch(num_windows=5, pred_len=12), batch_size=2)
    finally:
        forward_hook.remove()
        step_hook.remove()
        torch.set_num_threads(threads)
    assert (
        len(forwards) == 5 * loop.SAMPLES and len(steps) == 2
    )  # after windows 3 and 5, as the paper's `cnt % batch_size == 0 and cnt != 0`
