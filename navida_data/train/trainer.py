"""``train``: L = L_VLN (+ L_IDS) on a dataset's shards, checkpointed and resumable.

Determinism: the process runs torch with one thread (``torch.set_num_threads(1)``) and
``torch.use_deterministic_algorithms(True)``; weights are initialised from ``torch.manual_seed(seed)``
and each step's batch is a pure function of ``(seed, step)`` (:meth:`TrainingData.batch`). A
checkpoint holds the weights, Adam's state, the step, the losses so far and both vocabularies, and is
written atomically (temporary file, fsync, rename) every ``checkpoint_every`` steps and at the end, so
a run killed at any point resumes from its last checkpoint to the same weights, bit for bit, as a run
that was never interrupted.

Batches: ``vln`` draws ``batch_size`` VLN samples per step; ``vln+ids`` draws
``round(batch_size * ids_ratio)`` IDS triplets and the rest VLN samples, so both objectives see the
same number of samples per step, and the loss is the mean token cross-entropy over the batch.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from navida_data import __version__
from navida_data.errors import ConfigError, DatasetError
from navida_data.storage.shards import write_bytes_atomic
from navida_data.train.config import TrainConfig
from navida_data.train.data import TrainingData, model_decode
from navida_data.train.model import NavModel, Vocab, build_action_vocab, build_word_vocab, collate

CHECKPOINT_FORMAT = "navida-data-checkpoint/1"


def set_determinism() -> None:
    """One CPU thread and deterministic kernels, for the whole process."""
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)


@dataclass
class Checkpoint:
    """A trained (or training) model with everything needed to use or resume it."""

    config: TrainConfig
    dataset: str
    words: Vocab
    actions: Vocab
    model: NavModel
    optimizer: torch.optim.Optimizer
    step: int
    losses: list[float]
    episodes: tuple[str, ...]
    seconds: float

    def save(self, path: Path) -> None:
        buf = io.BytesIO()
        torch.save({
            "format": CHECKPOINT_FORMAT, "package_version": __version__, "config": self.config.to_dict(),
            "dataset": self.dataset, "words": self.words.tokens, "actions": self.actions.tokens,
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(), "step": self.step,
            "losses": self.losses, "episodes": list(self.episodes), "seconds": self.seconds,
        }, buf)
        write_bytes_atomic(path, buf.getvalue())


def _new(cfg: TrainConfig, words: Vocab, actions: Vocab) -> tuple[NavModel, torch.optim.Optimizer]:
    torch.manual_seed(cfg.seed)
    model = NavModel(cfg.model, len(words), len(actions))
    return model, torch.optim.Adam(model.parameters(), lr=cfg.lr)


def load_checkpoint(path: Path) -> Checkpoint:
    """Read a checkpoint written by :func:`train`; a clear error for anything else."""
    try:
        d = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as e:  # torch raises many kinds on a file that is not a checkpoint; its messages run long
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise DatasetError(f"{path}: not a navida-data checkpoint ({type(e).__name__}: {first[:120]})") from e
    if not isinstance(d, dict) or d.get("format") != CHECKPOINT_FORMAT:
        found = d.get("format") if isinstance(d, dict) else None
        raise DatasetError(f"{path}: not a navida-data checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT})")
    cfg = TrainConfig.from_dict(d["config"])
    words, actions = Vocab(d["words"]), Vocab(d["actions"])
    model, opt = _new(cfg, words, actions)
    model.load_state_dict(d["model"])
    opt.load_state_dict(d["optimizer"])
    return Checkpoint(cfg, d["dataset"], words, actions, model, opt, int(d["step"]), list(d["losses"]),
                      tuple(d["episodes"]), float(d["seconds"]))


StepCallback = Callable[[int, float], None]


def train(root: Path, out: Path, cfg: TrainConfig, on_start: Callable[[int], None] | None = None,
          on_step: StepCallback | None = None, log: Callable[[str], None] | None = None) -> Checkpoint:
    """Train on ``root`` into checkpoint ``out``; resume from ``out`` when it holds an unfinished run of
    the same config. ``on_start(first_step)`` and ``on_step(step, loss)`` report progress."""
    set_determinism()
    root = Path(root)
    say = log or (lambda _m: None)
    if out.exists():
        ck = load_checkpoint(out)
        if ck.config != cfg:
            raise ConfigError(f"{out}: holds a run with another config ({_diff(ck.config, cfg)}); choose another "
                              f"--out, or delete {out} to start again")
        if ck.dataset != str(root.resolve()):
            raise ConfigError(f"{out}: was trained on {ck.dataset}, not {root.resolve()}; choose another --out")
        if ck.step >= cfg.steps:
            say(f"{out}: already trained for {ck.step} steps")
            return ck
        say(f"resuming {out} at step {ck.step}")
    else:
        ck = None
    data = TrainingData(root, cfg.tasks, model_decode(cfg.model, cfg.interpolation), cfg.split, cfg.train_episodes)
    if ck is None:
        words = build_word_vocab(it.instruction or "" for it in data.items["vln"])
        actions = build_action_vocab(it.target_text for items in data.items.values() for it in items)
        model, opt = _new(cfg, words, actions)
        ck = Checkpoint(cfg, str(root.resolve()), words, actions, model, opt, 0, [], data.episodes, 0.0)
    elif ck.episodes != data.episodes:
        raise DatasetError(f"{root}: its training episodes changed since {out} was written; choose another --out")
    say(f"{len(data.episodes)} training episodes: " + ", ".join(f"{n} {t}" for t, n in data.counts().items())
        + f" samples, {len(data.frames)} frames")
    if on_start:
        on_start(ck.step)
    model, opt = ck.model, ck.optimizer
    model.train()
    counts = cfg.counts()
    t0 = time.monotonic()
    base = ck.seconds
    while ck.step < cfg.steps:
        batch = collate(data.batch(cfg.seed, ck.step, counts), ck.words, ck.actions, cfg.model)
        loss = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ck.step += 1
        value = loss.item()
        ck.losses.append(value)
        if on_step:
            on_step(ck.step, value)
        if ck.step % cfg.checkpoint_every == 0 or ck.step == cfg.steps:
            ck.seconds = base + time.monotonic() - t0
            ck.save(out)
    return ck


def _diff(a: TrainConfig, b: TrainConfig) -> str:
    da, db = a.to_dict(), b.to_dict()
    return ", ".join(f"{k}: {da[k]!r} there, {db[k]!r} now" for k in da if da[k] != db[k])
