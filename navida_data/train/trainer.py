"""``train``: L = L_VLN (+ L_IDS) on a dataset's shards, checkpointed, resumable and continuable.

Determinism: the process runs torch with one thread (``torch.set_num_threads(1)``; ``--threads N`` for N, the
run then deterministic for that N) and
``torch.use_deterministic_algorithms(True)``; weights are initialised from ``torch.manual_seed(seed)``
and each step's batch is a pure function of ``(seed, step)`` (:meth:`TrainingData.batch`). A
checkpoint holds the weights (the latest and the best by validation loss), Adam's state, the step,
the learning-rate state, the losses so far and both vocabularies, and is written atomically
(temporary file, fsync, rename) every ``checkpoint_every`` steps and at the end, so a run killed at
any point resumes from its last checkpoint to the same weights, bit for bit, as a run that was never
interrupted. A later run with a larger ``--steps`` (and otherwise the same config) continues it.

Batches: ``vln`` draws ``batch_size`` VLN samples per step; ``vln+ids`` draws
``round(batch_size * ids_ratio)`` IDS triplets and the rest VLN samples, so both objectives see the
same number of samples per step, and the loss is the mean token cross-entropy over the batch, the
decoder's first token (forward / turn / stop) weighted for class balance
(:func:`navida_data.train.model.first_token_weights`).

Schedule: the learning rate rises linearly over ``warmup_steps``, then is halved whenever the
validation loss (VLN samples of the held-out training episodes, and their IDS triplets with ``val_ids``;
unweighted token cross-entropy,
every ``eval_every`` steps) has not improved for ``lr_patience`` evaluations; training stops early
after ``patience`` evaluations without improvement. Evaluation uses the best weights.
"""

from __future__ import annotations

import copy
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from navida_data import __version__
from navida_data.errors import ConfigError, DatasetError
from navida_data.storage.shards import write_bytes_atomic
from navida_data.train.config import Schedule, TrainConfig
from navida_data.train.data import TrainingData, default_cache_dir, model_decode
from navida_data.train.model import (
    NavModel,
    Vocab,
    action_tokens_of,
    build_action_vocab,
    build_word_vocab,
    collate,
    first_token_weights,
)

CHECKPOINT_FORMAT = "navida-data-checkpoint/2"
VAL_BATCH = 64
VAL_MAX_SAMPLES = 512


def set_determinism(threads: int = 1) -> None:
    """``threads`` CPU threads (one by default) and deterministic kernels, for the whole process."""
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)


@dataclass
class Checkpoint:
    """A trained (or training) model with everything needed to use, resume or continue it.

    ``val_losses``: (step, validation loss) per evaluation; ``best``: the weights of the lowest one
    (None before the first evaluation, or without held-out episodes); ``bad_evals``: evaluations since
    it; ``decays``: learning-rate halvings so far; ``stopped_early``: training ended by ``patience``;
    ``timing``: seconds spent on batches (``data``), optimiser steps (``step``) and validation (``val``)."""

    config: TrainConfig
    dataset: str
    words: Vocab
    actions: Vocab
    model: NavModel
    optimizer: torch.optim.Optimizer | None
    step: int
    losses: list[float]
    episodes: tuple[str, ...]
    seconds: float
    val_losses: list[tuple[int, float]] = field(default_factory=list)
    best: dict[str, torch.Tensor] | None = None
    best_step: int = 0
    bad_evals: int = 0
    decays: int = 0
    stopped_early: bool = False
    timing: dict[str, float] = field(default_factory=lambda: {"data": 0.0, "step": 0.0, "val": 0.0})

    def save(self, path: Path) -> None:
        if self.optimizer is None:
            raise ValueError(f"{path}: a checkpoint loaded without its optimiser state cannot be saved")
        buf = io.BytesIO()
        torch.save({
            "format": CHECKPOINT_FORMAT, "package_version": __version__, "config": self.config.to_dict(),
            "dataset": self.dataset, "words": self.words.tokens, "actions": self.actions.tokens,
            "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(), "step": self.step,
            "losses": self.losses, "episodes": list(self.episodes), "seconds": self.seconds,
            "val_losses": [list(v) for v in self.val_losses], "best": self.best, "best_step": self.best_step,
            "bad_evals": self.bad_evals, "decays": self.decays, "stopped_early": self.stopped_early,
            "timing": self.timing,
        }, buf)
        write_bytes_atomic(path, buf.getvalue())

    def use_best(self) -> Checkpoint:
        """This checkpoint with its best weights loaded into the model (for evaluation)."""
        if self.best is not None:
            self.model.load_state_dict(self.best)
        return self


def _new(cfg: TrainConfig, words: Vocab, actions: Vocab) -> tuple[NavModel, torch.optim.Optimizer]:
    torch.manual_seed(cfg.seed)
    model = NavModel(cfg.model, len(words), len(actions))
    return model, torch.optim.Adam(model.parameters(), lr=cfg.lr)


def load_checkpoint(path: Path, best: bool = False, optimizer: bool = True) -> Checkpoint:
    """Read a checkpoint written by :func:`train` (with its best weights in the model if ``best``); a
    clear error for anything else. ``optimizer=False``: without Adam's state (for evaluation: making the
    optimiser imports torch's compiler stack, seconds of start-up); such a checkpoint cannot be saved."""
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
    opt: torch.optim.Optimizer | None = None
    if optimizer:
        model, opt = _new(cfg, words, actions)
        opt.load_state_dict(d["optimizer"])
    else:
        torch.manual_seed(cfg.seed)
        model = NavModel(cfg.model, len(words), len(actions))
    model.load_state_dict(d["model"])
    ck = Checkpoint(cfg, d["dataset"], words, actions, model, opt, int(d["step"]), list(d["losses"]),
                    tuple(d["episodes"]), float(d["seconds"]), [(int(s), float(v)) for s, v in d["val_losses"]],
                    d["best"], int(d["best_step"]), int(d["bad_evals"]), int(d["decays"]), bool(d["stopped_early"]),
                    {k: float(v) for k, v in d["timing"].items()})
    return ck.use_best() if best else ck


StepCallback = Callable[[int, float], None]


def _resume(out: Path, cfg: TrainConfig, root: Path, say: Callable[[str], None]) -> Checkpoint | None:
    """The checkpoint at ``out`` to go on from (its config updated to ``cfg``), or None to start afresh."""
    if not out.exists():
        return None
    ck = load_checkpoint(out)
    if not ck.config.same_run(cfg):
        raise ConfigError(f"{out}: holds a run with another config ({_diff(ck.config, cfg)}); choose another "
                          f"--out, or delete {out} to start again")
    if ck.dataset != str(root.resolve()):
        raise ConfigError(f"{out}: was trained on {ck.dataset}, not {root.resolve()}; choose another --out")
    if ck.step < cfg.steps and not ck.stopped_early:
        say(f"resuming {out} at step {ck.step}" + (f" (continuing to {cfg.steps} steps)"
                                                    if cfg.steps > ck.config.steps else ""))
    ck.config = cfg
    return ck


class _Validation:
    """The validation loss: VLN samples of the held-out episodes (the first ``VAL_MAX_SAMPLES``), and with
    ``TrainConfig.val_ids`` their IDS triplets too (as many at most), batched once; the mean token loss of all."""

    def __init__(self, data: TrainingData, ck: Checkpoint) -> None:
        self.batches = []
        for task in data.tasks:
            items = data.items[task][:VAL_MAX_SAMPLES]
            self.batches += [collate([data.example(it) for it in items[i:i + VAL_BATCH]], ck.words, ck.actions,
                                     ck.config.model) for i in range(0, len(items), VAL_BATCH)]

    @torch.no_grad()
    def loss(self, model: NavModel) -> float:
        model.eval()
        weight = model.first_token_weight.clone()
        model.first_token_weight.fill_(1.0)          # unweighted: comparable across class-balance settings
        num = den = 0.0
        for b in self.batches:
            n, d = model.token_losses(b)
            num, den = num + float(n.sum()), den + float(d.sum())
        model.first_token_weight.copy_(weight)
        model.train()
        return num / max(den, 1e-9)


def _after_validation(ck: Checkpoint, value: float) -> None:
    """Record a validation loss: keep the best weights, count evaluations without improvement, halve the
    learning rate every ``lr_patience`` of them, stop after ``patience``."""
    cfg = ck.config
    ck.val_losses.append((ck.step, value))
    if ck.best is None or value < min(v for _, v in ck.val_losses[:-1]) - 1e-4:
        ck.best, ck.best_step, ck.bad_evals = copy.deepcopy(ck.model.state_dict()), ck.step, 0
        return
    ck.bad_evals += 1
    if cfg.schedule == Schedule.plateau and ck.bad_evals % cfg.lr_patience == 0:
        ck.decays += 1
    if cfg.patience and ck.bad_evals >= cfg.patience:
        ck.stopped_early = True


def learning_rate(cfg: TrainConfig, step: int, decays: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based): linear warm-up, then halved per decay
    (``plateau``) or along a half cosine to zero at ``cfg.steps`` (``cosine``)."""
    warm = min(1.0, (step + 1) / cfg.warmup_steps) if cfg.warmup_steps else 1.0
    if cfg.schedule == Schedule.cosine:
        span = max(1, cfg.steps - cfg.warmup_steps)
        done = min(1.0, max(0.0, (step - cfg.warmup_steps) / span))
        return cfg.lr * warm * 0.5 * (1.0 + math.cos(math.pi * done))
    return cfg.lr * warm * 0.5 ** decays


def _start(data: TrainingData, root: Path, cfg: TrainConfig) -> Checkpoint:
    words = build_word_vocab(it.instruction or "" for items in data.items.values() for it in items)
    actions = build_action_vocab(it.target_text for items in data.items.values() for it in items)
    model, opt = _new(cfg, words, actions)
    if cfg.class_balance > 0:
        firsts = [actions.index[action_tokens_of(it.target_text)[0]] for items in data.items.values() for it in items]
        model.first_token_weight.copy_(first_token_weights(firsts, len(actions), cfg.class_balance))
    return Checkpoint(cfg, str(root.resolve()), words, actions, model, opt, 0, [], data.episodes, 0.0)


def train(root: Path, out: Path, cfg: TrainConfig, on_start: Callable[[int], None] | None = None,
          on_step: StepCallback | None = None, log: Callable[[str], None] | None = None,
          cache_dir: Path | None | str = "default") -> Checkpoint:
    """Train on ``root`` into checkpoint ``out``; resume from ``out`` when it holds an unfinished run of
    the same config (or continue it to a larger ``cfg.steps``). ``on_start(first_step)`` and
    ``on_step(step, loss)`` report progress; ``cache_dir``: where decoded frames are cached (None: no cache)."""
    set_determinism(cfg.threads)
    root = Path(root)
    say = log or (lambda _m: None)
    ck = _resume(out, cfg, root, say)
    if ck is not None and (ck.step >= cfg.steps or ck.stopped_early):
        say(f"{out}: already trained for {ck.step} steps" + (" (stopped early)" if ck.stopped_early else ""))
        return ck
    cache = default_cache_dir() if cache_dir == "default" else (Path(cache_dir) if cache_dir else None)
    decode = model_decode(cfg.model, cfg.interpolation)
    data = TrainingData(root, cfg.tasks, decode, cfg.split, cfg.train_episodes, cfg.holdout, cache_dir=cache,
                        targets=cfg.targets, workers=cfg.threads)
    held = data.holdout
    if ck is None:
        ck = _start(data, root, cfg)
    elif ck.episodes != data.episodes:
        raise DatasetError(f"{root}: its training episodes changed since {out} was written; choose another --out")
    val = None
    if held:
        tasks = cfg.tasks if cfg.val_ids else ("vln",)
        val = _Validation(TrainingData(root, tasks, decode, cfg.split, None, cfg.holdout, True, cache,
                                       cfg.targets), ck)
    say(f"{len(data.episodes)} training episodes ({held} more held out): "
        + ", ".join(f"{n} {t}" for t, n in data.counts().items()) + f" samples, {data.num_frames} frames")
    if on_start:
        on_start(ck.step)
    _loop(ck, data, val, out, on_step)
    return ck


def _loop(ck: Checkpoint, data: TrainingData, val: _Validation | None, out: Path,
          on_step: StepCallback | None) -> None:
    cfg = ck.config
    model, opt = ck.model, ck.optimizer
    assert opt is not None, "a checkpoint loaded with its optimiser"
    model.train()
    counts = cfg.counts()
    t0, base = time.monotonic(), ck.seconds
    while ck.step < cfg.steps and not ck.stopped_early:
        t = time.perf_counter()
        batch = collate(data.batch(cfg.seed, ck.step, counts), ck.words, ck.actions, cfg.model)
        t1 = time.perf_counter()
        for g in opt.param_groups:
            g["lr"] = learning_rate(cfg, ck.step, ck.decays)
        loss = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        ck.step += 1
        value = loss.item()
        ck.losses.append(value)
        t2 = time.perf_counter()
        ck.timing["data"] += t1 - t
        ck.timing["step"] += t2 - t1
        if val is not None and ck.step % cfg.eval_every == 0:
            _after_validation(ck, val.loss(model))
            ck.timing["val"] += time.perf_counter() - t2
        if on_step:
            on_step(ck.step, value)
        if ck.step % cfg.checkpoint_every == 0 or ck.step == cfg.steps or ck.stopped_early:
            ck.seconds = base + time.monotonic() - t0
            ck.save(out)


def _diff(a: TrainConfig, b: TrainConfig) -> str:
    da, db = a.to_dict(), b.to_dict()
    return ", ".join(f"{k}: {da[k]!r} there, {db[k]!r} now" for k in da if da[k] != db[k] and k not in a.RESUMABLE)


def timing_summary(ck: Checkpoint) -> dict[str, Any]:
    """Steps/s and samples/s of the optimiser loop, and where its time went."""
    t = ck.timing
    total = sum(t.values()) or 1e-9
    steps = max(ck.step, 1)
    return {"steps_per_s": steps / max(t["data"] + t["step"], 1e-9),
            "samples_per_s": steps * ck.config.batch_size / max(t["data"] + t["step"], 1e-9),
            "share": {k: v / total for k, v in t.items()}}
