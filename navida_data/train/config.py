"""The training and model configs (no torch here: the CLI parses them without importing it)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any

from navida_data.errors import ConfigError


@dataclass(frozen=True)
class ModelConfig:
    """image_w x image_h: the model's input size (pixels); dim: width of every hidden state;
    word_dim: embedding size of words and action tokens; max_views: views per sample at most
    (8 history + current); max_target_tokens: decoding length limit, ``<eos>`` included."""

    image_w: int = 96
    image_h: int = 80
    dim: int = 128
    word_dim: int = 64
    max_views: int = 9
    max_target_tokens: int = 16

    def __post_init__(self) -> None:
        if self.image_w < 16 or self.image_h < 16 or self.image_w % 16 or self.image_h % 16:
            raise ConfigError(f"image size must be multiples of 16 (>= 16), got {self.image_w}x{self.image_h}")
        if min(self.dim, self.word_dim, self.max_views, self.max_target_tokens) < 1:
            raise ConfigError("model sizes must be positive")


class Objective(StrEnum):
    vln = "vln"
    vln_ids = "vln+ids"


@dataclass(frozen=True)
class TrainConfig:
    """objective: ``vln`` or ``vln+ids``; steps: optimiser steps in all; batch_size: samples per step;
    ids_ratio: share of IDS triplets in a ``vln+ids`` batch; lr: Adam's learning rate; seed: weights
    and batches; checkpoint_every: steps between checkpoints; train_episodes: use only the first N
    training episodes (by id), None for all; split: the split trained on; interpolation: the resize
    filter of the images; model: the network's sizes (its image size is the training image size)."""

    objective: Objective = Objective.vln_ids
    steps: int = 200
    batch_size: int = 16
    ids_ratio: float = 0.5
    lr: float = 1e-3
    seed: int = 0
    checkpoint_every: int = 50
    train_episodes: int | None = None
    split: str = "train"
    interpolation: str = "area"
    model: ModelConfig = field(default_factory=ModelConfig)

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
        if self.checkpoint_every < 1:
            raise ConfigError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if self.train_episodes is not None and self.train_episodes < 1:
            raise ConfigError(f"--train-episodes must be >= 1, got {self.train_episodes}")

    @property
    def tasks(self) -> tuple[str, ...]:
        return ("vln",) if self.objective == Objective.vln else ("vln", "ids")

    def counts(self) -> dict[str, int]:
        if self.objective == Objective.vln:
            return {"vln": self.batch_size}
        n_ids = min(self.batch_size - 1, max(1, round(self.batch_size * self.ids_ratio)))
        return {"vln": self.batch_size - n_ids, "ids": n_ids}

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["objective"] = self.objective.value
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        d = dict(d)
        d["objective"] = Objective(d["objective"])
        d["model"] = ModelConfig(**d["model"])
        return cls(**d)
