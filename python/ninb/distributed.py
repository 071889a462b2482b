"""Data-parallel training with torch DDP: the one place that knows about process groups.

Launch any trainer on N processes with ``torchrun --nproc_per_node=N -m ninb.cli train
vae|ldm|evaluator ...`` (or call the ``train_*`` functions from a script started by torchrun).
:func:`session` reads torchrun's environment (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``), joins
the process group (``gloo`` on the CPU, ``nccl`` on CUDA, one GPU per local rank) and leaves it
when the process exits; without torchrun it is a single process and nothing here communicates.

How the trainers use it (:class:`Ranks`):

- **batches**: every rank draws the same *global* batch of ``batch x world`` windows and every
  per-window random number (keyframe masks, placements, noise, timesteps, augmentation) from
  generators seeded alike, then keeps its own rows (:meth:`Ranks.rows`): what
  ``DistributedSampler`` does for an epoch's permutation, applied to every draw, so N processes
  with ``--batch B`` see exactly the data and noise of one process with ``--batch N*B``;
- **gradients**: the model's loss runs through :meth:`Ranks.wrap` (``DistributedDataParallel``,
  gradients averaged across ranks in backward), so the parameters, and the EMA computed from
  them, are identical on every rank;
- **schedule and stopping**: the wall-clock progress is rank 0's (:meth:`Ranks.agree`), so all
  ranks use the same learning rate and stop at the same step;
- **statistics** over the data (latent mean / std) are sums over each rank's share of the
  windows, added up with :meth:`Ranks.sum`;
- **files**: only rank 0 writes checkpoints and logs (:attr:`Ranks.main`); the others wait
  for it where they read them back (:meth:`Ranks.barrier`). A resumed run loads ``OUT/last`` on
  every rank. At the end each trainer logs how far the replicas' weights (and the EMA) are
  apart (:meth:`Ranks.spread`; 0 when in sync).
"""

from __future__ import annotations

import atexit
import inspect
import os
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator

import torch
import torch.distributed as dist
from torch import nn

from .device import DeviceArg, resolve_device
from .errors import NinbValueError

__all__ = ["Ranks", "LossModule", "session", "launched", "is_main_process"]


def launched() -> bool:
    """True in a process started by torchrun with more than one process."""
    try:
        return int(os.environ.get("WORLD_SIZE", "1")) > 1
    except ValueError:
        return False


def is_main_process() -> bool:
    """False on every torchrun rank but 0 (what prints, logs and saves)."""
    return os.environ.get("RANK", "0") in ("", "0")


class LossModule(nn.Module):
    """A model and a loss function of it as one module, ``forward(*a) = fn(model, *a)``:
    DDP synchronises the gradients of what runs through the forward of the module it wraps,
    and a trainer's loss calls several methods of its model (``encode``, ``decode``)."""

    def __init__(self, model: nn.Module, fn: Callable[..., Any]) -> None:
        super().__init__()
        self.model = model
        self.fn = fn

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        return self.fn(self.model, *args, **kwargs)


@dataclass(frozen=True)
class Ranks:
    """This process's place among the training processes (see the module docstring)."""

    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        """Rank 0: the process that writes checkpoints and logs."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1

    def rows(self, per_rank: int) -> slice:
        """This rank's rows of a global batch of ``per_rank * world`` rows."""
        return slice(self.rank * per_rank, (self.rank + 1) * per_rank)

    def wrap(self, module: nn.Module) -> nn.Module:
        """``module`` under DDP when distributed (itself otherwise). Buffers are not
        re-broadcast at each step: the trainers' buffers are statistics set alike on every rank."""
        if not self.distributed:
            return module
        from torch.nn.parallel import DistributedDataParallel

        ids = [self.device.index] if self.device.type == "cuda" else None
        if "forward_sync_buffers" in inspect.signature(DistributedDataParallel.__init__).parameters:
            return DistributedDataParallel(module, device_ids=ids, forward_sync_buffers=False)
        return DistributedDataParallel(module, device_ids=ids, broadcast_buffers=False)  # torch < 2.16

    def _comm(self, x: torch.Tensor) -> torch.Tensor:
        # nccl moves device tensors only; gloo works on host tensors
        return x.detach().to(self.device if self.device.type == "cuda" else "cpu").clone()

    def sum(self, x: torch.Tensor) -> torch.Tensor:
        """Elementwise sum of ``x`` over the ranks (``x`` itself in one process), on x's device."""
        if not self.distributed:
            return x
        y = self._comm(x)
        dist.all_reduce(y, op=dist.ReduceOp.SUM)
        return y.to(x.device)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """Elementwise mean of ``x`` over the ranks."""
        return self.sum(x) / self.world if self.distributed else x

    def agree(self, value: float) -> float:
        """Rank 0's ``value`` on every rank (for decisions that must not differ: the
        wall-clock progress that sets the learning rate and the end of training)."""
        if not self.distributed:
            return float(value)
        y = self._comm(torch.tensor([float(value)], dtype=torch.float64))
        dist.broadcast(y, src=0)
        return float(y.item())

    def spread(self, tensors: Iterable[torch.Tensor]) -> float:
        """The largest difference between the ranks' values of ``tensors`` (e.g. the weights:
        0.0 when the replicas are in sync, as DDP keeps them; 0.0 in one process)."""
        if not self.distributed:
            return 0.0
        flat = torch.cat([t.detach().reshape(-1).double() for t in tensors])
        lo, hi = self._comm(flat), self._comm(flat)
        dist.all_reduce(lo, op=dist.ReduceOp.MIN)
        dist.all_reduce(hi, op=dist.ReduceOp.MAX)
        return float((hi - lo).max()) if flat.numel() else 0.0

    def share(self, obj: Any) -> Any:
        """Rank 0's (picklable) ``obj`` on every rank."""
        if not self.distributed:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def barrier(self) -> None:
        """Wait until every rank arrives (e.g. rank 0 has written a checkpoint)."""
        if self.distributed:
            dist.barrier()


def _env_int(name: str) -> int:
    raw = os.environ.get(name, "0")
    try:
        return int(raw)
    except ValueError:
        raise NinbValueError(f"${name}: expected an integer (as torchrun sets it), got {raw!r}") from None


@contextmanager
def session(device: DeviceArg = "auto") -> Iterator[Ranks]:
    """The training processes for one run: joins torchrun's process group (once per process;
    it is left at exit) when launched with several processes, else one process on ``device``.

    Under torchrun, ``device`` "cuda"/"auto" with GPUs means one GPU per local rank
    (``cuda:LOCAL_RANK``, backend nccl); "cpu" means gloo.
    """
    dev = resolve_device(device)
    if not launched():
        yield Ranks(0, 1, dev)
        return
    rank, world, local = _env_int("RANK"), _env_int("WORLD_SIZE"), _env_int("LOCAL_RANK")
    if dev.type == "cuda":
        n = torch.cuda.device_count()
        if local >= n:
            raise NinbValueError(f"device: local rank {local} needs cuda:{local}, but only {n} CUDA device(s) are "
                                 f"visible; start at most {n} processes per node (--nproc_per_node)")
        dev = torch.device("cuda", local)
        torch.cuda.set_device(dev)
        backend = "nccl"
    elif dev.type == "cpu":
        backend = "gloo"
    else:
        raise NinbValueError(f"device: {dev.type!r} training runs in one process only (no torchrun)")
    if not dist.is_initialized():
        # kept for the life of the process (several trainers in one script share it): a
        # group re-created over the same torchrun store can read the old group's addresses
        dist.init_process_group(backend=backend)
        atexit.register(_leave)
    yield Ranks(dist.get_rank(), dist.get_world_size(), dev)


def _leave() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()

