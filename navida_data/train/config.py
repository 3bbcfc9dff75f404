"""The training and model configs (no torch here: the CLI parses them without importing it)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any

from navida_data.errors import ConfigError

TEXT_ENCODERS = ("gru", "attention")
TEXT_LAYERS = 2


@dataclass(frozen=True)
class ModelConfig:
    """image_w x image_h: the model's input size (pixels); dim: width of every hidden state;
    word_dim: embedding size of words and action tokens; max_views: views per sample at most
    (8 history + current); max_target_tokens: decoding length limit, ``<eos>`` included; history_grad:
    whether the CNN's gradient flows through the history views too (twice the cost); ids_pair: IDS
    samples also pass a second CNN that sees the current and the goal view stacked channel-wise (early
    fusion: the relative pose from pixel differences), its feature added to the fused context; ids_corr: IDS
    samples also pass a cost volume of the shared CNN's stride-4 maps of the two views
    (:class:`navida_data.train.model.CorrEncoder`), its feature added to the fused context; corr_dx: the cost
    volume's column offsets either side (8: about 45 degrees of turn at 64 px); corr_raw: the volume's encoder
    also sees both views' pixels average-pooled to its map size (the distance shading that the CNN's group
    normalisation removes); text_encoder: the instruction encoder, ``gru`` (a bidirectional GRU over the
    padded words) or ``attention`` (:data:`TEXT_LAYERS` pre-norm transformer layers over the words, with
    learned positions and a padding mask: no recurrence, so a cheaper step, and an instruction's encoding
    does not depend on the padding of the batch it is in, as the GRU's backward direction does)."""

    image_w: int = 64
    image_h: int = 48
    dim: int = 128
    word_dim: int = 64
    max_views: int = 9
    max_target_tokens: int = 16
    history_grad: bool = False
    ids_pair: bool = False
    ids_corr: bool = False
    corr_dx: int = 8
    corr_raw: bool = False
    text_encoder: str = "gru"

    def __post_init__(self) -> None:
        if self.text_encoder not in TEXT_ENCODERS:
            raise ConfigError(f"--text-encoder must be one of {', '.join(TEXT_ENCODERS)}, got {self.text_encoder!r}")
        if self.image_w < 16 or self.image_h < 16 or self.image_w % 16 or self.image_h % 16:
            raise ConfigError(f"image size must be multiples of 16 (>= 16), got {self.image_w}x{self.image_h}")
        if min(self.dim, self.word_dim, self.max_views, self.max_target_tokens) < 1:
            raise ConfigError("model sizes must be positive")
        if not 1 <= self.corr_dx < self.image_w // 4:
            raise ConfigError(f"--corr-dx must be in 1..{self.image_w // 4 - 1} (columns of the stride-4 map either "
                              f"side), got {self.corr_dx}")
        if self.dim % 2:
            raise ConfigError(f"--dim must be even (the instruction encoder is a bidirectional GRU of dim / 2 a "
                              f"direction), got {self.dim}")
        if self.text_encoder == "attention" and self.dim % 4:
            raise ConfigError(f"--dim must be a multiple of 4 with --text-encoder attention (4 heads), got {self.dim}")


class Objective(StrEnum):
    vln = "vln"
    vln_ids = "vln+ids"


class Schedule(StrEnum):
    """``plateau``: halve the learning rate when the validation loss stalls; ``cosine``: decay it along a
    half cosine from the end of the warm-up to zero at ``steps``."""

    plateau = "plateau"
    cosine = "cosine"


class Targets(StrEnum):
    """What the decoder learns to emit. ``release``: the sample's target text as built (NaVIDA's, byte for
    byte); ``canonical``: the same atomic actions written with the fewest sub-actions (consecutive equal
    actions merged up to 75 cm / 45 degrees), so that the random HPAC split of the release's text is not a
    second thing to learn. The shards are never changed; an MCQ answer (a letter) is kept as it is."""

    release = "release"
    canonical = "canonical"


@dataclass(frozen=True)
class TrainConfig:
    """objective: ``vln`` or ``vln+ids``; steps: optimiser steps at most; batch_size: samples per step;
    ids_ratio: share of IDS triplets in a ``vln+ids`` batch; lr: Adam's peak learning rate, reached
    linearly over ``warmup_steps`` and halved whenever the validation loss has not improved for
    ``lr_patience`` evaluations; eval_every: steps between validation-loss evaluations (on the VLN
    samples of ``holdout`` training-split episodes, never trained on; at most a fifth of the split's
    episodes); patience: evaluations without improvement before training stops early (0: never; the
    checkpoint keeps the best weights either way); class_balance: power of the first-token class
    weights (0: no balance); seed: weights and batches; checkpoint_every: steps between checkpoints;
    train_episodes: use only the first N training episodes (by id, after the held-out ones), None for
    all; split: the split trained on; interpolation: the resize filter of the images; model: the
    network's sizes (its image size is the training image size); ids_config: the IDS sample config of
    ``vln+ids`` (``ids``, or a variant such as ``ids_noised`` or ``ids_mcq``); schedule: :class:`Schedule`
    (with ``cosine``, a continued run with a larger ``steps`` stretches the remaining decay); targets:
    :class:`Targets`; threads: torch's CPU threads (1 by default; a run is deterministic for a given number of
    threads, and its weights depend on that number, so it is part of the run's config)."""

    objective: Objective = Objective.vln_ids
    steps: int = 3000
    batch_size: int = 32
    ids_ratio: float = 0.5
    lr: float = 1e-3
    warmup_steps: int = 100
    eval_every: int = 100
    holdout: int = 20
    patience: int = 6
    lr_patience: int = 2
    class_balance: float = 0.5
    seed: int = 0
    checkpoint_every: int = 100
    train_episodes: int | None = None
    split: str = "train"
    interpolation: str = "area"
    ids_config: str = "ids"
    schedule: Schedule = Schedule.plateau
    targets: Targets = Targets.release
    model: ModelConfig = field(default_factory=ModelConfig)
    threads: int = 1
    val_ids: bool = False

    RESUMABLE = ("steps", "checkpoint_every")
    """Fields a later run may change and still continue the checkpoint (``--steps`` larger: train on)."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ConfigError(f"--steps must be >= 1, got {self.steps}")
        if self.batch_size < 1:
            raise ConfigError(f"--batch-size must be >= 1, got {self.batch_size}")
        if not 0 < self.ids_ratio < 1:
            raise ConfigError(f"--ids-ratio must be in (0, 1), got {self.ids_ratio}")
        if self.objective == Objective.vln_ids and self.batch_size < 2:
            raise ConfigError("vln+ids needs --batch-size >= 2 (one VLN and one IDS sample at least)")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ConfigError(f"--lr must be a positive number, got {self.lr}")
        if min(self.checkpoint_every, self.eval_every, self.lr_patience) < 1:
            raise ConfigError("--checkpoint-every, --eval-every and --lr-patience must be >= 1")
        if min(self.warmup_steps, self.holdout, self.patience) < 0:
            raise ConfigError("--warmup-steps, --holdout and --patience must be >= 0")
        if not (0 <= self.class_balance <= 1):
            raise ConfigError(f"--class-balance must be in [0, 1], got {self.class_balance}")
        if not self.ids_config.startswith("ids"):
            raise ConfigError(f"--ids-config must name an IDS config (ids, ids_noised, ids_mcq, ...), got "
                              f"{self.ids_config!r}")
        if self.threads < 1:
            raise ConfigError(f"--threads must be >= 1, got {self.threads}")
        if self.train_episodes is not None and self.train_episodes < 1:
            raise ConfigError(f"--train-episodes must be >= 1, got {self.train_episodes}")

    def same_run(self, other: TrainConfig) -> bool:
        """Whether ``other`` only changes what a continued run may change (:attr:`RESUMABLE`)."""
        a, b = self.to_dict(), other.to_dict()
        return all(a[k] == b[k] for k in a if k not in self.RESUMABLE)

    @property
    def tasks(self) -> tuple[str, ...]:
        """The sample configs trained on: ``vln``, and the IDS config for ``vln+ids``."""
        return ("vln",) if self.objective == Objective.vln else ("vln", self.ids_config)

    def counts(self) -> dict[str, int]:
        if self.objective == Objective.vln:
            return {"vln": self.batch_size}
        n_ids = min(self.batch_size - 1, max(1, round(self.batch_size * self.ids_ratio)))
        return {"vln": self.batch_size - n_ids, self.ids_config: n_ids}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["objective"] = self.objective.value
        d["schedule"] = self.schedule.value
        d["targets"] = self.targets.value
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["objective"] = Objective(d["objective"])
        d["schedule"] = Schedule(d.get("schedule", Schedule.plateau.value))   # checkpoints before the option
        d["targets"] = Targets(d.get("targets", Targets.release.value))
        d["model"] = ModelConfig(**d["model"])
        return cls(**d)
