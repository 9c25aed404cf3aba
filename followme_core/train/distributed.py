"""Data-parallel training on PyTorch's distributed engine (DDP): process groups and launching.

Two ways in, one code path: ``followme train --nproc N`` spawns N local workers here, and
``torchrun ... -m followme_cli train ...`` starts them itself (its ``RANK``, ``WORLD_SIZE``,
``MASTER_ADDR`` and ``MASTER_PORT`` are read from the environment). Either way each worker runs
the ordinary training code; ``followme_core.train.loop.fit`` shards every minibatch across the
workers and wraps the model in ``DistributedDataParallel``. Backend: gloo (CPUs) unless
``FOLLOWME_DIST_BACKEND`` says otherwise (nccl for models on GPUs). Collectives time out after
``FOLLOWME_DIST_TIMEOUT`` seconds (default 300), so a dead peer stops the run instead of hanging it.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from datetime import timedelta
from typing import Any

from followme_core.errors import FollowMeError

DEFAULT_TIMEOUT_S = 300.0


class DistributedError(FollowMeError):
    """A training worker failed or could not reach the others."""


def rank_and_world_size() -> tuple[int, int]:
    """(this process's rank, number of workers); (0, 1) outside a process group."""
    try:
        import torch.distributed as dist
    except ImportError:
        return 0, 1
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_main_process() -> bool:
    """True on rank 0, the one worker that writes checkpoints, logs and progress."""
    return rank_and_world_size()[0] == 0


def launched_by_torchrun() -> bool:
    return int(os.environ.get("WORLD_SIZE", "1")) > 1 and "RANK" in os.environ


def init_process_group() -> None:
    """Join the group described by the environment (RANK, WORLD_SIZE, MASTER_ADDR, MASTER_PORT)."""
    import torch.distributed as dist

    timeout = timedelta(seconds=float(os.environ.get("FOLLOWME_DIST_TIMEOUT", DEFAULT_TIMEOUT_S)))
    backend = os.environ.get("FOLLOWME_DIST_BACKEND", "gloo")
    try:
        dist.init_process_group(backend, timeout=timeout)
    except (RuntimeError, ValueError) as exc:
        raise DistributedError(f"rank {os.environ.get('RANK')}: cannot join the process group ({exc})") from None


def destroy_process_group() -> None:
    import torch.distributed as dist

    if dist.is_initialized():
        dist.destroy_process_group()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _worker(rank: int, world_size: int, port: int, function: Callable[..., Any], args: tuple[Any, ...]) -> None:
    import torch

    os.environ.update(
        {"RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": str(world_size), "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}
    )
    # The workers share this machine's cores rather than each taking all of them.
    torch.set_num_threads(max(1, (os.cpu_count() or 1) // world_size))
    init_process_group()
    try:
        function(*args)
    finally:
        destroy_process_group()


def run_workers(world_size: int, function: Callable[..., Any], *args: Any) -> None:
    """Run ``function(*args)`` in ``world_size`` local worker processes joined in one process group.

    If any worker dies or raises, the others are stopped and DistributedError says which.
    """
    import torch.multiprocessing as mp

    try:
        mp.start_processes(_worker, args=(world_size, free_port(), function, args), nprocs=world_size, join=True, start_method="spawn")
    except mp.ProcessRaisedException as exc:
        last = str(exc).strip().splitlines()[-1]
        raise DistributedError(f"training worker {exc.error_index} failed: {last}") from None
    except mp.ProcessExitedException as exc:
        raise DistributedError(f"training worker {exc.error_index} died (exit code {exc.exit_code}); the others were stopped") from None
