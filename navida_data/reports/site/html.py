"""The report's pages as plain HTML strings (no template engine; everything escaped here)."""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from datetime import UTC, datetime
from html import escape
from typing import Any

from navida_data.core.actions import Action, Units
from navida_data.core.grammar import SubAction, render
from navida_data.reports.site.data import EpisodeData, EpisodeRef, RejectGroup
from navida_data.reports.site.svg import Rect, path_svg
from navida_data.reports.steps import is_logged
from navida_data.storage import layout
from navida_data.storage.model import Manifest

MAX_INSTRUCTIONS = 100
"""Instructions an episode page lists; the rest are counted (10,000 made a 262 MB page)."""
MAX_RECORDS = 20
"""Records (one instruction of one input episode) whose chunkings and samples an episode page shows."""
MAX_SAMPLES = 100
"""Samples shown per record and task."""


def more(n: int, what: str) -> str:
    """The note that stands for ``n`` items a page does not show."""
    return f'<p class="muted">… and {n:,} more {what} (not shown)</p>' if n > 0 else ""


ACTION_LABEL = {Action.STOP: ("■", "stop"), Action.FORWARD: ("↑", "forward"),
                Action.TURN_LEFT: ("↰", "left"), Action.TURN_RIGHT: ("↱", "right")}


def e(x: Any) -> str:
    return escape(str(x), quote=True)


def num(v: Any) -> str:
    return f"{v:,}" if isinstance(v, int) and not isinstance(v, bool) else e(v)


def page(title: str, body: str, depth: int = 0) -> str:
    up = "../" * depth
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
            "<meta name=\"generator\" content=\"navida-data report\">\n"
            f"<title>{e(title)}</title>\n<link rel=\"stylesheet\" href=\"{up}assets/style.css\">\n"
            f"<script src=\"{up}assets/report.js\" defer></script>\n</head>\n<body>\n{body}\n"
            "<footer><span id=\"image-status\" class=\"muted\"></span></footer>\n</body>\n</html>\n")


def table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "", raw: bool = False) -> str:
    """A table; cells are escaped unless ``raw`` (then they are HTML already)."""
    th = "".join(f"<th>{e(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{c if raw else e(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>'


def kv(rows: Mapping[str, Any], cls: str = "kv") -> str:
    body = "".join(f"<tr><th>{e(k)}</th><td>{_value(v)}</td></tr>" for k, v in rows.items())
    return f'<table class="{cls}"><tbody>{body}</tbody></table>'


def _value(v: Any) -> str:
    if isinstance(v, dict):
        return kv(v, "kv nested") if v else '<span class="muted">none</span>'
    if isinstance(v, list):
        return e(json.dumps(v)) if v else '<span class="muted">none</span>'
    return num(v)


def hist_bars(hist: Mapping[str, int], key: str) -> str:
    """A histogram as a table with CSS bars."""
    total = sum(hist.values()) or 1
    top = max(hist.values(), default=0) or 1
    rows = [(e(k), num(v), f"{100 * v / total:.1f}",
             f'<span class="bar" style="width:{100 * v / top:.1f}%"></span>') for k, v in hist.items()]
    return table([key, "count", "%", ""], rows, "hist", raw=True)


# ---------------------------------------------------------------------------- overview page


OVERVIEW_ROWS = (("input episodes", "ingest", "input_episodes"), ("ingested", "ingest", "ingested"),
                 ("rejected", "ingest", "rejected"), ("trajectories", "ingest", "trajectories"),
                 ("frames", "ingest", "frames"), ("VLN chunks", "chunk", "vln_chunks"),
                 ("IDS chunks", "chunk", "ids_chunks"), ("IDS samples", "ids", "samples"),
                 ("VLN samples", "vln", "samples"))

SPLIT_COLUMNS = ("input episodes", "trajectories", "frames", "VLN chunks", "IDS chunks", "IDS samples", "VLN samples")


def overview_counts(m: Manifest) -> dict[str, int | None]:
    """The manifest's totals shown in the overview (None: that stage has not run)."""
    out: dict[str, int | None] = {}
    for label, stage, key in OVERVIEW_ROWS:
        st = m["stages"].get(stage)
        out[label] = int(st["counts"].get(key, 0)) if st and st["complete"] else None
    return out


def _stage_section(m: Manifest) -> str:
    parts = []
    stages = m["stages"]
    for name in sorted(stages, key=lambda s: (layout.STAGES.index(s) if s in layout.STAGES else 99, s)):
        st = stages[name]
        rows: dict[str, Any] = {"complete": "yes" if st["complete"] else "NO (incomplete)"}
        if "source" in st:
            rows["source"] = st["source"]
        rows["config"] = st["config"]
        if st.get("inputs"):
            rows["inputs"] = st["inputs"]
        if st.get("upstream"):
            rows["upstream keys"] = st["upstream"]
        for lg in st.get("logs", []):
            rows[f"log {lg['log']}"] = {
                "topics": f"poses {lg['pose_topic']}, images {lg['image_topic'] or 'none'}", "clock": lg["clock"],
                "steps trimmed": lg["trimmed_steps"], "notes": "; ".join(lg["notes"]) or "none",
                "damage": "; ".join(_damage_text(d) for d in lg["damage"]) or "none"}
        rows["stage key"] = st["key"]
        seeds = {k: v for k, v in {**st.get("source", {}), **st["config"]}.items() if "seed" in k}
        title = name + "".join(f" · {k.replace('_', ' ')} {v}" for k, v in seeds.items())
        parts.append(f'<div class="stage"><h3>{e(title)}</h3>{kv(rows)}</div>')
    return f'<div class="cols stages">{"".join(parts)}</div>'


EPOCH_NS = re.compile(r"\b(\d{10,20}) ns\b")
"""A time in integer nanoseconds in a reject reason (robot logs: ``t = 1700000000123456789 ns``)."""
WALL_CLOCK_NS = 10**18
"""From here (2001-09-09) a time is read as Unix time; below, as a clock from its own zero (sim time)."""


def readable_times(reason: str) -> str:
    """``reason`` with each time in nanoseconds written for people: a Unix time as UTC with
    milliseconds, a smaller clock (simulation time from 0) in seconds; the exact value kept after it."""
    def one(m: re.Match[str]) -> str:
        ns = int(m.group(1))
        if ns >= WALL_CLOCK_NS:
            t = datetime.fromtimestamp(ns // 10**9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S")
            return f"{t}.{ns % 10**9 // 10**6:03d} UTC ({ns} ns)"
        return f"{ns / 1e9:.3f} s ({ns} ns)"

    return EPOCH_NS.sub(one, reason)


def _damage_text(d: Mapping[str, Any]) -> str:
    """One damaged region of a log: where, what, and what was lost."""
    msgs = "an unknown number of messages" if d.get("messages") is None else f"{d['messages']} messages"
    topics = ", ".join(f"{t} {n}" for t, n in (d.get("by_topic") or {}).items())
    span = d.get("lost_ns")
    when = f", log time {span[0]}..{span[1]} ns" if span else ""
    return (f"{d['file']} byte {d['offset']}: {d['kind']}, {d.get('lost_bytes', 0):,} bytes and {msgs} lost"
            f"{' (' + topics + ')' if topics else ''}{when} — {d['message']}")


def _robot_section(row: Mapping[str, Any], info: Mapping[str, Any]) -> str:
    """Topics, clock, damage and the per-step deviation of an episode from a robot log."""
    from navida_data.reports.steps import DEVIATION_MAX_M, FRAME_OFFSET_MAX_S, step_checks

    facts = {"log": info.get("log"), "pose topic": info.get("pose_topic"),
             "image topic": info.get("image_topic") or "none (no frames)", "clock": f"{info.get('clock')} clock",
             "notes": "; ".join(info.get("log_notes") or []) or "none",
             "steps trimmed": info.get("steps_trimmed") or "none"}
    damage = "".join(f"<li>{e(_damage_text(d))}</li>" for d in info.get("damage") or [])
    checks = step_checks(dict(row), dict(info))
    flagged = sum(1 for c in checks if c["flags"])
    rows = [(str(c["step"]), Action(c["action"]).name, num(c["frame_dt_ms"]),
             num(c["moved_m"]), num(c["turned_deg"]), num(c["deviation_m"]),
             e("; ".join(c["flags"])) or '<span class="ok">ok</span>') for c in checks]
    return (f"<section><h2>Robot log</h2>{kv(facts)}"
            + (f'<p class="bad">Damage in the log:</p><ul>{damage}</ul>' if damage else
               '<p class="ok">No damage found in the log.</p>')
            + f"<h3>Per-step deviation</h3><p>For each action: the time between the step's pose and its frame "
            f"(flagged over {FRAME_OFFSET_MAX_S * 1e3:.0f} ms), the robot's displacement and heading change over "
            f"the action, and the replayed agent's distance from the robot (flagged over {DEVIATION_MAX_M} m). "
            f'<b class="{"bad" if flagged else "ok"}">{flagged} of {len(checks)} steps flagged.</b></p>'
            + table(["step", "action", "frame − pose (ms)", "moved (m)", "turned (deg)", "agent − robot (m)",
                     "flags"], rows, "steps", raw=True) + "</section>")


def _rejects_section(groups: list[RejectGroup], total: int, first: int) -> str:
    if not total:
        return '<p class="ok">No input episode was rejected.</p>'
    out = [f'<p><b id="rejects-total" data-count="{total}">{total:,}</b> rejected or filtered input episodes, '
           f"grouped by reason (the first {first} of each are listed; the counts are exact). "
           "Every one is in <code>rejects.jsonl</code>.</p>"]
    for g in groups:
        rows = [(e(r.get("file", "")), e(r.get("line", "") if r.get("line") is not None else ""),
                 e(r.get("episode_id") or ""), e(readable_times(str(r.get("reason", ""))))) for r in g.first]
        more = g.count - len(g.first)
        tail = f'<p class="muted">… and {more:,} more of this kind</p>' if more > 0 else ""
        out.append(f'<details class="reject" open data-kind="{e(g.kind)}"><summary><code>{e(g.kind)}</code>: '
                   f'<b data-count="{g.count}">{g.count:,}</b></summary>'
                   f'{table(["file", "line", "episode", "reason"], rows, "rejects", raw=True)}{tail}</details>')
    return "".join(out)


def index_page(name: str, m: Manifest, splits: dict[str, dict[str, int]], groups: list[RejectGroup],
               rejects_total: int, rejects_first: int, figures: dict[str, str], summaries: dict[str, Any],
               episodes: list[tuple[EpisodeRef, dict[str, Any], str]], total_trajectories: int, seed: int,
               chosen_by_id: bool) -> str:
    counts = overview_counts(m)
    sources = sorted({k.split("/")[0] for k in splits})
    head = (f"<header><h1>{e(name)}</h1><p class=\"muted\">navida-data {e(m.get('package_version'))} · "
            f"dataset format {e(m.get('format_version'))} · schema v{e(m.get('schema_version'))} · "
            f"sources: {e(', '.join(sources) or 'none')} · splits: {e(', '.join(splits) or 'none')}</p>"
            "<nav><a href=\"#overview\">Overview</a><a href=\"#stages\">Stages</a><a href=\"#rejects\">Rejects</a>"
            "<a href=\"#figures\">Figures</a><a href=\"#episodes\">Episodes</a></nav></header>")
    tot_rows = "".join(f'<tr><th>{e(k)}</th><td class="n" data-count-key="{e(k)}">'
                       f'{num(v) if v is not None else "<span class=muted>not built</span>"}</td></tr>'
                       for k, v in counts.items())
    split_rows = [[e(k)] + [f'<span data-split="{e(k)}" data-col="{e(c)}">{num(v.get(c, 0))}</span>'
                            for c in SPLIT_COLUMNS] for k, v in splits.items()]
    overview = (f'<section id="overview"><h2>Overview</h2><div class="cols"><div><h3>Totals (manifest)</h3>'
                f'<table class="kv totals"><tbody>{tot_rows}</tbody></table></div>'
                f'<div><h3>Per source / split</h3>{table(["source/split", *SPLIT_COLUMNS], split_rows, "num", True)}'
                '<p class="muted">Input episodes are annotation records; a trajectory row stands for the input '
                "episodes that share its frames and actions.</p></div></div></section>")
    stages = f'<section id="stages"><h2>Stages, configs and seeds</h2>{_stage_section(m)}</section>'
    rejects = (f'<section id="rejects"><h2>Rejected input episodes</h2>'
               f'{_rejects_section(groups, rejects_total, rejects_first)}</section>')
    figs = []
    for key, rel in figures.items():
        s = summaries[key]
        ids = s["ids"]
        figs.append(f'<div class="figure" id="fig-{e(key)}"><h3>{e(key)}</h3>'
                    f'<p>IDS: {ids["chunks"]:,} chunks, {100 * ids["fraction_3_to_5"]:.1f}% with 3-5 atomic '
                    f'actions, mean {ids["mean_atomic_per_chunk"]:.2f} · VLN: {s["vln"]["chunks"]:,} chunks, '
                    f'mean {s["vln"]["mean_atomic_per_chunk"]:.2f}</p>'
                    f'<img src="{e(rel)}" alt="figures of {e(key)}" width="1210" height="880">'
                    '<div class="cols"><div><h4>Episode length (actions)</h4>'
                    f'{hist_bars(s["episode_length"], "actions")}'
                    f'</div><div><h4>Atomic action mix</h4>{hist_bars(s["action_mix"], "action")}</div>'
                    f'<div><h4>IDS atomic actions per chunk</h4>{hist_bars(ids["atomic_per_chunk"], "atomic")}</div>'
                    "</div></div>")
    figures_html = (f'<section id="figures"><h2>Figures per source / split</h2>'
                    '<p>(a) the paper\'s distribution of atomic actions per HPAC chunk in the IDS data; (b) chunk '
                    "size along normalised navigation progress (mean ± std); sub-actions per chunk; the action mix."
                    f"</p>{''.join(figs)}</section>"
                    if figs else '<section id="figures"><h2>Figures</h2><p class="muted">No figures: the dataset '
                    "has not been chunked (run <code>navida-data chunk DIR</code>).</p></section>")
    how = ("chosen with --episode" if chosen_by_id else
           f"a seeded sample (seed {seed}), every source/split in turn")
    rows = []
    for ref, row, href in episodes:
        instr = row["instructions"][0]["text"] if row["instructions"] else ""
        rows.append((f'<a href="{e(href)}">{e(ref.episode_id)}</a>', e(f"{ref.source}/{ref.split}"),
                     num(len(row["actions"])), num(row["num_frames"]), num(len(row["instructions"])),
                     f'<span class="instr">{e(instr)}</span>'))
    ep_html = (f'<section id="episodes"><h2>Episodes</h2><p>{len(episodes):,} of {total_trajectories:,} '
               f"trajectories, {e(how)}. Each page shows the filmstrip with every frame's action, the HPAC chunks "
               "on that timeline, the path on the floor plane and the samples a trainer sees.</p>"
               '<p><label>Filter: <input id="episode-filter" type="search" placeholder="id, split or instruction">'
               '</label> <span id="episode-count" class="muted"></span></p>'
               + table(["episode", "source/split", "actions", "frames", "instructions", "first instruction"], rows,
                       "episodes", True) +
               "</section>")
    return page(f"{name} · navida-data report", head + overview + stages + rejects + figures_html + ep_html)


# ---------------------------------------------------------------------------- episode page


def _act(a: int) -> tuple[str, str]:
    return ACTION_LABEL.get(Action(a), ("?", str(a))) if a in Action._value2member_map_ else ("?", str(a))


def chunking_rows(ep: EpisodeData) -> list[tuple[str, str, list[dict[str, Any]]]]:
    """(label, task, chunks) of every chunking of the episode, VLN first."""
    out = []
    for r in sorted(ep.chunkings, key=lambda r: (r["task"] != "vln", r.get("instruction_index") or 0,
                                                   r.get("source_episode_id") or "")):
        label = r["task"].upper()
        if r.get("source_episode_id"):  # per-record chunkings: name the record
            label += f" · {record_name(r)}"
        out.append((label, r["task"], r["chunks"]))
    return out


def record_name(r: Mapping[str, Any]) -> str:
    """A record (one instruction of one input episode) as shown: its input episode id, and the
    instruction's index when it is not the first."""
    idx = r.get("instruction_index") or 0
    return f"{r.get('source_episode_id')}" + (f" [{idx}]" if idx else "")


def chunk_text(c: dict[str, Any], units: Units) -> str:
    return render([SubAction(s["action"], s["count"]) for s in c["sub_actions"]], units)


def _timeline(ep: EpisodeData, thumbs: Mapping[int, str], px: list[tuple[float, float]], units: Units) -> str:
    actions = ep.row["actions"]
    n_frames = max(ep.row["num_frames"], len(actions) + 1 if not thumbs else 0, len(thumbs))
    n_cols = max(n_frames, len(actions))
    has_frames = bool(thumbs)
    cells = ['<div class="lab" style="grid-row:1">frame<br>action</div>']
    for k in range(n_cols):
        glyph, word = _act(actions[k]) if k < len(actions) else ("", "end")
        a_cls = f"a{actions[k]}" if k < len(actions) else "aend"
        img = (f'<img src="../{e(thumbs[k])}" alt="frame {k}" width="128" height="96">' if k in thumbs else
               ('<div class="noimg">no frame</div>' if has_frames else ""))
        pxy = f' data-px="{px[k][0]},{px[k][1]}"' if k < len(px) else ""
        tip = f"frame {k}: the view before action {k} ({word})" if has_frames else f"step {k}: {word}"
        label = f"<b>{k}</b> {glyph} {e(word)}" if has_frames else f"<b>{k}</b><i>{glyph or '·'}</i>"
        cells.append(f'<div class="cell" style="grid-column:{k + 2};grid-row:1" data-step="{k}"{pxy} tabindex="0">'
                     f'{img}<span class="act {a_cls}" title="{e(tip)}">{label}</span></div>')
    rows_all = chunking_rows(ep)
    for i, (label, task, chunks) in enumerate(rows_all[:2 * MAX_RECORDS]):
        row = i + 2
        cells.append(f'<div class="lab" style="grid-row:{row}">{e(label)}</div>')
        for j, c in enumerate(chunks):
            text = chunk_text(c, units)
            dropped = task == "ids" and len(c["sub_actions"]) == 1 and c["sub_actions"][0]["action"] == Action.STOP
            cls = f"chunk {task} c{j % 2}" + (" dropped" if dropped else "")
            note = " (stop only: no IDS triplet)" if dropped else ""
            cells.append(f'<div class="{cls}" style="grid-column:{c["start_step"] + 2} / span {c["num_atomic"]};'
                         f'grid-row:{row}" title="{e(label)} chunk {j}: steps {c["start_step"]}-'
                         f'{c["start_step"] + c["num_atomic"] - 1}, {e(text)}{note}"><b>#{j}</b> {e(text)}</div>')
    width = 132 if has_frames else 40
    legend = (f'<p class="act-legend"><span class="a1">↑ forward {units.forward_m:g} m</span> '
              f'<span class="a2">↰ turn left {units.turn_deg:g}°</span> '
              f'<span class="a3">↱ turn right {units.turn_deg:g}°</span> <span class="a0">■ stop</span>'
              '<span class="muted">hover a bar for the whole chunk</span></p>')
    cls = "strip" if has_frames else "strip frameless"
    cols = f"grid-template-columns:88px repeat({n_cols},{width}px)"
    return (f'{legend}<div class="strip-wrap"><div class="{cls}" style="{cols}">'
            f'{"".join(cells)}</div></div>' + more(len(rows_all) - 2 * MAX_RECORDS, "records' chunkings"))


def _img(thumbs: Mapping[int, str], step: int, label: str, cls: str = "") -> str:
    if step in thumbs:
        return (f'<figure class="{cls}"><img src="../{e(thumbs[step])}" alt="{e(label)}" '
                f'width="{64 if cls == "hist" else 160}" height="{48 if cls == "hist" else 120}">'
                f"<figcaption>{e(label)}</figcaption></figure>")
    return (f'<figure class="{cls} missing"><div class="noimg">no frame {step}</div>'
            f"<figcaption>{e(label)}</figcaption></figure>")


def _prompt_block(system: str, prompt: str) -> str:
    return (f'<details class="prompt"><summary>prompt as the trainer sees it</summary>'
            f'<p><b>system:</b> {e(system)}</p><p><b>user:</b> {e(prompt)}</p></details>')


def _sample_table(samples: list[dict[str, Any]], head: list[str],
                  views: Callable[[dict[str, Any]], list[str]]) -> tuple[str, str]:
    """(the prompt shared by all samples or "", the table: id, the image cells, target)."""
    prompts = {(s["system_prompt"], s["prompt"]) for s in samples}
    shared = len(prompts) == 1
    rows = [(f'<code>{e(s["sample_id"])}</code>', *views(s), f'<span class="target">{e(s["target_text"])}</span>'
             + ("" if shared else _prompt_block(s["system_prompt"], s["prompt"]))) for s in samples]
    return (_prompt_block(*next(iter(prompts))) if shared else "",
            table(["sample", *head, "target"], rows, "samples", True))


def _samples(ep: EpisodeData, thumbs: Mapping[int, str]) -> str:
    out = []

    def ids_views(s: dict[str, Any]) -> list[str]:
        cur, goal = (r["step"] for r in s["frames"][:2])
        return [_img(thumbs, cur, f"current · step {cur}"), _img(thumbs, goal, f"goal · step {goal}")]

    def vln_views(s: dict[str, Any]) -> list[str]:
        refs = [r["step"] for r in s["frames"]]
        hist = "".join(_img(thumbs, st, f"h{i} · {st}", "hist") for i, st in enumerate(refs[:-1]))
        return [f'<div class="hist-row">{hist}</div>', _img(thumbs, refs[-1], f"current · step {refs[-1]}")]

    def key(s: dict[str, Any]) -> tuple[str, int]:
        return str(s.get("source_episode_id") or ""), int(s.get("instruction_index") or 0)

    ids_groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for s in ep.ids:
        ids_groups.setdefault(key(s) if s.get("source_episode_id") else ("", 0), []).append(s)
    for k in sorted(ids_groups)[:MAX_RECORDS]:
        g = sorted(ids_groups[k], key=lambda s: s["sample_id"])[:MAX_SAMPLES]
        common, tab = _sample_table(g, ["current view", "goal view"], ids_views)
        of = f" of record {e(record_name(g[0]))}" if len(ids_groups) > 1 else ""
        out.append(f'<h3>IDS triplets{of} ({len(ids_groups[k])})</h3><p>current view + goal view → the chunk that '
                   f"moves the agent from one to the other.</p>{common}{tab}"
                   + more(len(ids_groups[k]) - len(g), "triplets"))
    out.append(more(len(ids_groups) - MAX_RECORDS, "records with IDS triplets"))
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for s in ep.vln:
        groups.setdefault(key(s), []).append(s)
    for k in sorted(groups)[:MAX_RECORDS]:
        g = sorted(groups[k], key=lambda s: s["sample_id"])[:MAX_SAMPLES]
        common, tab = _sample_table(g, ["history", "current view"], vln_views)
        of = f"record {e(record_name(g[0]))}" if g[0].get("source_episode_id") else f"instruction {k[1]}"
        out.append(f'<h3>VLN samples of {of} ({len(groups[k])})</h3><p class="quote">{e(g[0]["instruction"])}'
                   f"</p><p>history frames (in order) + current view → the next chunk.</p>{common}{tab}"
                   + more(len(groups[k]) - len(g), "samples"))
    out.append(more(len(groups) - MAX_RECORDS, "records with VLN samples"))
    if not any(out):
        return ('<p class="muted">No samples: <code>build-ids</code> / <code>build-vln</code> have not run on '
                "this dataset.</p>")
    return "".join(out)


def scene_walls(row: Mapping[str, Any]) -> tuple[list[Rect], list[Rect]] | None:
    """The walls and landmark blocks of a synthetic episode's floor plan (the scene it was rendered
    in, regenerated from its id); None for other sources."""
    if str(row["source"]).split("/")[0] != "synthetic":  # synthetic, or a mixture's synthetic/<input>
        return None
    from navida_data.errors import InputError
    from navida_data.world.floorplan import wall_rects
    from navida_data.world.scene import load_scene

    try:
        plan = load_scene(str(row["scene_id"]))[0]
    except InputError:
        return None
    return wall_rects(plan)


def episode_page(ep: EpisodeData, thumbs: Mapping[int, str], replay: dict[str, Any] | None,
                 prev_href: str | None, next_href: str | None) -> str:
    row = ep.row
    units = Units(row["forward_m"], row["turn_deg"])
    poses = row["poses"] or []
    goal = None
    info: dict[str, Any] = {}
    if row.get("info"):
        try:
            info = json.loads(row["info"])
            g = info.get("goal")
            goal = g if isinstance(g, list) and len(g) == 3 else None
        except (json.JSONDecodeError, AttributeError):
            goal = None
    gt = ep.gt_locations
    walls = scene_walls(row)
    svg, px = path_svg(poses, gt, goal, walls) if poses else ("", [])
    nav = ('<nav><a href="../index.html#episodes">← overview</a>'
           + (f'<a href="{e(prev_href)}">‹ previous</a>' if prev_href else "")
           + (f'<a href="{e(next_href)}">next ›</a>' if next_href else "") + "</nav>")
    facts = {"source / split": f"{row['source']} / {row['split']}", "scene": row["scene_id"],
             "trajectory id": row.get("trajectory_id") or "", "input episodes": ", ".join(row["source_episode_ids"]),
             "actions": len(row["actions"]), "frames": row["num_frames"],
             "units": f"{units.forward_m:g} m forward, {units.turn_deg:g} deg turn"}
    instr = "".join(f'<li><span class="quote">{e(i["text"])}</span> <span class="muted">({e(i["language"])}'
                    f'{", id " + e(i["instruction_id"]) if i.get("instruction_id") else ""})</span></li>'
                    for i in row["instructions"][:MAX_INSTRUCTIONS]) or \
        '<li class="muted">none (no language for this episode)</li>'
    if not poses:
        path_html = '<p class="muted">This episode has no poses.</p>'
    else:
        legend = ('<ul class="legend"><li><span class="sw traj"></span>agent poses (a tick shows the heading)</li>'
                  '<li><span class="sw start"></span>start</li><li><span class="sw end"></span>end</li>'
                  + ('<li><span class="sw gt"></span>gt locations (VLN-CE)</li>' if gt else "")
                  + ('<li><span class="sw wall"></span>walls and <span class="sw block"></span>landmark blocks '
                     '(the scene\'s floor plan)</li>' if walls else "")
                  + ('<li><span class="sw goal"></span>goal</li>' if goal else "") + "</ul>")
        rep = ""
        if replay is not None:
            cls = "ok" if replay["ok"] else "bad"
            rep = (f'<p class="{cls}">Replay from the start pose against the gt locations: max deviation '
                   f'{replay["max_m"]:.3f} m, mean {replay["mean_m"]:.3f} m'
                   + (f' — {e(replay["message"])}' if replay.get("message") else "") + "</p>")
        path_html = (f'<div class="cols"><div>{svg}</div><div>{legend}{rep}<p class="muted">Hover a frame of the '
                     "filmstrip to mark its pose on the path.</p></div></div>")
    body = (f"<header>{nav}<h1>{e(row['episode_id'])}</h1></header>"
            '<p class="facts">' + "".join(f"<span><b>{e(k)}</b> {num(v)}</span>" for k, v in facts.items()) + "</p>"
            f'<section><h2>Instructions</h2><ol class="instructions">{instr}</ol>'
            f'{more(len(row["instructions"]) - MAX_INSTRUCTIONS, "instructions")}</section>'
            "<section><h2>Timeline</h2><p>"
            + ("Frame <i>k</i> is the view before action <i>k</i>. Below the frames, " if ep.frames else
               "This episode has no frames: the timeline shows its actions. Below them, ")
            + "the HPAC chunks of each pass (VLN and IDS chunk independently); a bar spans the actions of its "
            "chunk.</p>"
            f"{_timeline(ep, thumbs, px, units)}</section>"
            f"<section><h2>Path on the floor plane</h2>{path_html}</section>"
            + (_robot_section(row, info) if is_logged(row, info) else "")
            + f"<section><h2>Samples</h2>{_samples(ep, thumbs)}</section>")
    return page(f"{row['episode_id']} · navida-data report", body, depth=1)
