"""Training on several processes under ``torchrun``: the few calls :mod:`minireg.train` needs.

One process (no ``torchrun``, or ``WORLD_SIZE=1``) is rank 0 of a world of 1, and every helper
here is then a no-op: the training loop is written once for both.
"""

import os

import torch
import torch.distributed as dist


def init_process_group():
    """Under ``torchrun`` (``WORLD_SIZE`` > 1) start the process group (NCCL on GPUs, gloo on
    CPUs) unless the caller did. Returns whether this call started it (and so must destroy it:
    left to the interpreter's exit, gloo's threads can abort the process)."""
    if dist.is_available() and int(os.environ.get("WORLD_SIZE", "1")) > 1 \
            and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return True
    return False


def destroy_process_group():
    """End the process group that :func:`init_process_group` started."""
    dist.destroy_process_group()


def rank_and_world():
    """``(rank, world_size)`` of this process: ``(0, 1)`` outside a process group."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def process_device(device, rank, world):
    """The device of this process: ``device`` (default CUDA if there is one), on its own GPU
    (``LOCAL_RANK``) under DDP."""
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)))
    return device


def any_rank(flag, world, device):
    """Whether ``flag`` holds on any rank: all ranks get the same answer (a rank that acted on its
    own would leave the others waiting in the next all-reduce for ever)."""
    if world == 1:
        return flag
    value = torch.tensor([float(flag)], device=device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item())


def gather(value, world):
    """``[value of rank 0, ..., of rank world-1]`` on every rank (picklable values)."""
    if world == 1:
        return [value]
    values = [None] * world
    dist.all_gather_object(values, value)
    return values


def barrier(world):
    """Wait for every rank (no rank leaves, and tears down, while rank 0 still writes)."""
    if world > 1:
        dist.barrier()
