"""Data-parallel training under ``torchrun``: one process per device, PyTorch's own `DistributedDataParallel`.

One code path serves one process and many. Without torchrun (no ``WORLD_SIZE`` in the environment, or 1) the
`DistContext` is the single process (rank 0 of 1) and the training loops run exactly as they always did. Under
``torchrun --nproc_per_node N`` every process reads ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and
``MASTER_PORT`` (`init`), joins the process group (NCCL when it trains on a GPU, gloo on the CPU) and trains a
`wrap`-ped replica: DDP averages the gradients across ranks during the backward pass.

How a global batch is split (the rule both training loops follow, `pusht.train` and `conwip.forecasters`): every
rank builds the same epoch permutation and draws the same per-sample randomness of the *global* batch of B (the
diffusion steps and the noise, from a generator with the same seed on every rank), then keeps its own rows
`shard` = [r B/N, (r+1) B/N). The shards of one batch are disjoint and cover it; the loss is a mean over a rank's
rows, so the DDP average of the N shard gradients is the gradient of the mean over the whole batch, and N
processes with per-rank batch B/N take the same optimizer steps as one process with batch B (to float rounding).
The optimizer state, the generator and the epoch counter are therefore the same on every rank, which is why a
checkpoint written by rank 0 resumes on any world size that divides B.

Rank 0 alone keeps the EMA, validates, writes checkpoints and prints (`print_once`); a checkpoint is read by rank 0
and sent to the others (`broadcast_object`), so the ranks of a multi-machine run need no shared file system to
resume.
"""
from __future__ import annotations

import atexit
import datetime
import os
import socket
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

ENV_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclass(frozen=True)
class DistContext:
    """Where this process stands: rank, world size, local rank (the device index on its machine), device, backend
    (None for a single process)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def describe(self) -> str:
        return (f"rank {self.rank}/{self.world_size} (local {self.local_rank}) on {self.device}"
                + (f", backend {self.backend}" if self.backend else ""))


def env_world(environ: dict | None = None) -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's environment variables (0, 1, 0 when absent)."""
    env = os.environ if environ is None else environ
    world = int(env.get("WORLD_SIZE", "1"))
    rank = int(env.get("RANK", "0"))
    local = int(env.get("LOCAL_RANK", str(rank)))
    if world < 1 or not 0 <= rank < world or local < 0:
        raise ValueError(f"inconsistent torchrun environment: RANK={rank}, WORLD_SIZE={world}, LOCAL_RANK={local}")
    return rank, world, local


def resolve_device(spec: str | torch.device | None = "auto", local_rank: int = 0,
                   cuda_available: bool | None = None) -> torch.device:
    """The device of this process: ``'auto'`` (or None) is ``cuda:<local_rank>`` when a GPU is visible, else the CPU;
    ``'cuda'`` is ``cuda:<local_rank>``; ``'cpu'`` and ``'cuda:3'`` are taken as they are."""
    cuda = torch.cuda.is_available() if cuda_available is None else bool(cuda_available)
    spec = "auto" if spec is None else str(spec)
    if spec == "auto":
        spec = "cuda" if cuda else "cpu"
    if spec == "cuda":
        spec = f"cuda:{local_rank}"
    try:
        dev = torch.device(spec)
    except RuntimeError:  # torch's own message for 'bogus' or 'cpu:x' is several lines of device types
        raise ValueError(f"device={spec!r}: expected 'auto', 'cpu', 'cuda' or 'cuda:<index>'") from None
    if dev.type == "cuda" and not cuda:
        raise ValueError(f"device={spec!r} asked for, but no CUDA device is visible (use 'cpu' or 'auto')")
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"device={spec!r}: expected 'auto', 'cpu', 'cuda' or 'cuda:<index>'")
    return dev


def backend_for(device: torch.device) -> str:
    """NCCL for GPUs, gloo for the CPU."""
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def init(device: str | torch.device | None = "auto", timeout_s: float = 1800.0) -> DistContext:
    """Join the process group torchrun describes (env://) and return this process's `DistContext`.

    Without torchrun (WORLD_SIZE absent or 1) nothing is initialized and the single-process context comes back. Called
    again (or after someone else initialized the group) it returns the same context.
    """
    rank, world, local = env_world()
    if dist.is_available() and dist.is_initialized():
        return current(device)
    dev = resolve_device(device, local)
    if world == 1:
        return DistContext(device=dev)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    backend = backend_for(dev)
    dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world,
                            timeout=datetime.timedelta(seconds=timeout_s))
    atexit.register(cleanup)  # leave the group when the process ends
    return DistContext(rank, world, local, dev, backend)


def current(device: str | torch.device | None = None) -> DistContext:
    """The context of an already initialized process group (or the single process): rank and world size from the
    group; `device` resolves as in `resolve_device` (None: the CPU for a single process or a gloo group, the local
    GPU for an NCCL group)."""
    if not (dist.is_available() and dist.is_initialized()):
        dev = torch.device("cpu") if device is None else resolve_device(device, 0)
        return DistContext(device=dev)
    rank, world = dist.get_rank(), dist.get_world_size()
    local = int(os.environ.get("LOCAL_RANK", rank))
    backend = dist.get_backend()
    if device is None:
        device = f"cuda:{local}" if backend == "nccl" else "cpu"
    return DistContext(rank, world, local, resolve_device(device, local), backend)


def cleanup() -> None:
    """Leave the process group (if one was joined)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


# ------------------------------------------------------------------------------------------- sharding
def shard(batch: int, rank: int, world_size: int) -> slice:
    """This rank's rows [rank b, (rank + 1) b) of a global batch of `batch` rows, b = batch / world_size."""
    batch, rank, world_size = int(batch), int(rank), int(world_size)
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"rank={rank} must lie in [0, world_size={world_size})")
    if batch % world_size:
        raise ValueError(f"the global batch ({batch}) must be divisible by the world size ({world_size}): each rank "
                         f"takes an equal share, so the averaged gradient is the full batch's")
    b = batch // world_size
    return slice(rank * b, (rank + 1) * b)


class ShardedEpochSampler:
    """Batches of an epoch permutation, sharded over ranks: batch `pos` of epoch `e` is rows
    ``perm_e[pos B:(pos + 1) B]`` of the permutation ``perm_fn(e)`` (the same on every rank), of which this rank
    keeps `shard`. With one rank it is the whole batch. ``steps_per_epoch`` drops the last partial batch."""

    def __init__(self, perm_fn, n: int, batch: int, rank: int = 0, world_size: int = 1):
        self.perm_fn, self.n, self.batch = perm_fn, int(n), int(batch)
        self.rows = shard(self.batch, rank, world_size)
        self.steps_per_epoch = max(1, self.n // self.batch)
        self._epoch, self._perm = None, None

    def global_batch(self, epoch: int, pos: int) -> torch.Tensor:
        if epoch != self._epoch:
            self._epoch, self._perm = epoch, self.perm_fn(epoch)
        return self._perm[pos * self.batch:(pos + 1) * self.batch]

    def local_batch(self, epoch: int, pos: int) -> torch.Tensor:
        return self.global_batch(epoch, pos)[self.rows]


# ---------------------------------------------------------------------------------------- collectives
def wrap(model: torch.nn.Module, ctx: DistContext) -> torch.nn.Module:
    """`model` (already on ctx.device) wrapped in `DistributedDataParallel` when the world has several ranks; the
    model itself otherwise."""
    if not ctx.distributed:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return DDP(model, device_ids=ids, output_device=ids[0] if ids else None)


def all_reduce_mean(values, ctx: DistContext) -> list[float]:
    """The mean over ranks of a list of floats (the values themselves for a single process)."""
    values = [float(v) for v in values]
    if not ctx.distributed:
        return values
    t = torch.tensor(values, dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return (t / ctx.world_size).tolist()


def any_rank(flag: bool, ctx: DistContext) -> bool:
    """True on every rank when `flag` is true on any (so that all ranks stop at the same step)."""
    if not ctx.distributed:
        return bool(flag)
    t = torch.tensor([1.0 if flag else 0.0], device=ctx.device)
    dist.all_reduce(t)
    return bool(t.item() > 0)


def broadcast_object(obj: Any, ctx: DistContext, src: int = 0) -> Any:
    """Rank `src`'s `obj` on every rank (pickled; tensors come back on the CPU)."""
    if not ctx.distributed:
        return obj
    box = [obj if ctx.rank == src else None]
    dist.broadcast_object_list(box, src=src, device=ctx.device if ctx.backend == "nccl" else None)
    return box[0]


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        if ctx.backend == "nccl":
            dist.barrier(device_ids=[ctx.device.index])
        else:
            dist.barrier()


def load_checkpoint(ckpt, ctx: DistContext) -> tuple[int, dict | None]:
    """``ckpt.load()`` on rank 0, sent to every rank (`experiments.Checkpointer`)."""
    return broadcast_object(ckpt.load() if ctx.is_main else None, ctx)


# -------------------------------------------------------------------------------------------- output
def print_once(*args, ctx: DistContext | None = None, **kwargs) -> None:
    """`print` on rank 0 only."""
    if (ctx or current()).is_main:
        print(*args, **kwargs)


def main_only(fn, ctx: DistContext | None = None):
    """`fn` when this process is rank 0, else a function that does nothing (for log callbacks)."""
    if fn is None or (ctx or current()).is_main:
        return fn
    return lambda *a, **k: None


def rank_seeds_line(ctx: DistContext, batch: int, seeds: dict[str, Any]) -> str:
    """One line that states the seeds a rank trains with and the rows of each global batch it keeps, e.g.
    ``rank 1/2 on cpu: init seed 0, batch generator seed 1 (global batch 32, rows 16:32)``."""
    rows = shard(batch, ctx.rank, ctx.world_size)
    s = ", ".join(f"{k} {v}" for k, v in seeds.items())
    return (f"rank {ctx.rank}/{ctx.world_size} on {ctx.device}: {s} (every rank draws the global batch of {batch} "
            f"with these seeds and keeps rows {rows.start}:{rows.stop})")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free now (for MASTER_PORT / a rendezvous endpoint on one machine)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def setup(device: str | torch.device | None = None) -> DistContext:
    """The context of a training loop: the process group already joined, else the one torchrun describes (joined
    now, device 'auto' unless given), else the single process (on the CPU unless `device` says otherwise)."""
    if dist.is_available() and dist.is_initialized():
        return current(device)
    if env_world()[1] > 1:
        return init("auto" if device is None else device)
    return current(device)
