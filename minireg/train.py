"""Training a surrogate registration network (Alg. 1), plainly or on SE(3)-diffused poses.

Modes (Table 2, top block):

* ``plain``: the network sees the data pose only: input ``X``, target ``H_0``.
* ``diffaug``: Alg. 1: draw ``t ~ U{1..T}``, diffuse ``H_t = q_sample(H_0, t)``, input
  ``X_t = H_t X``, target ``H_{t->0} = H_0 H_t^-1``; inference is a single network call.
* ``diffusion``: trained exactly as ``diffaug``; inference runs the reverse process (Alg. 2).

Runs on one process, or on several under ``torchrun`` with DistributedDataParallel (NCCL on GPUs,
gloo on CPUs) and a :class:`~torch.utils.data.distributed.DistributedSampler`.
"""

import math
import os
import platform
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler
from tqdm.auto import tqdm

from .atomic import copy_atomic, exclusive_lock
from .checkpoint import (
    check_kept_epochs,
    net_name,
    read_checkpoint,
    read_run_state,
    save_run_state,
    unlogged_batches,
)
from .diffusion import DiffusionConfig, q_sample
from .lie import se3_inverse, transform_points
from .losses import correspondence_loss, surrogate_l1_loss
from .nets import build_surrogate, surrogate_class

MODES = ("plain", "diffaug", "diffusion")


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; defaults are the paper's (Sec. 4.1) except where noted."""

    surrogate: str = "dcp"  # the network's name (minireg.nets): "dcp" or "rpmnet"
    mode: str = "diffusion"
    epochs: int = 20
    batch_size: int = 32
    lr: float = 1e-3
    seed: int = 0
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    net_kwargs: dict = field(default_factory=dict)
    max_minutes: float | None = None  # stop after this wall time (CPU budgets); None = no limit
    num_workers: int = 0
    #: Encode each distinct object's model cloud once per batch (the pairs of one object then share
    #: one draw of its model points): the same gradients as encoding each pair's copy, at a
    #: fraction of the cost when a batch holds few objects (TUD-L: 3). Needs ``obj_id`` in the
    #: samples; single process only.
    share_models: bool = False
    #: Also save ``last.pt`` every this many minutes inside an epoch, so that a run cut off (a
    #: session that ends) resumes where it was (each epoch's order is drawn from ``(seed, epoch)``,
    #: so a resumed epoch skips exactly the batches it had done).
    checkpoint_minutes: float | None = None
    #: Also keep each complete epoch's state as ``epochNNN.pt`` beside ``last.pt`` (which every
    #: save overwrites), so the epoch to export can be chosen on val afterwards: a loss that
    #: jumps late in a run then costs only the epochs after the jump.
    keep_epochs: bool = False
    #: Weight of :func:`~minireg.losses.correspondence_loss` beside Eq. 13 (0: the paper's loss
    #: alone), and its radius in metres. Needs a surrogate whose forward takes ``return_matches``.
    match_weight: float = 0.0
    match_radius: float = 0.02
    #: Not in the paper (default 0: Alg. 1's ``t ~ U{1..T}``). Fraction of the diffused pairs drawn
    #: at ``t = T`` instead, the pose the reverse process starts from (``H_T`` near the identity):
    #: the uniform draw leaves most of the rotation to undo in few pairs, and that first step is
    #: where a reverse process on poses far from the identity fails (``docs/training-log.md``).
    first_step_fraction: float = 0.0
    #: Start from these weights (a shipped checkpoint or a run's ``last.pt``; same network config,
    #: up to the surrogate's ``weightless_options``)
    #: with a fresh optimiser; ignored when ``resume`` finds a ``last.pt`` of this run.
    init: str | None = None

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.match_weight and not surrogate_class(self.surrogate).returns_matches:
            raise ValueError(f"match_weight needs soft correspondences, which {self.surrogate!r} "
                             f"does not return (its returns_matches is False)")
        if not 0.0 <= self.first_step_fraction <= 1.0:
            raise ValueError(f"first_step_fraction must be in [0, 1], got {self.first_step_fraction}")
        if isinstance(self.diffusion, dict):
            object.__setattr__(self, "diffusion", DiffusionConfig(**self.diffusion))


def collate(samples):
    """Stack sample dicts into ``source (B, N, 3)``, ``model (B, M, 3)``, ``H0 (B, 4, 4)``, and
    ``obj_id (B,)`` when every sample has one."""
    batch = {k: torch.stack([torch.as_tensor(s[k], dtype=torch.float32) for s in samples])
             for k in ("source", "model", "H0")}
    if all("obj_id" in s for s in samples):
        batch["obj_id"] = torch.tensor([int(s["obj_id"]) for s in samples])
    return batch


def distinct_models(batch):
    """One model cloud per distinct object of ``batch``: ``(U, M, 3)`` (each object's first
    pair's cloud) and the ``(B,)`` index of every pair's object into them."""
    if "obj_id" not in batch:  # collate keeps obj_id only when every sample of the batch has one
        raise ValueError("share_models: every training sample needs an 'obj_id' (the pairs of one "
                         "object share its model encoding); a sample of this batch has none")
    ids, index = torch.unique(batch["obj_id"], return_inverse=True)
    pairs = torch.arange(len(index), device=index.device)
    first = pairs.new_full((len(ids),), len(index)).scatter_reduce(0, index, pairs, "amin")
    return batch["model"][first], index


def _predict(net, wrapped, batch, X_t, share, **kwargs):
    """The surrogate's ``H_{t->0}`` for the batch and the ``(B, M, 3)`` model clouds it saw; with
    ``share``, one model encoding per object (each pair then sees its object's shared draw).
    ``wrapped`` is ``net`` itself, or its DistributedDataParallel wrapper under DDP."""
    if not share:
        return wrapped(X_t, batch["model"], **kwargs), batch["model"]
    models, index = distinct_models(batch)
    seen = models[index]
    return net(X_t, seen, model_features=net.encode_model(models).select(index), **kwargs), seen


def _loss(net, wrapped, batch, X_t, target, config, share):
    """Eq. 13, plus ``match_weight`` times the correspondence loss if asked for."""
    if not config.match_weight:
        return surrogate_l1_loss(_predict(net, wrapped, batch, X_t, share)[0], target, X_t)
    (H, log_matches), seen = _predict(net, wrapped, batch, X_t, share, return_matches=True)
    return surrogate_l1_loss(H, target, X_t) + config.match_weight * correspondence_loss(
        log_matches, target, X_t, seen, config.match_radius)


def training_inputs(batch, config, schedule, generator=None):
    """``(X_t, H_{t->0})`` for one batch: Alg. 1's diffusion, or the data pose in ``plain`` mode."""
    source, H0 = batch["source"], batch["H0"]
    if config.mode == "plain":
        return source, H0
    t = draw_t(H0.shape[0], schedule.T, config.first_step_fraction, generator)
    H_t = q_sample(H0, t, schedule, config.diffusion, generator)
    return transform_points(H_t, source), H0 @ se3_inverse(H_t)


def draw_t(n, T, first_step_fraction=0.0, generator=None):
    """``(n,)`` diffusion steps: ``U{1..T}`` (Alg. 1), each replaced by ``T`` with probability
    ``first_step_fraction`` (:attr:`TrainConfig.first_step_fraction`)."""
    t = torch.randint(1, T + 1, (n,), generator=generator)
    if first_step_fraction:
        first = torch.rand(n, generator=generator) < first_step_fraction
        t = torch.where(first, torch.full_like(t, T), t)
    return t


def load_init_weights(net, surrogate, path, device="cpu"):
    """Copy the weights of the checkpoint at ``path`` (shipped ``.pt`` or a run's ``last.pt``) into
    ``net``, a ``surrogate`` (``"dcp"``, ...). Raises ``ValueError`` naming the file if it holds no
    weights, another network or another config."""
    try:
        state = read_checkpoint(Path(path), device)
    except ValueError as e:
        raise ValueError(f"init {path}: {e}") from None
    name, stored = state["net"].lower(), state["net_config"]
    ours = net.config()
    differ = {key for key in stored.keys() | ours.keys() if stored.get(key) != ours.get(key)}
    if name != surrogate.lower() or differ - set(net.weightless_options):
        raise ValueError(f"init {path}: holds {name}({stored}), this run trains "
                         f"{surrogate.lower()}({ours})")
    net.load_state_dict(state["state_dict"])


def _init_dist():
    """Under ``torchrun`` (``WORLD_SIZE`` > 1) start the process group unless the caller did.
    Returns whether this call started it (and so must destroy it)."""
    if dist.is_available() and int(os.environ.get("WORLD_SIZE", "1")) > 1 \
            and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        return True
    return False


def _dist_info():
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def run_in_folder(out_dir, resume):
    """What keeps a run from writing into ``out_dir``, or ``None``: a new run (no ``resume``, or
    ``resume`` without a ``last.pt`` to resume) refuses a folder that holds another run's
    ``last.pt`` or ``epochNNN.pt``, so that a kept epoch is never one of another run's."""
    out_dir = Path(out_dir)
    last, epochs = out_dir / "last.pt", sorted(out_dir.glob("epoch[0-9][0-9][0-9].pt"))
    if resume and last.exists():
        return None
    if last.exists():
        return f"{out_dir} holds a run (last.pt): --resume continues it; a new run needs a new folder"
    if epochs:
        return (f"{out_dir} holds another run's {epochs[0].name} (and no last.pt to resume): a new "
                "run needs a new folder")
    return None


def noise_generator(seed, rank, world, saved_state=None, epoch=0, batch=0):
    """The generator of a process's diffusion noise (t and the twists of Alg. 1).

    One process: seeded by ``seed``, or resumed from ``saved_state`` (then a resumed run draws
    what the uninterrupted one would). Under DDP each rank has its own stream; only rank 0 saves
    a state, so a rank resuming at ``(epoch, batch) != (0, 0)`` starts a fresh stream of its own
    for that point, not its first epoch's draws over again.
    """
    if world == 1 and saved_state is not None:
        return torch.Generator().set_state(saved_state)
    resumed = world > 1 and (epoch or batch)
    offset = 1_000_003 * (epoch * 100_000 + batch + 1) if resumed else 0
    return torch.Generator().manual_seed(seed + 1000 * rank + offset)


def _time_is_up(config, t_start, world, device):
    """Whether ``config.max_minutes`` of wall time have passed since ``t_start``.

    Under DDP the ranks agree (any rank past the limit stops them all, after the same batch): a
    rank that stopped by its own clock would leave the others waiting for it in the next
    gradient all-reduce, for ever.
    """
    if not config.max_minutes:
        return False
    up = time.perf_counter() - t_start > 60 * config.max_minutes
    if world > 1:
        flag = torch.tensor([float(up)], device=device)
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        up = bool(flag.item())
    return up


def _checksum(net):
    return float(sum(p.detach().double().sum().item() for p in net.parameters()))


def train(config, dataset, out_dir=None, resume=False, device=None, progress=True,
          provenance=None):
    """Train ``config.surrogate`` on ``dataset`` (a sequence of sample dicts or a ``Dataset`` of them).

    Writes ``out_dir/last.pt`` every epoch (network, optimiser, epoch, config) and ``out_dir/log.json``
    (loss and throughput per epoch, wall time, machine), and with ``config.keep_epochs`` a copy
    of each complete epoch's ``last.pt`` as ``epochNNN.pt``. With ``resume=True`` continues from
    ``last.pt``. Returns the trained network (unwrapped from DDP) and the log dict.

    ``provenance``: optional ``{"data", "points", "command"}`` (as in a checkpoint card, see
    :func:`~minireg.checkpoint.checkpoint_card`), kept in the log and so in every run state, so
    that any of them can be exported with its full card later
    (:func:`~minireg.checkpoint.export_run_state`).

    Under ``torchrun`` each process runs this with its shard of ``dataset`` (DDP). A process group
    that this call started, it also destroys before returning: left to the interpreter's exit,
    gloo's threads can abort the process (``terminate called without an active exception``).
    """
    owns_group = _init_dist()
    try:
        if out_dir is None or _dist_info()[0]:  # rank 0 alone writes (and guards) the folder
            return _train(config, dataset, out_dir, resume, device, progress, provenance)
        with exclusive_lock(Path(out_dir) / ".train.lock", wait=False):  # a second run: refused
            return _train(config, dataset, out_dir, resume, device, progress, provenance)
    finally:
        if owns_group:
            dist.destroy_process_group()


def _train(config, dataset, out_dir, resume, device, progress, provenance):
    rank, world = _dist_info()
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)))
    torch.manual_seed(config.seed)
    net = build_surrogate(config.surrogate, **config.net_kwargs).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    schedule = config.diffusion.train_schedule()
    out_dir = Path(out_dir) if out_dir else None
    log = {"config": _config_dict(config), "epochs": [], "world_size": world,
           "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
           "torch": str(torch.__version__), "threads": torch.get_num_threads(),
           "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"}
    start_epoch, start_batch, noise_state = 0, 0, None
    problem = run_in_folder(out_dir, resume) if out_dir else None
    if problem:
        raise FileExistsError(problem)
    if resume and out_dir and (out_dir / "last.pt").exists():
        state = read_run_state(out_dir / "last.pt", device)  # a hostile file is refused
        check_kept_epochs(out_dir, state)
        start_epoch, log = state["epoch"], state["log"]
        start_batch = state.get("batch", 0)  # > 0: saved inside epoch start_epoch + 1
        saved_world = log.get("world_size", 1)
        if start_batch and saved_world != world:  # the skipped batches were other processes' shards
            raise ValueError(f"{out_dir / 'last.pt'} was saved inside epoch {start_epoch + 1} by "
                             f"{saved_world} process(es); resume it with {saved_world} (this run "
                             f"has {world}), or from an epoch's end")
        # settings and data first: another network's weights would fail in load_state_dict
        _log_resumed_config(log, config, out_dir / "last.pt", start_epoch, start_batch)
        _check_same_data(log.get("provenance"), provenance, out_dir / "last.pt")
        net.load_state_dict(state["state_dict"])
        opt.load_state_dict(state["optimizer"])
        noise_state = state.get("noise_rng")
        _log_restored_batches(log, start_epoch, unlogged_batches(state), config.batch_size * world)
    elif config.init:
        load_init_weights(net, config.surrogate, config.init, device)
    if provenance is not None:
        log.setdefault("provenance", provenance)  # a resumed run keeps what it began with
    wrapped = torch.nn.parallel.DistributedDataParallel(net) if world > 1 else net
    sampler = DistributedSampler(dataset, world, rank, shuffle=True, seed=config.seed) \
        if world > 1 else None
    order = torch.Generator().manual_seed(config.seed)
    shard = len(sampler) if sampler is not None else len(dataset)  # this process's pairs
    if not shard:
        raise ValueError("train: the dataset has no pairs")
    loader = DataLoader(dataset, batch_size=config.batch_size, shuffle=sampler is None,
                        sampler=sampler, collate_fn=collate, drop_last=shard > config.batch_size,
                        num_workers=config.num_workers, generator=order)
    gen = noise_generator(config.seed, rank, world, noise_state, start_epoch, start_batch)
    share = config.share_models and world == 1
    t_start = time.perf_counter() - log.get("wall_s", 0.0)
    t_saved = time.perf_counter()
    stop = False
    done = (start_epoch, start_batch)  # where a resume would go on: (epochs done, batches of the next)
    logged = start_batch  # of done's batches, those the log counts (restored above, if any)
    for epoch in range(start_epoch, config.epochs):
        for obj in (sampler, dataset):  # fresh shuffles and augmentation draws per epoch
            if hasattr(obj, "set_epoch"):
                obj.set_epoch(epoch)
        order.manual_seed(config.seed * 100_003 + epoch)  # an epoch's order: (seed, epoch) alone
        net.train()
        total, count, t0 = 0.0, 0, time.perf_counter()
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.epochs}", disable=not progress or rank,
                   leave=False)
        for i, batch in enumerate(bar):
            if i < start_batch:  # done before the resumed mid-epoch save
                continue
            batch = {k: v.to(device) for k, v in batch.items()}
            X_t, target = training_inputs(batch, config, schedule, gen)
            loss = _loss(net, wrapped, batch, X_t, target, config, share)  # Eq. 13
            value = loss.item()  # one device sync per batch, for the check, the sum and the bar
            if not math.isfinite(value):
                raise FloatingPointError(
                    f"the loss became {value} at epoch {epoch + 1}, batch {i + 1}: training "
                    f"diverged (lr {config.lr}; try a lower --lr); the last run state saved "
                    "before it is kept" + (f" in {out_dir}" if out_dir else ""))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += value * len(X_t)
            count += len(X_t)
            bar.set_postfix(loss=f"{value:.4f}",
                            pairs_per_s=f"{count / (time.perf_counter() - t0):.1f}")
            if _time_is_up(config, t_start, world, device):
                stop = True
                break
            if (config.checkpoint_minutes and rank == 0 and out_dir
                    and time.perf_counter() - t_saved > 60 * config.checkpoint_minutes):
                log["wall_s"] = time.perf_counter() - t_start
                save_run_state(out_dir, net, opt, epoch, i + 1, log, noise_rng=gen.get_state(),
                            logged=start_batch)  # the log counts the batches before a resume
                t_saved = time.perf_counter()
        start_batch = 0
        complete = not stop or i + 1 == len(loader)  # a stop after the last batch ends the epoch
        done = (epoch + 1, 0) if complete else (epoch, i + 1)  # a stop resumes at the next batch
        logged = done[1]  # this epoch's entries (and those before a resume) count every batch
        epoch_s = time.perf_counter() - t0
        if count:  # a resume after the epoch's last batch has no batches left to log
            log["epochs"].append({"epoch": epoch + 1, "loss": total / count, "pairs": count,
                                  "seconds": epoch_s, "pairs_per_s": count / max(epoch_s, 1e-9),
                                  "complete": complete})
        log["wall_s"] = time.perf_counter() - t_start
        if rank == 0 and out_dir:
            save_run_state(out_dir, net, opt, *done, log, noise_rng=gen.get_state(), logged=logged)
            if config.keep_epochs and complete:
                copy_atomic(out_dir / "last.pt", out_dir / f"epoch{epoch + 1:03d}.pt")
        if stop:
            break
    if world > 1:
        sums = [None] * world
        dist.all_gather_object(sums, _checksum(net))
        log["rank_checksums"] = sums
        if rank == 0 and out_dir:  # the per-epoch save predates the checksums
            save_run_state(out_dir, net, opt, *done, log, noise_rng=gen.get_state(), logged=logged)
        dist.barrier()  # no rank leaves (and tears down) while rank 0 still writes
    return net, log


def _log_restored_batches(log, epoch, batches, pairs_per_batch):
    """A mid-epoch save's ``batches`` that no log entry counts (a periodic save, then the process
    was killed): they are in the weights, so the log gets an incomplete entry for them (no loss:
    it was not kept)."""
    if batches:
        log["epochs"].append({"epoch": epoch + 1, "loss": None, "pairs": batches * pairs_per_batch,
                              "seconds": None, "pairs_per_s": None, "complete": False,
                              "restored": True})


#: ``TrainConfig`` fields a resumed run may change (budgets and plumbing); any other change would
#: make the resumed run a different experiment than the one its weights and log belong to.
RESUMABLE_FIELDS = ("epochs", "max_minutes", "checkpoint_minutes", "keep_epochs", "num_workers",
                    "init")


#: What a run's provenance records of its data (``{"data": ..., "points": ...}``), by the
#: ``minireg train`` flag that sets it.
DATA_FLAGS = {("data", "dataset"): "--data", ("data", "split"): "--split",
              ("data", "pairs"): "--limit (pairs)", ("data", "repeat_objects"): "--repeat-object",
              ("data", "augment"): "--no-augment (augment)", ("points", "n_source"): "--n-source",
              ("points", "n_model"): "--n-model"}


def _check_same_data(old, new, path):
    """A resume trains on the data the run began with: ``ValueError`` naming each data flag
    whose value differs (both values), unless ``old`` or ``new`` is unknown (``None``). A field
    that ``old`` does not record (a run begun before minireg recorded it) is not compared."""
    if not old or not new:
        return
    changed = [f"{flag} {old[part][key]!r}, now {new.get(part, {}).get(key)!r}"
               for (part, key), flag in DATA_FLAGS.items()
               if key in old.get(part, {}) and old[part][key] != new.get(part, {}).get(key)]
    if changed:
        raise ValueError(f"{path}: this run was trained on other data ({'; '.join(changed)}); "
                         "resume with the same data flags or start a new run (--out)")


def _log_resumed_config(log, config, path, epoch, batch):
    """Keep ``log["config"]`` the config that ran last, and list in ``log["resumes"]`` what each
    resume changed (``{field: [old, new]}``). A field missing from an older log counts as its
    default. Raises ``ValueError`` naming ``path`` and the fields if a change is not in
    :data:`RESUMABLE_FIELDS`."""
    old, new = log["config"], _config_dict(config)
    defaults = _config_dict(TrainConfig(surrogate=config.surrogate))
    changed = {k: [old.get(k, defaults.get(k)), v] for k, v in new.items()
               if old.get(k, defaults.get(k)) != v}
    fixed = sorted(k for k in changed if k not in RESUMABLE_FIELDS)
    if fixed:
        raise ValueError(f"{path}: this run was trained with other {', '.join(fixed)} "
                         f"({', '.join(f'{k}: {changed[k][0]!r}, now {changed[k][1]!r}' for k in fixed)})"
                         f"; resume with the same settings or start a new run (--out)")
    if changed:
        log.setdefault("resumes", []).append({"epoch": epoch, "batch": batch, "changed": changed})
        log["config"] = new


def _config_dict(config):
    d = asdict(config)
    d["diffusion"] = asdict(config.diffusion)
    return d


def train_config(stored):
    """The :class:`TrainConfig` of a run's stored config dict (its ``log["config"]``;
    older runs named the surrogate ``model``; fields a later minireg dropped are ignored)."""
    known = {f.name for f in fields(TrainConfig)}
    kwargs = {k: v for k, v in stored.items() if k in known}
    kwargs["surrogate"] = net_name(stored)
    return TrainConfig(**kwargs)
