"""The small reference model: one CNN for every image, a word-level instruction encoder, and a
decoder over the action-grammar tokens that VLN and IDS share (the paper's single action space).

- Images (history, current and goal views) go through the same CNN at ``ModelConfig.image_w`` x
  ``image_h`` (64x48 by default); each view gets a learned type (history / current / goal) and
  position embedding, an embedding of its episode step (how far into the episode the view was seen:
  the agent knows how many actions it has taken), and a GRU reads the views in order (the history
  encoder). Padded views are
  never encoded; history views pass the CNN without gradient unless ``ModelConfig.history_grad``
  (the CNN learns from current and goal views, and training costs about half).
- The instruction is lower-cased and split into words (:func:`words_of`); a vocabulary built from
  the training instructions (saved with the checkpoint) maps them to ids, unknown words to
  ``<unk>``; an embedding and a bidirectional GRU encode it, and the views' state attends over the
  words (what part of the instruction is next depends on what was seen). IDS samples have no
  instruction: their text is the single token ``<ids>``. With ``ModelConfig.ids_pair`` an IDS sample's
  current and goal views also pass a second CNN stacked channel-wise (early fusion), its feature part of
  the fused context (off by default).
- A GRU decoder, initialised from the fused context (views, instruction, task), emits the target
  text as grammar tokens (``forward``, ``75``, ``cm``, ``,``, ``turn``, ``left``, ...,
  ``stop``, ``<eos>``); the loss is cross-entropy on the target tokens only (padding ignored), the
  first token class-balanced (:func:`first_token_weights`: ``stop`` is rare but decides success).
  Greedy decoding gives text that the release evaluator's lenient reader then executes.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from navida_data.train.config import TEXT_LAYERS, ModelConfig

PAD, UNK, BOS, EOS = "<pad>", "<unk>", "<bos>", "<eos>"
IDS_TEXT = "<ids>"
TASKS = ("vln", "ids")
VIEW_HISTORY, VIEW_CURRENT, VIEW_GOAL = 0, 1, 2
MAX_STEP = 128
"""Views carry an embedding of their episode step (steps from MAX_STEP on share the last one)."""
MAX_WORDS = 256
"""``text_encoder = attention``: words carry an embedding of their position (from MAX_WORDS on, the last one)."""
TEXT_HEADS = 4
_WORD = re.compile(r"[a-z]+|\d+|[^\sa-z\d]")
_ACTION_TOKEN = re.compile(r"[a-z]+|\d+|,")


def words_of(text: str) -> list[str]:
    """Word-level tokens of an instruction: lower-cased words, numbers and punctuation marks."""
    return _WORD.findall(text.lower())


def action_tokens_of(text: str) -> list[str]:
    """Grammar tokens of an action text: ``forward 75 cm, stop`` -> forward 75 cm , stop."""
    return _ACTION_TOKEN.findall(text.lower())


def text_of_tokens(tokens: Iterable[str]) -> str:
    """Join grammar tokens back to text (``,`` sticks to the word before it)."""
    out = ""
    for t in tokens:
        out = out + t if t == "," or not out else out + " " + t
    return out


class Vocab:
    """An ordered token list; index 0 is ``<pad>``."""

    def __init__(self, tokens: Sequence[str]) -> None:
        if not tokens or tokens[0] != PAD:
            raise ValueError("a vocabulary starts with <pad>")
        self.tokens = list(tokens)
        self.index = {t: i for i, t in enumerate(self.tokens)}
        if len(self.index) != len(self.tokens):
            raise ValueError("duplicate tokens in a vocabulary")

    def __len__(self) -> int:
        return len(self.tokens)

    def ids(self, tokens: Iterable[str]) -> list[int]:
        unk = self.index.get(UNK)
        out = []
        for t in tokens:
            i = self.index.get(t, unk)
            if i is None:
                raise KeyError(f"token {t!r} is not in the vocabulary")
            out.append(i)
        return out


def build_word_vocab(instructions: Iterable[str], min_count: int = 1) -> Vocab:
    """Words of the training instructions, most frequent first (ties by the word), deterministic."""
    counts = Counter(w for text in instructions for w in words_of(text))
    words = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
    return Vocab([PAD, UNK, IDS_TEXT, *words])


def build_action_vocab(targets: Iterable[str]) -> Vocab:
    """Grammar tokens of the training targets (and the NaVIDA grammar at 25 cm / 15 deg)."""
    base = "forward 25 50 75 cm , turn left right 15 30 45 degree stop".split()
    seen = dict.fromkeys(base)
    for t in targets:
        seen.update(dict.fromkeys(action_tokens_of(t)))
    return Vocab([PAD, BOS, EOS, *seen])


class ImageEncoder(nn.Module):
    """Four stride-2 convolutions (16, 32, 64, 64 channels; the first 5x5, the rest 3x3), each followed by
    group normalisation and a ReLU, then a linear layer and a layer norm: (B, 3, H, W) uint8 -> (B, dim).
    About 3 M multiply-adds per 64x48 image, sized for a CPU.

    The normalisation matters: with PyTorch's default initialisation and no normalisation, four
    convolutions shrink the signal so much that at the start the features of different images differ by
    less than 0.1% of their size, and the decoder fits the action prior from the text alone (the constant
    policy the earlier model learnt); normalised, every image's features have unit scale from step 0."""

    def __init__(self, cfg: ModelConfig, channels: int = 3) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        chans = [channels, 16, 32, 64, 64]
        for i, (cin, cout) in enumerate(zip(chans, chans[1:])):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(cin, cout, k, stride=2, padding=k // 2), nn.GroupNorm(8, cout), nn.ReLU()]
        self.conv = nn.Sequential(*layers)
        self.proj = nn.Linear(64 * (cfg.image_h // 16) * (cfg.image_w // 16), cfg.dim)
        self.norm = nn.LayerNorm(cfg.dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.features(images)[0]

    def features(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The (B, dim) feature and the (B, 32, H / 4, W / 4) map after the second convolution."""
        x = (images.float() / 255.0 - 0.5) / 0.25
        mid = self.conv[:6](x)
        out = torch.relu(self.norm(self.proj(self.conv[6:](mid).flatten(1))))
        return out, mid


CORR_DX, CORR_DY = 8, 2
"""Displacements of the cost volume (``ModelConfig.ids_corr``), in columns and rows of the stride-4 map: at
64 px and a 90-degree field of view a column is about 5.6 degrees of turn, so +-8 covers +-45 degrees."""


def cost_volume(a: torch.Tensor, b: torch.Tensor, dx: int = CORR_DX, dy: int = CORR_DY) -> torch.Tensor:
    """(B, (2 dy + 1)(2 dx + 1), H, W): the correlation of ``a`` at each position with ``b`` displaced by every
    (row, column) offset up to (dy, dx), over channels and scaled by 1 / sqrt(C); ``b`` zero beyond its edge.

    Per row offset, one batched product of every column of ``a``'s rows with every column of ``b``'s
    (padded) rows, of which the band of the 2 dx + 1 column offsets is kept: a quarter of the time of one
    product and sum per offset (85 of them at the default offsets), forward and backward."""
    n, c, h, w = a.shape
    padded = nn.functional.pad(b, (dx, dx, dy, dy))            # (B, C, H + 2 dy, W + 2 dx)
    wp = w + 2 * dx
    rows = a.permute(0, 2, 3, 1)                                # (B, H, W, C)
    bands = []
    for i in range(2 * dy + 1):
        full = torch.matmul(rows, padded[:, :, i:i + h, :].permute(0, 2, 1, 3))   # (B, H, W, W + 2 dx)
        # a at column x with b at column x + j (padded), j = 0 .. 2 dx: the band above the diagonal
        bands.append(full.as_strided((n, h, w, 2 * dx + 1), (full.stride(0), full.stride(1), wp + 1, 1),
                                     full.storage_offset()))
    return torch.stack(bands, dim=3).flatten(3).permute(0, 3, 1, 2) / c ** 0.5


class CorrEncoder(nn.Module):
    """The IDS pair's motion feature from the shared CNN's stride-4 maps of the current and goal views: their
    cost volume (:func:`cost_volume`), the current map and the difference, two stride-2 convolutions, a
    linear layer and a layer norm -> (B, dim). A turn shifts the view sideways and a forward step expands it,
    which the volume shows directly, where the stacked-image CNN (``ids_pair``) must learn it from pixels."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.dx = cfg.corr_dx
        n = (2 * cfg.corr_dx + 1) * (2 * CORR_DY + 1) + 2 * 32 + (6 if cfg.corr_raw else 0)
        self.conv = nn.Sequential(nn.Conv2d(n, 64, 3, stride=2, padding=1), nn.GroupNorm(8, 64), nn.ReLU(),
                                  nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.GroupNorm(8, 64), nn.ReLU())
        self.proj = nn.Linear(64 * (cfg.image_h // 16) * (cfg.image_w // 16), cfg.dim)
        self.norm = nn.LayerNorm(cfg.dim)

    def forward(self, current: torch.Tensor, goal: torch.Tensor, raw: torch.Tensor | None = None) -> torch.Tensor:
        """``raw``: (B, 6, H / 4, W / 4), both views' pooled pixels (``ModelConfig.corr_raw``), or None."""
        parts = [cost_volume(current, goal, dx=self.dx), current, goal - current]
        if raw is not None:
            parts.append(raw)
        return torch.relu(self.norm(self.proj(self.conv(torch.cat(parts, dim=1)).flatten(1))))


def _last(outputs: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """The GRU output at each sequence's last real position (B, T, D) -> (B, D)."""
    idx = (lengths - 1).clamp(min=0).view(-1, 1, 1).expand(-1, 1, outputs.shape[2])
    return outputs.gather(1, idx).squeeze(1)


class NavModel(nn.Module):
    """VLN and IDS in one network; see the module docstring.

    ``first_token_weight`` (a buffer, one weight per action token, 1 by default): the weight of the
    cross-entropy at the decoder's first position, where the target is ``forward``, ``turn`` or
    ``stop``; the trainer sets it from the training targets' class frequencies (class balance)."""

    first_token_weight: torch.Tensor

    def __init__(self, cfg: ModelConfig, n_words: int, n_actions: int) -> None:
        super().__init__()
        self.cfg = cfg
        d, e = cfg.dim, cfg.word_dim
        self.image = ImageEncoder(cfg)
        self.view_type = nn.Embedding(3, d)
        self.view_pos = nn.Embedding(cfg.max_views, d)
        self.view_step = nn.Embedding(MAX_STEP, d)
        self.views = nn.GRU(d, d, batch_first=True)
        self.words = nn.Embedding(n_words, e, padding_idx=0)
        self.text: nn.Module
        if cfg.text_encoder == "gru":
            self.text = nn.GRU(e, d // 2, batch_first=True, bidirectional=True)
        else:
            self.word_pos = nn.Embedding(MAX_WORDS, e)
            self.text_in = nn.Linear(e, d)
            layer = nn.TransformerEncoderLayer(d, TEXT_HEADS, 2 * d, dropout=0.0, batch_first=True, norm_first=True)
            self.text = nn.TransformerEncoder(layer, TEXT_LAYERS, enable_nested_tensor=False)
        self.query = nn.Linear(2 * d, d)
        self.task = nn.Embedding(len(TASKS), d)
        self.pair = ImageEncoder(cfg, channels=6) if cfg.ids_pair else None
        self.corr = CorrEncoder(cfg) if cfg.ids_corr else None
        self.fuse = nn.Sequential(nn.Linear((4 + cfg.ids_pair + cfg.ids_corr) * d, d), nn.Tanh())
        self.tokens = nn.Embedding(n_actions, e, padding_idx=0)
        self.decoder = nn.GRU(e + d, d, batch_first=True)
        self.out = nn.Linear(d, n_actions)
        self.register_buffer("first_token_weight", torch.ones(n_actions))

    def context(self, batch: dict[str, torch.Tensor], feats: torch.Tensor | None = None,
                h_words: torch.Tensor | None = None) -> torch.Tensor:
        """The fused context: the views read in order by a GRU (history, current; or current, goal),
        the instruction's words (bidirectional GRU) attended to by a query from the views and the
        task, and the task embedding.

        ``feats`` (B, V, dim): the CNN's feature of every view, computed before (:meth:`image`, one view at a
        time: a closed-loop policy encodes each view once, not at every call); ``h_words`` (B, T, dim): the
        instruction encoder's states (:meth:`encode_words`, once per episode). Both only for VLN samples."""
        images = batch["images"]                      # (B, V, 3, H, W) uint8, padded
        b, v = images.shape[:2]
        pos = torch.arange(v).unsqueeze(0).expand(b, -1)
        live = mid = None
        if feats is None:
            feats, live, mid = self._view_features(batch, pos)
        elif bool((batch["task"] == TASKS.index("ids")).any()):
            raise ValueError("precomputed view features are for VLN samples only")
        feats = feats + self.view_type(batch["view_types"]) + self.view_pos(pos) + self.view_step(batch["view_steps"])
        h_views = _last(self.views(feats)[0], batch["num_views"])
        task = self.task(batch["task"])
        words, n_words = batch["words"], batch["num_words"]
        if h_words is None:
            # each distinct padded word row once (a batch's IDS triplets share their one-word text): (B, T, d)
            rows, inverse = torch.unique(words, dim=0, return_inverse=True)
            h_words = self.encode_words(rows)[inverse]
        q = self.query(torch.cat([h_views, task], dim=1))
        scores = torch.einsum("btd,bd->bt", h_words, q) / h_words.shape[2] ** 0.5
        mask = torch.arange(words.shape[1]).unsqueeze(0) >= n_words.unsqueeze(1)
        attn = torch.softmax(scores.masked_fill(mask, -torch.inf), dim=1)
        h_attn = torch.einsum("bt,btd->bd", attn, h_words)
        h_mean = (h_words * (~mask).unsqueeze(2)).sum(1) / n_words.clamp(min=1).unsqueeze(1)
        parts = [h_views, h_attn, h_mean, task]
        if self.pair is not None:
            parts.append(self._pair(batch))
        if self.corr is not None:
            parts.append(self._corr(batch, live.view(b, v), mid) if live is not None and mid is not None
                         else torch.zeros(b, self.cfg.dim))
        return self.fuse(torch.cat(parts, dim=1))

    def _view_features(self, batch: dict[str, torch.Tensor], pos: torch.Tensor,
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(B, V, dim) CNN features of the real views (zero for padding), the mask of the live (non-history)
        views flattened, and their stride-4 maps."""
        images = batch["images"]
        b, v = images.shape[:2]
        real = pos < batch["num_views"].unsqueeze(1)  # padded views are never encoded
        hist = real & (batch["view_types"] == VIEW_HISTORY)
        feats = torch.zeros(b, v, self.cfg.dim)
        flat = images.flatten(0, 1)
        live = (real & ~hist).flatten()
        encoded, mid = self.image.features(flat[live])
        feats = feats.masked_scatter(live.view(b, v, 1), encoded)
        if bool(hist.any()):
            with torch.set_grad_enabled(torch.is_grad_enabled() and self.cfg.history_grad):
                past = self.image(flat[hist.flatten()])
            feats = feats.masked_scatter(hist.unsqueeze(2), past)
        return feats, live, mid

    def encode_words(self, words: torch.Tensor) -> torch.Tensor:
        """(B, T) padded word ids -> (B, T, dim): the instruction encoder's state at every word."""
        if isinstance(self.text, nn.GRU):
            return self.text(self.words(words))[0]
        pos = torch.arange(words.shape[1]).clamp(max=MAX_WORDS - 1)
        x = self.text_in(self.words(words) + self.word_pos(pos))
        return self.text(x, src_key_padding_mask=words == 0)

    def _corr(self, batch: dict[str, torch.Tensor], live: torch.Tensor, mid: torch.Tensor) -> torch.Tensor:
        """(B, dim): :class:`CorrEncoder`'s feature of each IDS sample's current and goal maps (``mid``: the maps
        of the ``live`` views, in order); zero for VLN samples."""
        assert self.corr is not None
        out = torch.zeros(live.shape[0], self.cfg.dim)
        ids = batch["task"] == TASKS.index("ids")
        if bool(ids.any()):
            maps = torch.zeros(*live.shape, *mid.shape[1:])
            maps[live] = mid
            raw = None
            if self.cfg.corr_raw:   # the views' pixels at the map's size, scaled as the CNN's input
                pix = (batch["images"][ids][:, :2].flatten(0, 1).float() / 255.0 - 0.5) / 0.25
                raw = nn.functional.avg_pool2d(pix, 4).unflatten(0, (-1, 2)).flatten(1, 2)
            out = out.masked_scatter(ids.unsqueeze(1), self.corr(maps[ids, 0], maps[ids, 1], raw))
        return out

    def _pair(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """(B, dim): the pair CNN's feature of each IDS sample's (current, goal) views stacked channel-wise;
        zero for VLN samples."""
        assert self.pair is not None
        images = batch["images"]
        out = torch.zeros(images.shape[0], self.cfg.dim)
        ids = batch["task"] == TASKS.index("ids")
        if bool(ids.any()):
            pairs = images[ids][:, :2].flatten(1, 2)      # (n, 6, H, W): current then goal
            out = out.masked_scatter(ids.unsqueeze(1), self.pair(pairs))
        return out

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Logits (B, T, n_actions) for the teacher-forced decoder inputs ``batch['dec_in']``."""
        ctx = self.context(batch)
        inp = self.tokens(batch["dec_in"])
        inp = torch.cat([inp, ctx.unsqueeze(1).expand(-1, inp.shape[1], -1)], dim=2)
        out, _ = self.decoder(inp, ctx.unsqueeze(0).contiguous())
        return self.out(out)

    def token_losses(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-sample summed cross-entropy over the target tokens (padding ignored; the first token
        weighted by ``first_token_weight``) and the per-sample weight sum (B,), (B,)."""
        logits = self.forward(batch)
        target = batch["dec_out"]
        ce = nn.functional.cross_entropy(logits.transpose(1, 2), target, ignore_index=0, reduction="none")
        w = (target != 0).float()
        w[:, 0] = w[:, 0] * self.first_token_weight[target[:, 0]]
        return (ce * w).sum(1), w.sum(1)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Weighted mean token cross-entropy over the batch."""
        num, den = self.token_losses(batch)
        return num.sum() / den.sum().clamp(min=1e-9)

    @torch.no_grad()
    def generate(self, batch: dict[str, torch.Tensor], bos: int, eos: int, feats: torch.Tensor | None = None,
                 h_words: torch.Tensor | None = None) -> list[list[int]]:
        """Greedy decoding: token ids per sample, without ``<eos>`` (``feats``, ``h_words``: see :meth:`context`)."""
        ctx = self.context(batch, feats, h_words)
        b = ctx.shape[0]
        h = ctx.unsqueeze(0).contiguous()
        tok = torch.full((b, 1), bos, dtype=torch.long)
        done = torch.zeros(b, dtype=torch.bool)
        out: list[list[int]] = [[] for _ in range(b)]
        for _ in range(self.cfg.max_target_tokens):
            inp = torch.cat([self.tokens(tok), ctx.unsqueeze(1)], dim=2)
            o, h = self.decoder(inp, h)
            logits = self.out(o[:, -1])
            logits[:, 0] = -torch.inf      # never <pad>
            logits[:, bos] = -torch.inf
            nxt = logits.argmax(dim=1)
            for i in range(b):
                if not done[i] and int(nxt[i]) != eos:
                    out[i].append(int(nxt[i]))
            done |= nxt == eos
            if bool(done.all()):
                break
            tok = nxt.unsqueeze(1)
        return out


def first_token_weights(first_tokens: Sequence[int], n_actions: int, power: float = 0.5) -> torch.Tensor:
    """Class-balance weights of the decoder's first token: ``(mean count / count) ** power`` for each token
    seen first in the training targets (1 for the rest), normalised to a mean of 1 over the samples."""
    counts = np.bincount(np.asarray(first_tokens, np.int64), minlength=n_actions).astype(np.float64)
    w = np.ones(n_actions)
    seen = counts > 0
    if seen.any():
        w[seen] = (counts[seen].sum() / seen.sum() / counts[seen]) ** power
        w /= (w * counts).sum() / counts.sum()
    return torch.tensor(w, dtype=torch.float32)


@dataclass(frozen=True)
class Example:
    """One model input: ``task`` vln or ids, the views in order (uint8 H x W x 3 at the model's size),
    their types, the instruction (``None`` for IDS), the target text (``None`` at inference) and the
    episode step of each view (``None``: unknown, as for IDS triplets; read as 0)."""

    task: str
    images: tuple[np.ndarray, ...]
    view_types: tuple[int, ...]
    instruction: str | None
    target_text: str | None = None
    steps: tuple[int, ...] | None = None


def vln_example(history: Sequence[np.ndarray], current: np.ndarray, instruction: str,
                target_text: str | None = None, steps: Sequence[int] | None = None) -> Example:
    """``steps``: the episode step of each view (history, then current), when known."""
    return Example("vln", (*history, current), (VIEW_HISTORY,) * len(history) + (VIEW_CURRENT,), instruction,
                   target_text, tuple(steps) if steps is not None else None)


def ids_example(current: np.ndarray, goal: np.ndarray, target_text: str | None = None) -> Example:
    return Example("ids", (current, goal), (VIEW_CURRENT, VIEW_GOAL), None, target_text)


def collate(examples: Sequence[Example], words: Vocab, actions: Vocab, cfg: ModelConfig) -> dict[str, torch.Tensor]:
    """Pad a list of examples into the model's batch tensors."""
    b = len(examples)
    v = max(len(e.images) for e in examples)
    if v > cfg.max_views:
        raise ValueError(f"{v} views in one sample, the model takes {cfg.max_views} at most")
    images = np.zeros((b, v, cfg.image_h, cfg.image_w, 3), np.uint8)
    view_types = np.zeros((b, v), np.int64)
    view_steps = np.zeros((b, v), np.int64)
    for i, e in enumerate(examples):
        for j, img in enumerate(e.images):
            if img.shape != (cfg.image_h, cfg.image_w, 3):
                raise ValueError(f"image of shape {img.shape}, the model takes {cfg.image_h}x{cfg.image_w}x3")
            images[i, j] = img
        view_types[i, :len(e.view_types)] = e.view_types
        if e.steps is not None:
            view_steps[i, :len(e.steps)] = np.minimum(e.steps, MAX_STEP - 1)
    texts = [words.ids(words_of(e.instruction)) if e.instruction is not None else words.ids([IDS_TEXT])
             for e in examples]
    texts = [t or words.ids([UNK]) for t in texts]
    word_ids = np.zeros((b, max(len(t) for t in texts)), np.int64)
    for i, t in enumerate(texts):
        word_ids[i, :len(t)] = t
    batch: dict[str, Any] = {
        "images": torch.from_numpy(images).permute(0, 1, 4, 2, 3).contiguous(),
        "view_types": torch.from_numpy(view_types),
        "view_steps": torch.from_numpy(view_steps),
        "num_views": torch.tensor([len(e.images) for e in examples]),
        "words": torch.from_numpy(word_ids),
        "num_words": torch.tensor([len(t) for t in texts]),
        "task": torch.tensor([TASKS.index(e.task) for e in examples]),
    }
    if all(e.target_text is not None for e in examples):
        bos, eos = actions.index[BOS], actions.index[EOS]
        seqs = [actions.ids(action_tokens_of(e.target_text or ""))[:cfg.max_target_tokens - 1] + [eos]
                for e in examples]
        n_tok = max(len(s) for s in seqs)
        dec_in = np.zeros((b, n_tok), np.int64)
        dec_out = np.zeros((b, n_tok), np.int64)
        for i, s in enumerate(seqs):
            dec_out[i, :len(s)] = s
            dec_in[i, :len(s)] = [bos, *s[:-1]]
        batch["dec_in"] = torch.from_numpy(dec_in)
        batch["dec_out"] = torch.from_numpy(dec_out)
    return batch
