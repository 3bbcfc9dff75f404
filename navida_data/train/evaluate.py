"""A checkpoint's model as a navigation policy (``eval-nav``), and inverse-dynamics scoring (``eval-ids``).

:class:`ModelPolicy` keeps the paper's history rule, as the VLN samples do
(:func:`navida_data.core.history.history_steps`: 8 of the views before the current one, both ends
kept), decodes every rendered view exactly as training decoded the stored frames (the public
reader's :func:`navida_data.reader.decode_image` at the model's size) and decodes greedily.
:func:`evaluate_ids` predicts the chunk of every IDS triplet of a split from its two views and
scores it with the paper's IDS score.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navida_data.core.actions import Pose, Units
from navida_data.core.grammar import RELEASE_EVAL_SEED, SubAction, parse, read_model_output
from navida_data.core.history import history_steps
from navida_data.errors import DatasetError, GrammarError
from navida_data.reader import Decode, Reader, decode_image
from navida_data.train.data import model_decode
from navida_data.train.env import NavEpisode
from navida_data.train.metrics import ids_score_of
from navida_data.train.model import BOS, EOS, Example, collate, ids_example, text_of_tokens, vln_example
from navida_data.train.trainer import Checkpoint, set_determinism


class ModelPolicy:
    """A checkpoint's model driving the agent: the paper's history rule, greedy decoding."""

    def __init__(self, ck: Checkpoint) -> None:
        set_determinism()
        self.ck = ck
        self.decode = model_decode(ck.config.model, ck.config.interpolation)
        ck.model.eval()

    def reset(self, episode: NavEpisode) -> None:
        self.episode = episode
        self.views: list[np.ndarray] = []
        self.feats: dict[int, torch.Tensor] = {}
        self.h_words: torch.Tensor | None = None

    def observe(self, view: bytes) -> None:
        self.views.append(decode_image(view, self.decode, f"episode {self.episode.key}: a rendered view"))

    @torch.no_grad()
    def _feature(self, i: int) -> torch.Tensor:
        """View ``i``'s CNN feature, encoded once per episode (the view may be history at many calls)."""
        if i not in self.feats:
            image = torch.from_numpy(self.views[i]).permute(2, 0, 1).unsqueeze(0).contiguous()
            self.feats[i] = self.ck.model.image(image)[0]
        return self.feats[i]

    def act(self, step: int) -> str:
        t = len(self.views) - 1
        steps = [*history_steps(t), t]
        hist = [self.views[i] for i in steps[:-1]]
        ex = vln_example(hist, self.views[t], self.episode.instruction, None, steps)
        ck = self.ck
        batch = collate([ex], ck.words, ck.actions, ck.config.model)
        if self.h_words is None:          # the instruction, encoded once per episode (no padding: one sample)
            with torch.no_grad():
                self.h_words = ck.model.encode_words(batch["words"])
        feats = torch.stack([self._feature(i) for i in steps]).unsqueeze(0)
        ids = ck.model.generate(batch, ck.actions.index[BOS], ck.actions.index[EOS], feats, self.h_words)
        return text_of_tokens(ck.actions.tokens[i] for i in ids[0])


def generate_texts(ck: Checkpoint, examples: Sequence[Example]) -> list[str]:
    batch = collate(examples, ck.words, ck.actions, ck.config.model)
    ids = ck.model.generate(batch, ck.actions.index[BOS], ck.actions.index[EOS])
    return [text_of_tokens(ck.actions.tokens[i] for i in seq) for seq in ids]


@dataclass(frozen=True)
class IDSResult:
    sample_id: str
    text: str
    target_text: str
    score: float
    parseable: bool
    random_draws: int

    def to_dict(self) -> dict[str, Any]:
        return {"sample_id": self.sample_id, "text": self.text, "target_text": self.target_text,
                "score": self.score, "parseable": self.parseable, "random_draws": self.random_draws}


def score_ids_text(text: str, target: Sequence[SubAction], units: Units, rng: random.Random) -> tuple[float, bool, int]:
    """(IDS score, strictly parseable, random fallbacks) of one predicted chunk: the text is read leniently
    (every sub-action executed), rolled out beside the target from the same pose. The score does not
    depend on that pose (distances and angle differences are invariant to where both start)."""
    try:
        parse(text, units)
        ok = True
    except GrammarError:
        ok = False
    reading = read_model_output(text, units, rng, max_subactions=max(1, len(text.split(", "))))
    return ids_score_of(Pose(0.0, 0.0, 0.0, 0.0), reading.subactions, target, units), ok, reading.random_draws


def evaluate_ids(root: Path, ck: Checkpoint, split: str = "val_unseen", max_samples: int | None = None,
                 batch_size: int = 64, on_batch: Callable[[int], None] | None = None,
                 ) -> tuple[dict[str, float], list[IDSResult]]:
    """The IDS score of ``ck``'s model on the IDS triplets of ``split``, and the share it wrote outside the grammar."""
    set_determinism()
    ck.model.eval()
    decode: Decode = model_decode(ck.config.model, ck.config.interpolation)
    rng = random.Random(RELEASE_EVAL_SEED)
    results: list[IDSResult] = []
    pending: list[dict[str, Any]] = []

    def flush() -> None:
        texts = generate_texts(ck, [ids_example(s["images"][0], s["images"][1]) for s in pending])
        for s, text in zip(pending, texts):
            units = Units(s["forward_m"], s["turn_deg"])
            target = [SubAction(int(t["action"]), int(t["count"])) for t in s["target"]]
            score, ok, draws = score_ids_text(text, target, units, rng)
            results.append(IDSResult(s["sample_id"], text, s["target_text"], score, ok, draws))
        if on_batch:
            on_batch(len(pending))
        pending.clear()

    reader = Reader(root)
    cols = ["split", "target", "target_text", "forward_m", "turn_deg"]
    for s in reader.iter_samples("ids", columns=cols):         # stored bytes: only this split's are decoded
        if s["split"] != split:
            continue
        if max_samples is not None and len(results) + len(pending) >= max_samples:
            break
        s["images"] = [decode_image(b, decode, f"{root}: an image of sample {s['sample_id']}") for b in s["images"]]
        pending.append(s)
        if len(pending) >= batch_size:
            flush()
    if pending:
        flush()
    if not results:
        raise DatasetError(f"{root}: no IDS samples of split {split!r}")
    summary = {"ids_score": float(np.mean([r.score for r in results])),
               "unparseable": float(np.mean([not r.parseable for r in results])),
               "random_draws": float(np.mean([r.random_draws > 0 for r in results])),
               "exact": float(np.mean([r.text == r.target_text for r in results])),
               "samples": float(len(results))}
    return summary, results
