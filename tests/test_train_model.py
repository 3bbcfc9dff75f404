"""The reference model: vocabularies, the shared action space, batches and the loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navida_data.core.grammar import SubAction, render
from navida_data.train.model import (
    BOS,
    EOS,
    IDS_TEXT,
    PAD,
    UNK,
    ModelConfig,
    NavModel,
    action_tokens_of,
    build_action_vocab,
    build_word_vocab,
    collate,
    cost_volume,
    ids_example,
    text_of_tokens,
    vln_example,
    words_of,
)


def test_action_tokens_round_trip():
    for subs in ([SubAction(1, 3), SubAction(2, 2)], [SubAction(3, 1), SubAction(1, 1), SubAction(0, 1)],
                 [SubAction(0, 1)]):
        text = render(subs)
        assert text_of_tokens(action_tokens_of(text)) == text
    assert action_tokens_of("forward 75 cm, turn left 30 degree") == \
        ["forward", "75", "cm", ",", "turn", "left", "30", "degree"]


def test_vocabularies_are_deterministic():
    texts = ["Walk past the red sofa, then stop.", "walk into the blue room and stop"]
    w = build_word_vocab(texts)
    assert w.tokens[:3] == [PAD, UNK, IDS_TEXT]
    assert w.tokens[3:6] == ["stop", "the", "walk"]          # twice each: by count, ties by the word
    assert build_word_vocab(list(reversed(texts))).tokens == w.tokens
    assert words_of("Stop.") == ["stop", "."]
    assert w.ids(["walk", "zebra"]) == [w.index["walk"], w.index[UNK]]
    a = build_action_vocab(["turn right 60 degree"])          # a 30-degree dataset adds its amounts
    assert a.tokens[:3] == [PAD, BOS, EOS] and "60" in a.tokens and "stop" in a.tokens


def _examples(rng: np.random.Generator) -> list:
    def img() -> np.ndarray:
        return rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    return [vln_example([img() for _ in range(8)], img(), "walk to the red sofa", "forward 75 cm, turn left 30 degree"),
            vln_example([img()], img(), "stop here", "stop"),
            ids_example(img(), img(), "turn right 45 degree, forward 25 cm")]


def test_collate_pads_and_masks_only_targets():
    cfg = ModelConfig()
    w = build_word_vocab(["walk to the red sofa", "stop here"])
    a = build_action_vocab([])
    b = collate(_examples(np.random.default_rng(0)), w, a, cfg)
    assert b["images"].shape == (3, 9, 3, 48, 64) and b["images"].dtype == torch.uint8
    assert b["num_views"].tolist() == [9, 2, 2] and b["task"].tolist() == [0, 0, 1]
    assert b["view_types"][0].tolist() == [0] * 8 + [1] and b["view_types"][2, :2].tolist() == [1, 2]
    assert b["words"][2, 0] == w.index[IDS_TEXT] and b["num_words"].tolist() == [5, 2, 1]
    # decoder: <bos> + tokens in, tokens + <eos> out, padding (0) ignored by the loss
    assert b["dec_in"][1, :2].tolist() == [a.index[BOS], a.index["stop"]]
    assert b["dec_out"][1, :3].tolist() == [a.index["stop"], a.index[EOS], 0]
    with pytest.raises(ValueError, match="model takes"):
        collate([ids_example(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10, 3), np.uint8))], w, a, cfg)


def test_loss_falls_on_a_fixed_batch():
    torch.manual_seed(0)
    cfg = ModelConfig(dim=32, word_dim=16)
    w = build_word_vocab(["walk to the red sofa", "stop here"])
    a = build_action_vocab([])
    batch = collate(_examples(np.random.default_rng(1)), w, a, cfg)
    model = NavModel(cfg, len(w), len(a))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):
        loss = model.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]
    out = model.generate(batch, a.index[BOS], a.index[EOS])
    texts = [text_of_tokens(a.tokens[i] for i in seq) for seq in out]
    assert texts == ["forward 75 cm, turn left 30 degree", "stop", "turn right 45 degree, forward 25 cm"]


def test_config_validation():
    from navida_data.errors import ConfigError
    with pytest.raises(ConfigError):
        ModelConfig(image_w=90)


def test_first_token_class_balance():
    from navida_data.train.model import first_token_weights
    firsts = [5] * 90 + [7] * 10                          # forward 90 times, stop 10 times
    w = first_token_weights(firsts, 9, power=1.0)
    assert w[7] / w[5] == pytest.approx(9.0)              # inverse frequency
    assert (w[5] * 90 + w[7] * 10) / 100 == pytest.approx(1.0)   # mean weight over the samples stays 1
    assert w[0] == 1.0 and first_token_weights(firsts, 9, power=0.0).tolist() == [1.0] * 9
    assert first_token_weights(firsts, 9)[7] / first_token_weights(firsts, 9)[5] == pytest.approx(3.0)


def test_weighted_first_token_and_padding():
    """The first-token weight scales only that position's loss; padded views never reach the CNN."""
    torch.manual_seed(0)
    cfg = ModelConfig(dim=32, word_dim=16)
    w = build_word_vocab(["walk to the red sofa", "stop here"])
    a = build_action_vocab([])
    batch = collate(_examples(np.random.default_rng(1)), w, a, cfg)
    model = NavModel(cfg, len(w), len(a))
    torch.set_grad_enabled(False)
    try:
        num, den = model.token_losses(batch)
        model.first_token_weight[a.index["stop"]] = 3.0
        num2, den2 = model.token_losses(batch)
        first = torch.nn.functional.cross_entropy(model(batch)[1, 0:1], batch["dec_out"][1, 0:1])
        noisy = dict(batch, images=batch["images"].clone())
        noisy["images"][1, 2:] = 255                      # sample 1 has 2 views: the rest is padding
        same = torch.equal(model.context(noisy), model.context(batch))
    finally:
        torch.set_grad_enabled(True)
    assert den2[1] == den[1] + 2 and num2[1] == pytest.approx(float(num[1] + 2 * first), rel=1e-5)
    assert torch.equal(num2[[0, 2]], num[[0, 2]]) and same


def _small_model(**options: object) -> tuple[dict[str, torch.Tensor], NavModel, NavModel]:
    """The three examples' batch, a small model with ``options`` and the same model without them."""
    torch.manual_seed(0)
    cfg = ModelConfig(dim=32, word_dim=16, **options)  # type: ignore[arg-type]
    w = build_word_vocab(["walk to the red sofa", "stop here"])
    a = build_action_vocab([])
    batch = collate(_examples(np.random.default_rng(2)), w, a, cfg)
    return batch, NavModel(cfg, len(w), len(a)), NavModel(ModelConfig(dim=32, word_dim=16), len(w), len(a))


def test_ids_pair_sees_current_and_goal_stacked_for_ids_only():
    batch, model, plain = _small_model(ids_pair=True)
    assert model.pair is not None and plain.pair is None
    feat = model._pair(batch)
    assert feat[:2].abs().sum() == 0 and feat[2].abs().sum() > 0            # VLN rows: zero; the IDS row: its pair
    stacked = batch["images"][2, :2].flatten(0, 1).unsqueeze(0)              # (1, 6, H, W): current, then goal
    assert torch.allclose(feat[2], model.pair(stacked)[0], atol=1e-5)
    model.loss(batch).backward()
    assert model.pair.proj.weight.grad is not None and model.pair.proj.weight.grad.abs().sum() > 0


def test_each_distinct_word_row_is_encoded_once_with_the_same_result(monkeypatch):
    """The instruction encoder runs on the batch's distinct padded word rows (IDS triplets share one): the
    context equals encoding every row."""
    import navida_data.train.model as model_mod

    batch, model, _ = _small_model(ids_pair=True, ids_corr=True)
    twice = {k: torch.cat([v, v]) for k, v in batch.items()}     # every word row twice
    seen: list[int] = []
    real_unique = torch.unique

    def counting(x, **kw):
        out = real_unique(x, **kw)
        seen.append(len(out[0]))
        return out
    monkeypatch.setattr(model_mod.torch, "unique", counting)
    got = model.context(twice)
    assert seen == [len(real_unique(batch["words"], dim=0))] and seen[0] < len(twice["words"])
    monkeypatch.setattr(model_mod.torch, "unique",
                        lambda x, **kw: (x, torch.arange(len(x))))  # no de-duplication: every row encoded
    want = model.context(twice)
    assert torch.allclose(got, want, atol=1e-6)


def test_cost_volume_is_the_correlation_at_every_offset():
    """The batched-product volume equals its definition, value and gradient: sum over channels of a at (y, x)
    times b at (y + i, x + j), b zero beyond its edge, over sqrt(C)."""
    torch.manual_seed(1)
    a = torch.randn(3, 5, 4, 7, dtype=torch.float64, requires_grad=True)
    b = torch.randn(3, 5, 4, 7, dtype=torch.float64, requires_grad=True)
    dx, dy = 3, 1
    vol = cost_volume(a, b, dx=dx, dy=dy)
    want = torch.zeros(3, (2 * dy + 1) * (2 * dx + 1), 4, 7, dtype=torch.float64)
    for k, (i, j) in enumerate((i, j) for i in range(-dy, dy + 1) for j in range(-dx, dx + 1)):
        for y in range(4):
            for x in range(7):
                if 0 <= y + i < 4 and 0 <= x + j < 7:
                    want[:, k, y, x] = (a[:, :, y, x] * b[:, :, y + i, x + j]).sum(1) / 5 ** 0.5
    assert torch.allclose(vol, want, atol=1e-12)
    g = torch.randn_like(want)
    assert torch.autograd.gradcheck(lambda p, q: (cost_volume(p, q, dx=dx, dy=dy) * g).sum(), (a, b))


def test_cost_volume_finds_a_sideways_shift():
    torch.manual_seed(0)
    a = torch.randn(2, 8, 6, 20)
    b = torch.zeros_like(a)
    b[..., 3:] = a[..., :-3]                       # the goal view: the current one moved 3 columns right
    vol = cost_volume(a, b, dx=5, dy=1)
    assert vol.shape == (2, 3 * 11, 6, 20)
    # each position's best match (where the shifted column exists) is the offset (row 0, column +3)
    best = vol[..., 5:15].mean(dim=(2, 3)).argmax(dim=1)
    assert best.tolist() == [1 * 11 + 5 + 3] * 2


def test_ids_corr_sees_the_two_views_cnn_maps_for_ids_only():
    batch, model, plain = _small_model(ids_corr=True)
    assert model.corr is not None and plain.corr is None
    b, v = batch["images"].shape[:2]
    live = (torch.arange(v).unsqueeze(0) < batch["num_views"].unsqueeze(1)) & (batch["view_types"] != 0)
    _, mid = model.image.features(batch["images"].flatten(0, 1)[live.flatten()])
    feat = model._corr(batch, live, mid)
    assert feat[:2].abs().sum() == 0 and feat[2].abs().sum() > 0            # VLN rows: zero; the IDS row: its pair
    maps = model.image.features(batch["images"][2, :2])[1]                   # current, then goal
    assert torch.allclose(feat[2], model.corr(maps[:1], maps[1:])[0], atol=1e-5)
    model.loss(batch).backward()
    assert model.corr.proj.weight.grad is not None and model.corr.proj.weight.grad.abs().sum() > 0


def test_corr_options_widen_the_volume_and_add_the_pooled_pixels():
    batch, model, _ = _small_model(ids_corr=True, corr_dx=12, corr_raw=True)
    assert model.corr is not None and model.corr.conv[0].in_channels == 5 * 25 + 2 * 32 + 6
    b, v = batch["images"].shape[:2]
    live = (torch.arange(v).unsqueeze(0) < batch["num_views"].unsqueeze(1)) & (batch["view_types"] != 0)
    _, mid = model.image.features(batch["images"].flatten(0, 1)[live.flatten()])
    feat = model._corr(batch, live, mid)
    maps = model.image.features(batch["images"][2, :2])[1]
    pix = (batch["images"][2, :2].float() / 255.0 - 0.5) / 0.25
    raw = torch.nn.functional.avg_pool2d(pix, 4).flatten(0, 1).unsqueeze(0)     # current's 3 channels, then goal's
    assert torch.allclose(feat[2], model.corr(maps[:1], maps[1:], raw)[0], atol=1e-5)
    assert feat[:2].abs().sum() == 0
    model.loss(batch).backward()
    grad = model.corr.conv[0].weight.grad
    assert grad is not None and grad[:, -6:].abs().sum() > 0                    # the pixels reach the loss
    with pytest.raises(Exception, match="corr-dx"):
        ModelConfig(corr_dx=16)


def test_attention_text_encoder_does_not_depend_on_padding():
    """``text_encoder = attention``: an instruction's states are the same alone and padded in a batch with a
    longer one (the bidirectional GRU's backward direction reads the padding first); it trains like the GRU."""
    from navida_data.errors import ConfigError

    torch.manual_seed(0)
    model = NavModel(ModelConfig(dim=32, word_dim=16, text_encoder="attention"), 20, 10).eval()
    gru = NavModel(ModelConfig(dim=32, word_dim=16), 20, 10).eval()
    words = torch.tensor([[5, 6, 7, 0, 0, 0], [8, 9, 10, 11, 12, 13]])
    with torch.no_grad():
        alone, padded = model.encode_words(words[:1, :3])[0], model.encode_words(words)[0, :3]
        assert torch.allclose(alone, padded, atol=1e-5)
        assert not torch.allclose(gru.encode_words(words[:1, :3])[0], gru.encode_words(words)[0, :3], atol=1e-3)
    batch, attn, _ = _small_model(text_encoder="attention")
    opt = torch.optim.Adam(attn.parameters(), lr=3e-3)
    first = attn.loss(batch).item()
    for _ in range(30):
        loss = attn.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first
    with pytest.raises(ConfigError, match="text-encoder"):
        ModelConfig(text_encoder="lstm")
    with pytest.raises(ConfigError, match="multiple of 4"):
        ModelConfig(dim=34, text_encoder="attention")


@pytest.mark.parametrize("text_encoder", ["gru", "attention"])
def test_context_from_precomputed_features_and_words(text_encoder):
    """What a closed-loop policy passes (each view's CNN feature on its own, the instruction encoded once)
    gives the context of the batch computed whole; IDS samples refuse it."""
    batch, model, _ = _small_model(text_encoder=text_encoder)
    model.eval()
    vln = {k: v[:2] for k, v in batch.items()}
    with torch.no_grad():
        want = model.context(vln)
        feats = torch.zeros(2, vln["images"].shape[1], 32)
        for i in range(2):
            for j in range(int(vln["num_views"][i])):
                feats[i, j] = model.image(vln["images"][i, j:j + 1])[0]
        rows = [model.encode_words(vln["words"][i:i + 1, :int(vln["num_words"][i])]) for i in range(2)]
        got = [model.context({k: v[i:i + 1, :int(vln["num_words"][i])] if k == "words" else v[i:i + 1]
                              for k, v in vln.items()}, feats[i:i + 1], rows[i]) for i in range(2)]
    if text_encoder == "attention":      # the GRU's states depend on the padding: only the unpadded row equals
        assert torch.allclose(torch.cat(got), want, atol=1e-5)
    longest = int(vln["num_words"].argmax())
    assert torch.allclose(got[longest][0], want[longest], atol=1e-5)
    with pytest.raises(ValueError, match="VLN samples only"):
        model.context(batch, torch.zeros(3, batch["images"].shape[1], 32))
