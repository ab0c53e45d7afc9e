"""Data-parallel training: the process group of ``fresh train --nproc N`` or ``torchrun``.

:func:`fresh.train.trainer.train` runs in one process per GPU (or N CPU processes),
each with a :class:`World` that says which it is. ``--nproc N`` starts the N processes
on this machine (:func:`spawn`); under ``torchrun`` (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK`` and ``MASTER_ADDR`` set) the command joins the group torchrun made
(:func:`torchrun_world`). The backend is NCCL on CUDA devices (rank r of a machine on
``cuda:LOCAL_RANK``) and gloo on the CPU; the group's timeout bounds its rendezvous
and each collective, so a rank that never comes makes the others fail instead of
waiting. A rank that fails makes the command fail with that rank's error: the other
processes are ended.
"""

from __future__ import annotations

import gc
import os
import pickle
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from fresh.exceptions import FreshError, FreshValueError

TIMEOUT = timedelta(minutes=10)  # the rendezvous, and any collective (rank 0 validating)
TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR")


@dataclass(frozen=True)
class World:
    """This process's place in the group: ``rank`` of ``size``, ``local_rank`` on its
    machine (its GPU). The default is a run in one process."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Whether this is rank 0, which alone writes checkpoints and logs and validates."""
        return self.rank == 0

    def mean(self, x: torch.Tensor) -> float:
        """The mean of the scalar ``x`` over the ranks (every rank calls it)."""
        if self.size == 1:
            return float(x)
        y = x.detach().float().reshape(1).clone()
        dist.all_reduce(y)
        return float(y) / self.size

    def agree(self, flag: bool, device: torch.device) -> bool:
        """Rank 0's ``flag``, on every rank (every rank calls it): a decision that must
        be the same everywhere, such as stopping on a time limit."""
        if self.size == 1:
            return flag
        t = torch.tensor([1 if flag else 0], dtype=torch.int32, device=device)
        dist.broadcast(t, 0)
        return bool(t.item())

    def rng_states(self) -> list[torch.Tensor] | None:
        """Every rank's PyTorch CPU generator state, on rank 0 (every rank calls it;
        ``None`` on the others, and in a run of one process)."""
        if self.size == 1:
            return None
        states: list[Any] = [None] * self.size
        dist.all_gather_object(states, torch.get_rng_state())
        return states if self.main else None

    def broadcast_state(self, module: torch.nn.Module) -> None:
        """Gives every rank rank 0's parameters and buffers of ``module``."""
        if self.size == 1:
            return
        with torch.no_grad():
            for t in module.state_dict().values():
                dist.broadcast(t, 0)

    def barrier(self) -> None:
        if self.size > 1:
            dist.barrier()


def torchrun_world() -> World | None:
    """The :class:`World` that ``torchrun`` (``torch.distributed.run``) set up in the
    environment, or ``None`` outside it."""
    if not all(v in os.environ for v in TORCHRUN_VARS):
        return None
    return World(
        int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]), int(os.environ["LOCAL_RANK"])
    )


def rank_device(device: torch.device, world: World) -> torch.device:
    """The device of rank ``world.rank``: ``cuda:LOCAL_RANK`` for a CUDA run of several
    processes (which must name no GPU itself), else ``device``."""
    if world.size == 1 or device.type != "cuda":
        return device
    if device.index is not None:
        raise FreshValueError(
            f"device {device}: a run of several processes takes one GPU per process "
            "(cuda:LOCAL_RANK); use --device auto or cuda"
        )
    have = torch.cuda.device_count()
    if world.local_rank >= have:
        raise FreshValueError(
            f"process {world.rank} would run on cuda:{world.local_rank}, but this machine "
            f"has {have} CUDA device{'s' * (have != 1)}: start at most one process per GPU"
        )
    return torch.device("cuda", world.local_rank)


def check_processes(nproc: int, device: torch.device) -> None:
    """Refuses a number of processes below 1, or above the GPUs of a CUDA run."""
    if nproc < 1:
        raise FreshValueError(f"nproc: the number of processes must be at least 1, got {nproc}")
    if device.type == "cuda" and nproc > 1:
        have = torch.cuda.device_count()
        if nproc > have:
            raise FreshValueError(
                f"nproc {nproc}: this machine has {have} CUDA device{'s' * (have != 1)}; "
                "run at most one process per GPU (or --device cpu)"
            )


def backend(device: torch.device) -> str:
    return "nccl" if device.type == "cuda" else "gloo"


@contextmanager
def process_group(
    world: World, device: torch.device, init_method: str = "env://"
) -> Iterator[None]:
    """Joins the group of ``world`` (for ``device``'s backend) for the ``with`` block."""
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist.init_process_group(
        backend(device),
        init_method=init_method,
        rank=world.rank,
        world_size=world.size,
        timeout=TIMEOUT,
    )
    yield  # on an exception, no destroy: it could wait on the others, and the process ends
    # what still holds the group (a data-parallel wrapper in a reference cycle) goes
    # first, so the group's threads end here and not in the interpreter's teardown
    gc.collect()
    dist.destroy_process_group()


def _worker(
    rank: int, nproc: int, store: str, errors: str, fn: Callable[..., Any], args: tuple[Any, ...]
) -> None:
    """One spawned process: runs ``fn(World(rank, nproc, rank), *args)``; an exception is
    also pickled into ``errors`` for the parent to raise."""
    try:
        fn(World(rank, nproc, rank), store, *args)
        # Done: leave without the interpreter's teardown, where a C++ thread of the
        # process group (gloo's) still being destroyed can abort the process
        # ("terminate called without an active exception") after a run that has
        # written everything, and the parent would report a rank that died.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    except BaseException as e:
        when = time.monotonic_ns()  # the machine's clock: which rank failed first
        try:
            data = pickle.dumps((when, rank, e))
        except Exception:  # an exception that cannot be pickled: its text
            data = pickle.dumps((when, rank, FreshError(f"{type(e).__name__}: {e}")))
        # whole or not at all: the parent may read while another rank is being ended
        tmp = Path(errors, f"rank{rank}.pickle.partial")
        tmp.write_bytes(data)
        tmp.replace(Path(errors, f"rank{rank}.pickle"))
        raise


def _read_errors(folder: Path) -> list[tuple[int, int, BaseException]]:
    """The ranks' pickled errors (``(when, rank, exception)``); a file that cannot be
    read is left out."""
    out = []
    for p in folder.glob("rank*.pickle"):
        try:
            out.append(pickle.loads(p.read_bytes()))
        except (OSError, EOFError, pickle.UnpicklingError):
            continue
    return out


def spawn(fn: Callable[..., Any], nproc: int, args: tuple[Any, ...]) -> None:
    """Runs ``fn(world, store, *args)`` in ``nproc`` new processes of this machine
    (``store``: the ``init_method`` of their group, a file) and waits for them. When a
    process fails, the others are ended and its exception is raised here (with a note
    of its rank), or a :class:`~fresh.exceptions.FreshError` for one that died."""
    import torch.multiprocessing as mp

    tmp = tempfile.mkdtemp(prefix="fresh-train-")
    try:
        store = Path(tmp, "store").as_uri()
        try:
            mp.start_processes(
                _worker,
                args=(nproc, store, tmp, fn, args),
                nprocs=nproc,
                join=True,
                start_method="spawn",
            )
        except mp.ProcessRaisedException:
            # the first error: the others are mostly ranks that lost it (gloo's
            # "Connection closed by peer", NCCL's timeouts)
            errs = sorted(_read_errors(Path(tmp)))
            if not errs:
                raise
            _, rank, exc = errs[0]
            if hasattr(exc, "add_note"):
                exc.add_note(f"(in training process {rank} of {nproc})")
            raise exc from None
        except mp.ProcessExitedException as e:
            raise FreshError(
                f"training process {e.error_index} of {nproc} died "
                f"(exit code {e.exit_code}{f', signal {e.signal_name}' if e.signal_name else ''})"
            ) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
