"""The synthetic world's scenes: a scene's floor plan, walkable mask and renderer, from (seed, index).

Ingest (:mod:`navida_data.sources.synthetic`) and the closed-loop environment
(:mod:`navida_data.train.env`) build a scene the same way, so an episode's scene id
(``synth-s{seed}-scene{k}``) gives back exactly the world it was generated in.
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Any

import numpy as np

from navida_data.core.hpac import stable_seed
from navida_data.errors import DatasetError, InputError
from navida_data.world import render as render_mod
from navida_data.world.floorplan import FloorPlan, generate_floorplan
from navida_data.world.planner import walkable


def scene_rng(seed: int, *key: object) -> np.random.Generator:
    """The synthetic source's generator for ``key`` (a scene, an episode, an instruction)."""
    return np.random.Generator(np.random.PCG64(stable_seed(seed, "synthetic", "/".join(map(str, key)))))


@lru_cache(maxsize=4)
def build_scene(seed: int, scene: int) -> tuple[FloorPlan, np.ndarray, render_mod.Renderer]:
    """Scene ``scene`` of world ``seed``: its floor plan, walkable mask and renderer."""
    plan = generate_floorplan(scene_rng(seed, "scene", scene))
    return plan, walkable(plan), render_mod.Renderer(plan)


_SCENE_ID = re.compile(r"synth-s(-?\d+)-scene(\d+)")


def load_scene(scene_id: str) -> tuple[FloorPlan, np.ndarray, render_mod.Renderer]:
    """The floor plan, walkable mask and renderer of a synthetic ``scene_id`` (``synth-s{seed}-scene{k}``),
    exactly as ingest built them."""
    m = _SCENE_ID.fullmatch(scene_id)
    if m is None:
        raise InputError("<synthetic>", f"scene id {scene_id!r} is not a synthetic scene (synth-s<seed>-scene<k>)")
    return build_scene(int(m.group(1)), int(m.group(2)))


def check_render_version(source: dict[str, Any], where: str) -> None:
    """Refuse a dataset whose synthetic frames came from another renderer version (``source``: the
    manifest's ingest source config): views rendered now would not match its frames."""
    if source.get("source") != "synthetic":
        return
    built = source.get("render_version", 1)
    if built != render_mod.RENDER_VERSION:
        raise DatasetError(f"{where}: its synthetic frames were rendered by renderer version {built}, this "
                           f"navida-data renders version {render_mod.RENDER_VERSION}; rebuild the dataset "
                           f"(the same command with --overwrite)")
