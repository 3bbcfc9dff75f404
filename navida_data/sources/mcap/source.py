"""``ingest mcap``: robot logs (MCAP files, rosbag2 directories) become trajectories of atomic actions.

Planning (main process) reads each log once, linearly (:mod:`~navida_data.sources.mcap.logs`):
it decodes the pose messages, notes only the time and location of each image message, picks
the topics (by schema when not given; odometry first among poses; a JSON topic with ``x, y, theta``
or ``x, y, yaw`` fields is a planar pose topic), picks one clock for everything (``header.stamp``
when the images and poses all carry it and it keeps in step with the log time: a header clock
that steps back, or jumps by more than :data:`CLOCK_JUMP_S` either way, makes ``auto`` use the
log time, with a note, and ``--clock header`` an error), and discretises the pose track
(:mod:`navida_data.core.discretise`; a span of poses with a NaN or infinite field is rejected as
``non_finite_pose`` and cuts the track). Each resulting episode is a task; its worker reads back
only the image messages the episode uses (observation ``k`` is the image nearest in time to the
time at which the robot was at step ``k``'s pose), so memory stays bounded whatever the log's
size. Steps without an image within half a frame period are trimmed at the ends and split the
episode inside (``<id>.0``, ``<id>.1``, ...; the count is in each row's ``info.steps_trimmed``
and the log's notes); only an episode none of whose steps has an image is rejected
(``missing_frames``). Raw images are encoded to JPEG once (quality 95). What planning found in
each log (topics, clock, notes, steps trimmed, each damaged region) is kept in the manifest's
ingest entry (``logs``) and in each row's ``info``.

Poses are stored in the Habitat convention (y up, yaw about +y; the ROS odometry frame rotated by
:func:`~navida_data.sources.mcap.topics.ros_to_habitat`): the robot's recorded pose at each step
(interpolated between samples), with its time. An input episode is one segment of a log's pose
track with motion in it; a segment without motion is listed in ``rejects.jsonl`` as ``no_motion`` (a selection, not bad
input). Without an instruction the episodes have none and yield IDS triplets only.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from mcap.records import Channel, Schema

from navida_data.core.actions import Action, Units
from navida_data.core.discretise import (
    BACKWARD_M,
    Steps,
    Track,
    build_steps,
    clock_jumps,
    discretise,
    frame_runs,
    gap_threshold_s,
    nearest_frames,
    non_finite_runs,
    split_track,
)
from navida_data.errors import ConfigError, InputError
from navida_data.sources.base import Frame, Group, Loaded, PlannedSource, fingerprint_file
from navida_data.sources.frames import FrameCheck
from navida_data.sources.images import check_image
from navida_data.sources.mcap.decode import Decoder, Unsupported, cdr_leading_stamp, cdr_pose, decoder_for
from navida_data.sources.mcap.logs import Loc, Problem, Scan, describe_topics, log_files, read_messages
from navida_data.sources.mcap.topics import (
    IMAGE_SCHEMAS,
    INSTRUCTION_SCHEMAS,
    JPEG_QUALITY,
    POSE_PREFERENCE,
    POSE_SCHEMAS,
    TFChain,
    has_planar_fields,
    image_bytes,
    image_stamp,
    instruction_text,
    pose_sample,
    ros_to_habitat,
)
from navida_data.sources.options import option
from navida_data.storage.model import TrajectoryRow, instruction, trajectory_row


class Clock(StrEnum):
    """The clock of a log's poses and images: ``header`` (``header.stamp``), ``log`` (the log
    time), or ``auto`` (header when the pose and image messages all carry one)."""

    auto = "auto"
    header = "header"
    log = "log"


CLOCK_JUMP_S = 0.5
"""A header clock whose offset from the log time changes by more than this (or that steps back) is not used."""
PLANAR_FIELDS = (("x", "y", "theta"), ("x", "y", "yaw"))
"""The field names a JSON planar pose topic is recognised by without --pose-fields."""
CDR_POSE_KINDS = ("odometry", "pose_stamped", "pose_with_covariance")


@dataclass(frozen=True)
class McapConfig:
    """logs: MCAP files or rosbag2 directories (one dataset; an episode never spans two logs;
    :class:`McapSource` checks that they are)."""

    logs: tuple[Path, ...] = option(argument=True, min_items=1, min_length=1,
                                    help="MCAP files or rosbag2 directories (metadata.yaml + *.mcap); several "
                                         "logs are one dataset.")
    image_topic: str | None = option(None, help="Camera topic (default: found by schema).", min_length=1)
    pose_topic: str | None = option(None, help="Pose topic (default: found by schema, odometry first).",
                                    min_length=1)
    pose_fields: tuple[str, str, str] | None = option(None, min_length=1,
                                                      help="x,y,yaw field names of a JSON planar pose topic, e.g. "
                                                           "x,y,theta (ROS frame: x forward, y left).")
    clock: Clock = option(Clock.auto, help="header (header.stamp) or log (log time); default: header when "
                                           "images and poses all carry it.")
    instruction: str | None = option(None, help="Instruction of every episode (none: IDS only).", min_length=1)
    instruction_topic: str | None = option(None, min_length=1, help="std_msgs/String or JSON topic with the "
                                           "instruction (the last one before each episode).")
    forward_m: float = option(0.25, help="Metres per FORWARD.", gt=0.0)
    turn_deg: float = option(15.0, help="Degrees per TURN.", gt=0.0, le=180.0)
    max_gap_s: float | None = option(None, gt=0.0, help="Split episodes at time gaps longer than this "
                                     "(default: max(0.5 s, 5x the median pose interval)).")
    max_deviation_m: float = option(0.2, gt=0.0, help="Reject an episode whose discretised agent strays "
                                    "further from the recorded track.")
    split: str = option("train", help="The split of every episode.", min_length=1)
    jpeg_quality: int = option(JPEG_QUALITY, help="JPEG quality of raw images encoded once.", ge=1, le=100)
    check: FrameCheck = option(default_factory=FrameCheck, group=True)

    def __post_init__(self) -> None:
        if not self.logs:
            raise ConfigError("ingest mcap: give at least one LOG.mcap or rosbag2 directory")
        try:
            object.__setattr__(self, "clock", Clock(self.clock))
        except ValueError:
            raise ConfigError(f"--clock must be header or log (or auto), got {self.clock!r}") from None
        if self.instruction is not None and self.instruction_topic is not None:
            raise ConfigError("give --instruction or --instruction-topic, not both")
        if self.instruction is not None and not self.instruction.strip():
            raise ConfigError("--instruction is empty")
        if self.pose_fields is not None and len(self.pose_fields) != 3:
            raise ConfigError(f"--pose-fields takes three names x,y,yaw, got {self.pose_fields}")
        if self.max_gap_s is not None and not self.max_gap_s > 0:
            raise ConfigError(f"--max-gap-s must be > 0, got {self.max_gap_s}")
        if not self.max_deviation_m > 0:
            raise ConfigError(f"--max-deviation-m must be > 0, got {self.max_deviation_m}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        Units(self.forward_m, self.turn_deg)

    @property
    def units(self) -> Units:
        return Units(self.forward_m, self.turn_deg)


@dataclass(frozen=True)
class McapEpisode:
    """One planned episode: its row (without frames) and where its images are."""

    file: str
    episode_id: str
    row: TrajectoryRow
    files: tuple[str, ...]
    frame_locs: tuple[Loc, ...]
    image_kind: str | None
    channel: Channel | None
    schema: Schema | None

    @property
    def line(self) -> None:
        return None


Key = tuple[int, int]
"""A channel of a log: (file index, channel id)."""


@dataclass
class _Topic:
    key: Key
    topic: str
    kind: str
    t_header: list[int | None] = field(default_factory=list)
    t_log: list[int] = field(default_factory=list)
    poses: list[tuple[float, float, float, float]] = field(default_factory=list)
    locs: list[Loc] = field(default_factory=list)
    errors: int = 0
    fields: tuple[str, str, str] | None = None


@dataclass
class LogScan:
    """What the one linear pass over a log found (:meth:`McapSource._scan`): the pose, image and
    instruction topics with their samples, the messages per channel, the channels that cannot be
    decoded (why), the instruction messages (log time, text) and the JSON topics that looked like
    planar poses but are not (their fields)."""

    scan: Scan
    topics: dict[Key, _Topic]
    counts: dict[Key, int]
    unsupported: dict[Key, str]
    instructions: list[tuple[int, str]]
    json_candidates: dict[str, list[str]]


@dataclass(frozen=True)
class PoseTrack:
    """A log's pose track on its clock, in time order: x, z, yaw in the Habitat convention, each
    sample's height (Habitat y) and its log time (the instruction rule reads log times)."""

    track: Track
    heights: np.ndarray
    t_log: np.ndarray


@dataclass(frozen=True)
class ImageTimes:
    """An image topic's frame times, sorted, on the log's clock."""

    topic: str
    t_ns: np.ndarray

    @property
    def half_period_ns(self) -> float:
        return float(np.median(np.diff(self.t_ns))) / 2 if len(self.t_ns) > 1 else math.inf

    def nearest(self, t_ns: np.ndarray) -> np.ndarray:
        return nearest_frames(t_ns, self.t_ns, self.half_period_ns)

    def pieces(self, step_t: np.ndarray) -> tuple[list[tuple[int, int]], str]:
        """Runs ``[a, b]`` of steps (before each action; the last is the STOP's) that have an image
        within half a frame period and hold an action besides STOP, and why any step was left out."""
        idx = self.nearest(step_t[:-1])
        missing = np.nonzero(idx < 0)[0]
        why = ""
        if len(missing):
            k = int(missing[0])
            why = (f"{len(missing)} steps have no image on {self.topic} within half a frame period "
                   f"({self.half_period_ns / 1e6:.1f} ms), the first step {k} at t = {int(step_t[k])} ns")
        return [(a, b) for a, b in frame_runs(idx) if b > a], why


@dataclass(frozen=True)
class _Frames(ImageTimes):
    """The image topic of a log: its frame times and where each frame is (read back by the worker)."""

    locs: list[Loc]
    kind: str
    channel: Channel
    schema: Schema | None


@dataclass(frozen=True)
class BuiltEpisode:
    """One episode built from a pose track: its row (without frames) and, for each of its steps,
    the index of its image in the :class:`ImageTimes` (none without images)."""

    episode_id: str
    row: TrajectoryRow
    frames: tuple[int, ...]


@dataclass
class BuiltLog:
    """The episodes of a log's pose track, in order, each rejected stretch an :class:`InputError`
    in its place; the steps trimmed for want of an image and a note for each episode that lost some."""

    items: list[BuiltEpisode | InputError] = field(default_factory=list)
    trimmed_steps: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def episodes(self) -> int:
        return sum(isinstance(b, BuiltEpisode) for b in self.items)


@dataclass
class LogPlan:
    """What planning found in one log (printed by the CLI, kept in each episode's info)."""

    log: str
    pose_topic: str
    pose_kind: str
    image_topic: str | None
    clock: str
    messages: int
    problems: list[Problem]
    episodes: int = 0
    notes: list[str] = field(default_factory=list)
    pose_samples: int = 0
    span_ns: tuple[int, int] = (0, 0)
    trimmed_steps: int = 0

    def record(self) -> dict[str, Any]:
        """What the manifest keeps of the log: topics, clock, notes, trimming and every damaged region."""
        return {"log": self.log, "pose_topic": self.pose_topic, "image_topic": self.image_topic, "clock": self.clock,
                "messages": self.messages, "episodes": self.episodes, "trimmed_steps": self.trimmed_steps,
                "notes": list(self.notes), "damage": [p.record() for p in self.problems]}


class McapSource(PlannedSource):
    name = "mcap"

    def __init__(self, cfg: McapConfig) -> None:
        super().__init__()
        for p in cfg.logs:  # each log is a file or a rosbag2 directory (a ConfigError names it)
            log_files(p)
        self.cfg = cfg
        self.plans: list[LogPlan] = []

    def config(self) -> dict[str, Any]:
        c = self.cfg
        return {"source": self.name, "logs": [str(p) for p in c.logs], "image_topic": c.image_topic,
                "pose_topic": c.pose_topic, "pose_fields": list(c.pose_fields) if c.pose_fields else None,
                "clock": c.clock, "instruction": c.instruction, "instruction_topic": c.instruction_topic,
                "forward_m": c.forward_m, "turn_deg": c.turn_deg, "max_gap_s": c.max_gap_s,
                "max_deviation_m": c.max_deviation_m, "split": c.split, "jpeg_quality": c.jpeg_quality,
                "max_pixels": c.check.max_pixels, "verify_images": c.check.verify}

    def fingerprints(self) -> dict[str, str]:
        return {str(f): fingerprint_file(f) for p in self.cfg.logs for f in log_files(p)}

    def log_report(self) -> list[dict[str, Any]]:
        """Per log: the topics and clock used, notes, steps trimmed and damage (kept in the manifest)."""
        self.tasks()
        return [p.record() for p in self.plans]

    def log_plans(self) -> list[LogPlan]:
        """What planning found in each log (the topics, the clock, the damage), planning first."""
        self.tasks()
        return self.plans

    def _plan(self) -> Iterator[tuple[str, str, Any, Any] | InputError]:
        plans: list[LogPlan] = []
        stems: dict[str, int] = {}
        for log in self.cfg.logs:
            stem = log.name.removesuffix(".mcap") if log.is_file() else log.name
            k = stems.get(stem, 0)
            stems[stem] = k + 1
            plan, items = self.plan_log(log, stem if k == 0 else f"{stem}.{k}")
            plans.append(plan)
            for it in items:
                yield it if isinstance(it, InputError) else (it.episode_id, it.episode_id, None, it)
        self.plans = plans

    # -- one log -------------------------------------------------------------------------------
    def _scan(self, files: list[Path]) -> LogScan:
        """One linear pass: pose samples of every pose candidate, time and location of every image."""
        scan = Scan(files)
        topics: dict[Key, _Topic | None] = {}
        decoders: dict[Key, Decoder | None] = {}
        counts: dict[Key, int] = {}
        chain = TFChain()
        instructions: list[tuple[int, str]] = []
        unsupported: dict[Key, str] = {}
        candidates: dict[str, list[str]] = {}

        def decoder(key: Key) -> Decoder | None:
            if decoders.get(key) is None and key not in unsupported:
                ch = scan.channels[key]
                try:
                    decoders[key] = decoder_for(ch, scan.schema_of(key[0], ch))
                except Unsupported as e:
                    unsupported[key] = str(e)
            return decoders.get(key)

        for loc, cid, log_time, data in scan.messages():
            key = (loc[0], cid)
            counts[key] = counts.get(key, 0) + 1
            if key not in topics:
                topics[key] = self._classify(scan, key)
                decoders[key] = None
            t = topics[key]
            if t is None:
                continue
            if t.kind == "instruction":
                dec = decoder(key)
                try:
                    text = instruction_text(dec(data)) if dec is not None else None
                except Exception:
                    text = None
                if text:
                    instructions.append((log_time, text))
                continue
            if t.kind in IMAGE_SCHEMAS.values():
                if scan.channels[key].message_encoding == "cdr":
                    stamp = cdr_leading_stamp(data)
                else:
                    dec = decoder(key)
                    try:
                        stamp = image_stamp(t.kind, dec(data)) if dec is not None else None
                    except Exception:
                        t.errors += 1
                        continue
                t.t_header.append(stamp)
                t.t_log.append(log_time)
                t.locs.append(loc)
                continue
            if t.kind in CDR_POSE_KINDS and scan.channels[key].message_encoding == "cdr":
                fast = cdr_pose(t.kind, data)
                if fast is not None:
                    t.t_header.append(fast[0])
                    t.t_log.append(log_time)
                    t.poses.append(fast[1])
                    continue
            dec = decoder(key)
            if dec is None:
                continue
            samples = self._pose_samples(t, dec, data, chain, candidates)
            if samples is None:
                topics[key] = None
                continue
            if t.kind == "tf_static":
                continue
            for stamp, pose in samples:
                t.t_header.append(stamp)
                t.t_log.append(log_time)
                t.poses.append(pose)
        found = {k: v for k, v in topics.items() if v is not None}
        return LogScan(scan, found, counts, unsupported, instructions, candidates)

    def _pose_samples(self, t: _Topic, dec: Decoder, data: Any, chain: TFChain,
                      candidates: dict[str, list[str]]) -> list[Any] | None:
        """The pose samples of one message (none when it cannot be read: counted in ``t.errors``), or
        None when a JSON topic turns out to hold no planar pose (its fields go to ``candidates``)."""
        cfg = self.cfg
        try:
            msg = dec(data)
            if t.kind in ("tf", "tf_static"):
                return list(chain.add(msg))
            if t.kind == "planar_json?":
                t.fields = next((f for f in ([cfg.pose_fields] if cfg.pose_fields else PLANAR_FIELDS)
                                 if has_planar_fields(msg, f)), None)
                if t.fields is None:
                    candidates[t.topic] = sorted(msg) if isinstance(msg, dict) else []
                    return None
                t.kind = "planar_json"
                return [s for s in [pose_sample(t.kind, msg, t.fields)] if s is not None]
            s = pose_sample(t.kind, msg, t.fields or cfg.pose_fields)
            return [s] if s is not None else []
        except Exception:
            t.errors += 1
            return []

    def _classify(self, scan: Scan, key: Key) -> _Topic | None:
        cfg = self.cfg
        ch = scan.channels.get(key)
        if ch is None:
            return None
        s = scan.schema_of(key[0], ch)
        sname = s.name if s is not None else ""
        if ch.topic == cfg.instruction_topic:
            return _Topic(key, ch.topic, "instruction")
        if cfg.image_topic in (None, ch.topic) and sname in IMAGE_SCHEMAS:
            return _Topic(key, ch.topic, IMAGE_SCHEMAS[sname])
        if sname in POSE_SCHEMAS:
            kind = POSE_SCHEMAS[sname]
            if kind == "tf" and ch.topic.endswith("tf_static"):
                return _Topic(key, ch.topic, "tf_static") if cfg.pose_topic in (None, "/tf") else None
            if cfg.pose_topic in (None, ch.topic):
                return _Topic(key, ch.topic, kind)
            return None
        if ch.message_encoding == "json" and cfg.pose_topic in (None, ch.topic) and sname not in IMAGE_SCHEMAS:
            return _Topic(key, ch.topic, "planar_json?")
        if cfg.instruction_topic is None and sname in INSTRUCTION_SCHEMAS and ch.topic.endswith("instruction"):
            return _Topic(key, ch.topic, "instruction")
        return None

    def _pick_topics(self, file: str, found: LogScan) -> tuple[_Topic, _Topic | None, list[str]]:
        cfg, scan, topics = self.cfg, found.scan, found.topics
        listing = describe_topics(scan, found.counts)
        poses = [t for t in topics.values() if t.kind in POSE_PREFERENCE and t.poses]
        if not poses:
            why = [f"{scan.channels[k].topic}: {v}" for k, v in found.unsupported.items()]
            want = " / ".join(",".join(p) for p in ([cfg.pose_fields] if cfg.pose_fields else PLANAR_FIELDS))
            why += [f"JSON topic {t} has fields {', '.join(f) or 'none'}, not {want}: give --pose-fields X,Y,YAW"
                    for t, f in found.json_candidates.items()]
            wanted = f"pose topic {cfg.pose_topic!r}" if cfg.pose_topic else "pose topic (" + ", ".join(
                POSE_SCHEMAS) + ", or a JSON topic with fields " + (
                ",".join(cfg.pose_fields) if cfg.pose_fields else " or ".join(",".join(p) for p in PLANAR_FIELDS)) + ")"
            raise InputError(file, f"no usable {wanted}{' (' + '; '.join(why) + ')' if why else ''}; the log has: "
                             f"{listing}", kind="no_pose_topic")
        poses.sort(key=lambda t: (POSE_PREFERENCE.index(t.kind), -len(t.poses), t.topic))
        images = sorted((t for t in topics.values() if t.kind in IMAGE_SCHEMAS.values() and t.locs),
                        key=lambda t: (-len(t.locs), t.topic))
        if cfg.image_topic is not None and not images:
            raise InputError(file, f"no usable image topic {cfg.image_topic!r}; the log has: {listing}",
                             kind="no_image_topic")
        notes = []
        if len(poses) > 1:
            notes.append(f"pose candidates {[t.topic for t in poses]}: used {poses[0].topic}")
        if len(images) > 1:
            notes.append(f"image candidates {[t.topic for t in images]}: used {images[0].topic}")
        return poses[0], (images[0] if images else None), notes

    def _pick_clock(self, file: str, pose: _Topic, image: _Topic | None) -> tuple[str, list[str]]:
        """``header`` when the images and poses all carry stamps that keep in step with the log time
        (a header clock that steps back, or jumps by more than :data:`CLOCK_JUMP_S` against the log
        time, would cut and reorder the track), else ``log``."""
        cfg = self.cfg
        tops = [t for t in (pose, image) if t is not None]
        missing = [t.topic for t in tops if any(s is None for s in t.t_header)]
        jumps = [] if missing else [(t.topic, j) for t in tops for j in clock_jumps(
            np.array(t.t_header, dtype=np.int64), np.array(t.t_log, dtype=np.int64), int(CLOCK_JUMP_S * 1e9))[:1]]
        why = ""
        if jumps:
            topic, (i, step) = jumps[0]
            why = (f"the header stamps of {topic} {'step back' if step < 0 else 'jump forward'} by "
                   f"{abs(step) / 1e9:.3f} s against the log time at message {i}")
        if cfg.clock == "header" and missing:
            raise InputError(file, f"--clock header, but {' or '.join(missing)} has messages without a header stamp; "
                             f"use --clock log", kind="no_header_clock")
        if cfg.clock == "header" and jumps:
            raise InputError(file, f"--clock header, but {why}; use --clock log", kind="clock_jump")
        if cfg.clock != "auto":
            return cfg.clock, []
        if jumps:
            return "log", [f"{why}: log clock used"]
        return ("log" if missing else "header"), []

    def plan_log(self, log: Path, stem: str) -> tuple[LogPlan, list[McapEpisode | InputError]]:
        """Plan one log: scan it once, choose its topics and clock, build its episodes; returns what
        planning found in it and its episodes (each rejected stretch an :class:`InputError`)."""
        cfg = self.cfg
        file = str(log)
        files = log_files(log)
        found = self._scan(files)
        pose, image, notes = self._pick_topics(file, found)
        clock, clock_notes = self._pick_clock(file, pose, image)
        scan = found.scan
        plan = LogPlan(file, pose.topic, pose.kind, image.topic if image else None, clock,
                       sum(found.counts.values()), list(scan.problems), notes=notes + clock_notes)
        poses = pose_track(pose, clock)
        plan.pose_samples, plan.span_ns = len(poses.track), (int(poses.track.t_ns[0]), int(poses.track.t_ns[-1]))
        frames = None
        if image is not None:
            it = _times(image, clock)
            iorder = np.argsort(it, kind="stable")
            ch = scan.channels[image.key]
            frames = _Frames(image.topic, it[iorder], [image.locs[i] for i in iorder], image.kind, ch,
                             scan.schema_of(image.key[0], ch))
        info = {"log": file, "clock": clock, "pose_topic": pose.topic, "image_topic": plan.image_topic,
                "gap_s": gap_threshold_s(poses.track.t_ns, cfg.max_gap_s), "log_notes": plan.notes,
                "log_problems": [p.message for p in plan.problems], "damage": [p.record() for p in plan.problems]}
        built = build_episodes(poses, frames, sorted(found.instructions, key=lambda x: x[0]), cfg,
                               stem=stem, file=file, clock=clock, info=info)
        plan.episodes, plan.trimmed_steps = built.episodes, built.trimmed_steps
        plan.notes.extend(built.notes)  # the rows' info["log_notes"] is this list: it ends with them
        names = tuple(str(f) for f in files)
        out: list[McapEpisode | InputError] = []
        for b in built.items:
            if isinstance(b, InputError):
                out.append(b)
            elif frames is None:
                out.append(McapEpisode(file, b.episode_id, b.row, names, (), None, None, None))
            else:
                out.append(McapEpisode(file, b.episode_id, b.row, names, tuple(frames.locs[i] for i in b.frames),
                                       frames.kind, frames.channel, frames.schema))
        return plan, out

    # -- worker ----------------------------------------------------------------------------------
    def load_group(self, task: Group) -> Loaded:
        ep: McapEpisode = task.entries[0]
        from navida_data.sources.base import Episode

        if not ep.frame_locs:
            return Loaded(Episode(ep.row.copy(), [], origin=ep.file), [], 1)
        assert ep.channel is not None and ep.image_kind is not None
        try:
            data = read_messages([Path(f) for f in ep.files], list(dict.fromkeys(ep.frame_locs)))
            dec = decoder_for(ep.channel, ep.schema)
            done: dict[Loc, Frame] = {}
            frames = []
            for k, loc in enumerate(ep.frame_locs):
                if loc not in done:
                    try:
                        img = image_bytes(ep.image_kind, dec(data[loc]), self.cfg.jpeg_quality)
                    except (ValueError, KeyError, TypeError) as e:
                        raise InputError(ep.file, f"image for step {k} cannot be read: {e}", ep.episode_id,
                                         kind="bad_image") from e
                    done[loc] = check_image(img, ep.file, ep.episode_id, self.cfg.check.max_pixels,
                                            self.cfg.check.verify)
                f = done[loc]
                frames.append(Frame(k, f.image, f.format, f.width, f.height))
        except (InputError, Unsupported) as e:
            err = e if isinstance(e, InputError) else InputError(ep.file, str(e), ep.episode_id, kind="bad_image")
            return Loaded(None, [err], 1)
        return Loaded(Episode(ep.row.copy(), frames, origin=ep.file), [], 1)


def _times(t: _Topic, clock: str) -> np.ndarray:
    return np.array(t.t_header if clock == "header" else t.t_log, dtype=np.int64)


def pose_track(t: _Topic, clock: str) -> PoseTrack:
    """A pose topic's samples as a track on ``clock``, in time order (stable for equal times)."""
    pt = _times(t, clock)
    order = np.argsort(pt, kind="stable")
    hab = np.array([ros_to_habitat(*p) for p in t.poses], dtype=np.float64)[order]
    track = Track(pt[order], hab[:, 0], hab[:, 2], hab[:, 3])
    return PoseTrack(track, hab[:, 1], np.array(t.t_log, dtype=np.int64)[order])


def build_episodes(poses: PoseTrack, images: ImageTimes | None, instructions: list[tuple[int, str]],
                   cfg: McapConfig, *, stem: str, file: str, clock: str, info: dict[str, Any]) -> BuiltLog:
    """The episodes of one pose track, a pure function (no file is read): spans of poses with a NaN
    or infinite field are rejected, the track is split and discretised, each episode's steps are
    matched to the nearest image (steps without one trim the episode at its ends and split it
    inside), its instruction chosen (:func:`episode_instruction`). A stretch without motion, a
    replay that strays or does not converge, or an episode none of whose steps has an image is an
    :class:`InputError` in its place. ``instructions`` are (log time, text) in time order; ``info``
    goes into every row's ``info``; ``stem`` names the episodes, ``file`` and ``clock`` the errors."""
    track = poses.track
    out = BuiltLog()
    for a, b in non_finite_runs(track):
        bad = [n for n, v in (("x", track.x), ("z", track.z), ("yaw", track.yaw)) if not np.isfinite(v[a:b]).all()]
        out.items.append(InputError(file, f"poses {a}..{b - 1} (t = {int(track.t_ns[a])}..{int(track.t_ns[b - 1])} "
                                    f"ns, {clock} clock) have a NaN or infinite {'/'.join(bad)}: that span is dropped",
                                    f"{stem}-nonfinite-{a}", kind="non_finite_pose"))
    plans = {(p.segment.start, p.segment.end): p for p in discretise(track, cfg.units, cfg.max_gap_s, BACKWARD_M)}
    n = 0
    for seg in split_track(track, cfg.max_gap_s, BACKWARD_M):
        eid = f"{stem}-{n:03d}"
        ep = plans.get((seg.start, seg.end))
        if ep is None:
            dur = (track.t_ns[seg.end - 1] - track.t_ns[seg.start]) / 1e9
            out.items.append(InputError(file, f"poses {seg.start}..{seg.end - 1} ({dur:.2f} s) show no motion of half "
                                        f"a step or half a turn: no actions", f"{stem}-still-{seg.start}",
                                        kind="no_motion"))
            continue
        n += 1
        rep = ep.replay
        if not rep.converged:
            out.items.append(InputError(file, f"the replay did not reach the end of the track in {len(rep.actions)} "
                                        f"actions", eid, kind="no_convergence"))
            continue
        if rep.max_deviation_m > cfg.max_deviation_m:
            out.items.append(InputError(file, f"the discretised agent strays up to {rep.max_deviation_m:.3f} m from "
                                        f"the recorded track (limit --max-deviation-m {cfg.max_deviation_m})", eid,
                                        kind="deviation"))
            continue
        steps = build_steps(track, poses.heights, rep)
        pieces, why = [(0, len(rep.actions) - 1)], ""
        if images is not None:
            pieces, why = images.pieces(steps.t_ns)
            if not pieces:
                out.items.append(InputError(file, f"{why} ({clock} clock): no step of the episode has an image",
                                            eid, kind="missing_frames"))
                continue
        text = episode_instruction(cfg, instructions, int(poses.t_log[seg.start]), int(poses.t_log[seg.end - 1]))
        for p, (a, b) in enumerate(pieces):
            pid = eid if len(pieces) == 1 else f"{eid}.{p}"
            out.items.append(_episode(cfg, pid, stem, steps, ep, (a, b), images, text, info, seg))
        trimmed = len(rep.actions) - sum(bb - aa + 1 for aa, bb in pieces)
        if trimmed:
            out.trimmed_steps += trimmed
            out.notes.append(f"{eid}: {trimmed} steps without an image trimmed ({why}); kept as "
                             f"{len(pieces)} episode{'s' if len(pieces) > 1 else ''}")
    return out


def episode_instruction(cfg: McapConfig, instructions: list[tuple[int, str]], t0: int, t1: int) -> str | None:
    """An episode's instruction: ``--instruction``; with an instruction topic (or, without
    ``--instruction``, instruction messages found), the last message at or before the episode's
    first pose (log time ``t0``), else the first one during it (up to ``t1``), else none."""
    text = cfg.instruction.strip() if cfg.instruction else None
    if cfg.instruction_topic is not None or (text is None and instructions):
        before = [x for x in instructions if x[0] <= t0]
        during = [x for x in instructions if t0 < x[0] <= t1]
        pick = before[-1] if before else (during[0] if during else None)
        text = pick[1] if pick else None
    return text


def _episode(cfg: McapConfig, eid: str, stem: str, steps: Steps, ep: Any, span: tuple[int, int],
             images: ImageTimes | None, text: str | None, common: dict[str, Any], seg: Any) -> BuiltEpisode:
    """The episode of steps ``a..b`` (``span``) of a discretised stretch, ending with STOP at step ``b``."""
    a, b = span
    rep, units = ep.replay, cfg.units
    ks = list(range(a, b + 1)) + [b]
    actions = [*rep.actions[a:b], int(Action.STOP)]
    idx: tuple[int, ...] = ()
    frame_t: list[int] = []
    if images is not None:
        found = images.nearest(steps.t_ns[ks])
        idx = tuple(int(i) for i in found)
        frame_t = [int(images.t_ns[i]) for i in found]
    info = {**common, "segment_ns": [int(steps.track.t_ns[seg.start]), int(steps.track.t_ns[seg.end - 1])],
            "ended_by": seg.ended_by, "path_length_m": round(ep.path_length_m, 6),
            "max_deviation_m": round(rep.max_deviation_m, 6), "frame_timestamps_ns": frame_t or None,
            "agent_poses": [[round(x, 6) for x in rep.agent[k]] for k in ks],
            "steps_trimmed": {"start": a, "end": len(rep.actions) - 1 - b} if (a or b < len(rep.actions) - 1)
            else None}
    row = trajectory_row(
        episode_id=eid, source=McapSource.name, split=cfg.split, scene_id=stem, trajectory_id=eid,
        source_episode_ids=[eid], instructions=[instruction(text, eid)] if text else [], actions=actions,
        poses=[{"x": steps.x[k], "y": steps.y[k], "z": steps.z[k], "yaw": steps.yaw[k]} for k in ks],
        timestamps_ns=[int(steps.t_ns[k]) for k in ks], num_frames=len(idx),
        forward_m=units.forward_m, turn_deg=units.turn_deg, info=info)
    return BuiltEpisode(eid, row, idx)
