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
import platform
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler
from tqdm.auto import tqdm

from .atomic import copy_atomic, exclusive_lock
from .checkpoint import check_kept_epochs, read_checkpoint, read_run_state, save_run_state
from .diffusion import DiffusionConfig, q_sample
from .distributed import (
    any_rank,
    barrier,
    destroy_process_group,
    gather,
    init_process_group,
    process_device,
    rank_and_world,
)
from .lie import se3_inverse, transform_points
from .losses import correspondence_loss, surrogate_l1_loss
from .nets import build_surrogate, surrogate_class
from .training_run import (
    check_same_data,
    check_world,
    log_resumed_config,
    noise_generator,
    run_in_folder,
)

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


def _time_is_up(config, t_start, world, device):
    """Whether ``config.max_minutes`` of wall time have passed since ``t_start``; under DDP any
    rank past the limit stops them all, after the same batch."""
    if not config.max_minutes:
        return False
    return any_rank(time.perf_counter() - t_start > 60 * config.max_minutes, world, device)


def _checksum(net):
    return float(sum(p.detach().double().sum().item() for p in net.parameters()))


def train(config, dataset, out_dir=None, resume=False, device=None, progress=True,
          provenance=None):
    """Train ``config.surrogate`` on ``dataset`` (a sequence of sample dicts or a ``Dataset`` of them).

    Writes ``out_dir/last.pt`` every epoch (network, optimiser, epoch, config) and ``out_dir/log.json``
    (loss and throughput per epoch, wall time, machine), and with ``config.keep_epochs`` a copy
    of each complete epoch's ``last.pt`` as ``epochNNN.pt``. With ``resume=True`` continues from
    ``last.pt``. Returns the trained network (unwrapped from DDP) and the log dict.

    The log has one entry per epoch, or per part of an epoch: one cut by a stop, and the part a
    periodic save (``config.checkpoint_minutes``) had done, which that save's state logs itself;
    a resume goes on after it. So every batch in the weights is counted once, whichever save the
    run resumes from.

    ``provenance``: optional ``{"data", "points", "command"}`` (as in a checkpoint card, see
    :func:`~minireg.checkpoint.checkpoint_card`), kept in the log and so in every run state, so
    that any of them can be exported with its full card later
    (:func:`~minireg.checkpoint.export_run_state`).

    Under ``torchrun`` each process runs this with its shard of ``dataset`` (DDP,
    :mod:`minireg.distributed`). A process group that this call started, it also destroys before
    returning.
    """
    owns_group = init_process_group()
    try:
        if out_dir is None or rank_and_world()[0]:  # rank 0 alone writes (and guards) the folder
            return _train(config, dataset, out_dir, resume, device, progress, provenance)
        with exclusive_lock(Path(out_dir) / ".train.lock", wait=False):  # a second run: refused
            return _train(config, dataset, out_dir, resume, device, progress, provenance)
    finally:
        if owns_group:
            destroy_process_group()


@dataclass
class _Run:
    """One process's training: what its epochs share."""

    config: TrainConfig
    net: torch.nn.Module
    wrapped: torch.nn.Module  # net, or its DistributedDataParallel wrapper
    opt: torch.optim.Optimizer
    log: dict
    out_dir: Path | None
    rank: int
    world: int
    device: torch.device
    progress: bool
    gen: torch.Generator = None
    loader: DataLoader = None
    sampler: DistributedSampler | None = None
    order: torch.Generator = None
    t_start: float = 0.0
    t_saved: float = 0.0

    def save(self, epoch, batch, part=None):
        """``last.pt`` and ``log.json`` after ``epoch`` epochs and ``batch`` batches of the next
        (rank 0 only); ``part``: the log entry of the epoch's batches so far, for a periodic save
        (its state counts them; the run's own log gets the epoch's entry at its end)."""
        self.log["wall_s"] = time.perf_counter() - self.t_start
        if self.rank or not self.out_dir:
            return
        log = self.log if part is None else {**self.log, "epochs": [*self.log["epochs"], part]}
        save_run_state(self.out_dir, self.net, self.opt, epoch, batch, log,
                       noise_rng=self.gen.get_state())
        self.t_saved = time.perf_counter()


def _train(config, dataset, out_dir, resume, device, progress, provenance):
    run = _setup(config, out_dir, device, progress)
    start_epoch, start_batch, noise_state = _resume(run, resume, provenance)
    run.gen = noise_generator(config.seed, run.rank, run.world, noise_state, start_epoch,
                              start_batch)
    _data(run, dataset)
    done = (start_epoch, start_batch)  # where a resume would go on: (epochs done, batches of the next)
    for epoch in range(start_epoch, config.epochs):
        done, stop = _epoch(run, dataset, epoch, start_batch if epoch == start_epoch else 0)
        if stop:
            break
    if run.world > 1:
        run.log["rank_checksums"] = gather(_checksum(run.net), run.world)
        run.save(*done)  # the per-epoch save predates the checksums
        barrier(run.world)
    return run.net, run.log


def _setup(config, out_dir, device, progress):
    """A fresh network, optimiser and log on this process's device."""
    rank, world = rank_and_world()
    device = process_device(device, rank, world)
    out_dir = Path(out_dir) if out_dir else None
    torch.manual_seed(config.seed)
    net = build_surrogate(config.surrogate, **config.net_kwargs).to(device)
    log = {"config": asdict(config), "epochs": [], "world_size": world,
           "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
           "torch": str(torch.__version__), "threads": torch.get_num_threads(),
           "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"}
    return _Run(config, net, net, torch.optim.Adam(net.parameters(), lr=config.lr), log, out_dir,
                rank, world, device, progress, t_start=time.perf_counter(),
                t_saved=time.perf_counter())


def _resume(run, resume, provenance):
    """Load ``last.pt`` when resuming (after checking it belongs to this experiment), or the
    ``init`` weights; returns ``(epoch, batch, noise state)`` to go on from."""
    config, out_dir, start = run.config, run.out_dir, (0, 0, None)
    problem = run_in_folder(out_dir, resume) if out_dir else None
    if problem:
        raise FileExistsError(problem)
    if resume and out_dir and (out_dir / "last.pt").exists():
        path = out_dir / "last.pt"
        state = read_run_state(path, run.device)  # a hostile file is refused
        check_kept_epochs(out_dir, state)
        check_world(state, run.world, path)
        start = (state["epoch"], state.get("batch", 0), state.get("noise_rng"))
        run.log = state["log"]
        # settings and data first: another network's weights would fail in load_state_dict
        log_resumed_config(run.log, config, TrainConfig(surrogate=config.surrogate), path,
                           *start[:2])
        check_same_data(run.log.get("provenance"), provenance, path)
        run.net.load_state_dict(state["state_dict"])
        run.opt.load_state_dict(state["optimizer"])
        run.t_start -= run.log.get("wall_s", 0.0)
    elif config.init:
        load_init_weights(run.net, config.surrogate, config.init, run.device)
    if provenance is not None:
        run.log.setdefault("provenance", provenance)  # a resumed run keeps what it began with
    return start


def _data(run, dataset):
    """The loader of this process's shard (and the DDP wrapper when there are several)."""
    config = run.config
    if run.world > 1:
        run.wrapped = torch.nn.parallel.DistributedDataParallel(run.net)
        run.sampler = DistributedSampler(dataset, run.world, run.rank, shuffle=True,
                                         seed=config.seed)
    run.order = torch.Generator().manual_seed(config.seed)
    shard = len(run.sampler) if run.sampler is not None else len(dataset)  # this process's pairs
    if not shard:
        raise ValueError("train: the dataset has no pairs")
    run.loader = DataLoader(dataset, batch_size=config.batch_size, shuffle=run.sampler is None,
                            sampler=run.sampler, collate_fn=collate,
                            drop_last=shard > config.batch_size, num_workers=config.num_workers,
                            generator=run.order)


def _epoch(run, dataset, epoch, skip):
    """One epoch (its first ``skip`` batches done before a resume); returns ``(done, stop)``:
    where a resume would go on, and whether the time budget ran out."""
    config = run.config
    for obj in (run.sampler, dataset):  # fresh shuffles and augmentation draws per epoch
        if hasattr(obj, "set_epoch"):
            obj.set_epoch(epoch)
    run.order.manual_seed(config.seed * 100_003 + epoch)  # an epoch's order: (seed, epoch) alone
    run.net.train()
    schedule, share = config.diffusion.train_schedule(), config.share_models and run.world == 1
    total, count, t0, stop, i = 0.0, 0, time.perf_counter(), False, -1

    def entry(complete):
        seconds = time.perf_counter() - t0
        return {"epoch": epoch + 1, "loss": total / count, "pairs": count, "seconds": seconds,
                "pairs_per_s": count / max(seconds, 1e-9), "complete": complete}

    bar = tqdm(run.loader, desc=f"epoch {epoch + 1}/{config.epochs}",
               disable=not run.progress or run.rank, leave=False)
    for i, batch in enumerate(bar):
        if i < skip:  # done before the resumed mid-epoch save
            continue
        batch = {k: v.to(run.device) for k, v in batch.items()}
        X_t, target = training_inputs(batch, config, schedule, run.gen)
        loss = _loss(run.net, run.wrapped, batch, X_t, target, config, share)  # Eq. 13
        value = loss.item()  # one device sync per batch, for the check, the sum and the bar
        if not math.isfinite(value):
            raise FloatingPointError(
                f"the loss became {value} at epoch {epoch + 1}, batch {i + 1}: training "
                f"diverged (lr {config.lr}; try a lower --lr); the last run state saved "
                "before it is kept" + (f" in {run.out_dir}" if run.out_dir else ""))
        run.opt.zero_grad(set_to_none=True)
        loss.backward()
        run.opt.step()
        total, count = total + value * len(X_t), count + len(X_t)
        bar.set_postfix(loss=f"{value:.4f}", pairs_per_s=f"{count / (time.perf_counter() - t0):.1f}")
        if _time_is_up(config, run.t_start, run.world, run.device):
            stop = True
            break
        if config.checkpoint_minutes and time.perf_counter() - run.t_saved > 60 * config.checkpoint_minutes:
            run.save(epoch, i + 1, part=entry(complete=False))
    complete = not stop or i + 1 == len(run.loader)  # a stop after the last batch ends the epoch
    done = (epoch + 1, 0) if complete else (epoch, i + 1)  # a stop resumes at the next batch
    if count:  # a resume after the epoch's last batch has no batches left to log
        run.log["epochs"].append(entry(complete))
    run.save(*done)
    if run.rank == 0 and run.out_dir and config.keep_epochs and complete:
        copy_atomic(run.out_dir / "last.pt", run.out_dir / f"epoch{epoch + 1:03d}.pt")
    return done, stop


def train_config(stored):
    """The :class:`TrainConfig` of a run's stored config dict (its ``log["config"]``; fields a
    later minireg dropped are ignored)."""
    known = {f.name for f in fields(TrainConfig)}
    kwargs = {k: v for k, v in stored.items() if k in known}
    return TrainConfig(**kwargs)
