"""A run's recording: what is recorded in which channel, and reading it back.

:func:`writer_for` makes the run's writer: the rows' columns (the CSV's
columns of rtctl.runtime.telemetry, then the driver's FEEDBACK and the
controller's PROBES per joint), in the format telemetry.format names (MCAP,
rtctl.runtime.mcapfile, or CSV), with the run's metadata and config.

:func:`open_recording` gives the rows as one float64 array with the CSV's
column names, whichever the format, so export, plots and reports read both
alike.  An MCAP file is read by scanning its records (mcap's StreamReader),
not through its index: a file cut short by a crash has no index, and is read
up to its last whole chunk (``complete`` is False then).  The chunks rtctl
writes hold one fixed-size record per tick, so a chunk is decoded as one
numpy view, not message by message.
"""
from __future__ import annotations

import dataclasses
import json
import os
import struct
import time
from dataclasses import dataclass, field

import numpy as np
import yaml
import zstandard
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Metadata, Schema
from mcap.stream_reader import StreamReader

import rtctl
from rtctl.model.errors import RtctlError
from rtctl.runtime.loop import EXTRA_COLUMNS
from rtctl.runtime.mcapfile import MAGIC, RUN_METADATA, McapEncoder, Topic, frame_dtype, topics_for
from rtctl.runtime.states import STATE_NAMES
from rtctl.runtime.telemetry import (
    JOINT_FIELDS,
    TelemetryConfig,
    TelemetryWriter,
    columns_for,
    joint_columns,
    read_telemetry,
)
from rtctl.runtime.watchdogs import REASONS

SUMMARY_METADATA = "summary"      # the metadata record of the run's summary, at the end of the last file


def columns(driver, controller) -> list[str]:
    """The recorded columns of a run with ``driver`` and ``controller``."""
    n = driver.n_joints
    return (columns_for(n, EXTRA_COLUMNS) + joint_columns(driver.FEEDBACK, n)
            + joint_columns(controller.PROBES, n))


def _groups(driver, controller):
    """(topic, schema, columns, channel metadata) of each MCAP channel."""
    n = driver.n_joints
    per_joint = [f.format(i) for i in range(1, n + 1) for f in JOINT_FIELDS]
    torque = [c for c in per_joint if c.startswith("tau")]
    limits = json.dumps([float(x) for x in driver.torque_limit])
    return [
        ("/rtctl/joint_state", "rtctl/msg/JointState", [c for c in per_joint if not c.startswith("tau")],
         {"units": "q rad, dq rad/s; *_ref the reference, *_meas what the controller saw, *_true the plant's "
                   "state (NaN on hardware)"}),
        ("/rtctl/torque", "rtctl/msg/Torque", torque,
         {"units": "Nm; tau*_cmd the controller's output, tau* applied after the limits", "torque_limit": limits}),
        ("/rtctl/drive", "rtctl/msg/DriveFeedback", joint_columns(driver.FEEDBACK, n),
         {"backend": type(driver).__name__}),
        ("/rtctl/controller", f"rtctl/msg/{type(controller).__name__}Internals",
         joint_columns(controller.PROBES, n), {"controller": controller.name}),
        ("/rtctl/timing", "rtctl/msg/TickTiming", ["wake_us", "compute_us"],
         {"units": "us; wake_us the wake-up latency, compute_us the tick's compute time"}),
        ("/rtctl/lifecycle", "rtctl/msg/Lifecycle", ["state", "fault"],
         {"state": ", ".join(f"{i} {name}" for i, name in enumerate(STATE_NAMES)),
          "fault": "0 none, " + ", ".join(f"{i + 1} {r}" for i, r in enumerate(REASONS))}),
    ]


def writer_for(cfg: TelemetryConfig, run_cfg, driver, controller) -> TelemetryWriter:
    """The writer of ``cfg`` (a run file's telemetry section) for a run of ``run_cfg`` (RunConfig)."""
    names = columns(driver, controller)
    path = os.path.expandvars(cfg.path)
    fmt = cfg.format if cfg.format != "auto" else ("csv" if path.lower().endswith(".csv") else "mcap")
    encoder = None
    if fmt == "mcap":
        run = {"robot": run_cfg.robot.name, "controller": run_cfg.controller.name, "driver": run_cfg.driver.name,
               "trajectory": run_cfg.trajectory.name, "name": run_cfg.name, "clock": run_cfg.loop.clock,
               "period_s": repr(run_cfg.loop.period), "n_joints": str(driver.n_joints),
               "torque_limit": json.dumps([float(x) for x in driver.torque_limit]),
               "rtctl_version": rtctl.__version__,
               "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        encoder = McapEncoder(names, topics_for(names, _groups(driver, controller)), run=run,
                              attachments=[("config.yaml", "application/yaml", _config_text(run_cfg))],
                              chunk_rows=cfg.chunk_rows, compression=cfg.compression)
    return TelemetryWriter.from_config(cfg, names, encoder=encoder)


def _config_text(run_cfg) -> bytes:
    """The run's resolved config as YAML (each section's fields, defaults filled in)."""
    tree = dataclasses.asdict(run_cfg)
    try:
        return yaml.safe_dump(tree, sort_keys=False).encode()
    except yaml.YAMLError:
        return json.dumps(tree, indent=1, default=str).encode()


@dataclass
class Recording:
    """A recording's rows and what the file says about its run.

    ``columns``: the CSV's names, in the CSV's order; ``rows``: (n_rows, n_columns) float64;
    ``run``: the run's metadata (robot, controller, driver, trajectory, period_s, torque_limit,
    ...; empty for a CSV); ``summary``: the run's summary (as ``rtctl run --summary-json``
    writes it) when the file was closed at the end of its run, else None; ``attachments``: name ->
    bytes (``config.yaml``: the run's config); ``complete``: False for a file that ends without its
    summary section (cut short); ``paths``: the files read.
    """

    paths: list[str]
    columns: list[str]
    rows: np.ndarray
    run: dict = field(default_factory=dict)
    summary: dict | None = None
    attachments: dict[str, bytes] = field(default_factory=dict)
    complete: bool = True
    topics: dict[str, list[str]] = field(default_factory=dict)   # MCAP: topic -> its fields

    def column(self, name: str) -> np.ndarray:
        try:
            return self.rows[:, self.columns.index(name)]
        except ValueError:
            raise RtctlError(f"recording {self.paths[0]}: no column {name!r}") from None

    @property
    def n_joints(self) -> int:
        return sum(1 for c in self.columns if c.startswith("q") and c.endswith("_ref"))

    @property
    def faults(self) -> list[dict]:
        return list(self.summary.get("faults", [])) if self.summary else []


def open_recording(path) -> Recording:
    """The recording at ``path``: MCAP (by its magic bytes) or CSV.  Raises RtctlError naming the path."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as e:
        raise RtctlError(f"cannot read recording {path}: {e.strerror or e}") from None
    if head != MAGIC:
        columns, rows = read_telemetry(path)
        return Recording([path], columns, rows)
    with open(path, "rb") as f:
        return _read_mcap(path, f)


def open_recordings(paths) -> Recording:
    """Several files of one run (rotated ones, oldest first) as one recording; their columns must agree."""
    recs = [open_recording(p) for p in paths]
    first = recs[0]
    for rec in recs[1:]:
        if rec.columns != first.columns:
            raise RtctlError(f"recording {rec.paths[0]}: its columns differ from {first.paths[0]}'s")
    last = recs[-1]
    return Recording([p for r in recs for p in r.paths], first.columns, np.concatenate([r.rows for r in recs]),
                     first.run, last.summary, first.attachments, all(r.complete for r in recs), first.topics)


class _Layout:
    """The channels read so far, and the numpy layout of a chunk that holds one message of each per tick."""

    def __init__(self, path: str):
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: list[Channel] = []
        self._dtype = None

    def fields(self, channel: Channel) -> list[str]:
        schema = self.schemas.get(channel.schema_id)
        if schema is None or schema.encoding != "ros2msg" or channel.message_encoding != "cdr":
            raise RtctlError(f"recording {self.path}: channel {channel.topic} is not an rtctl channel "
                             f"(ros2msg schema, cdr messages)")
        names = []
        for line in schema.data.decode().splitlines():
            kind, _, name = line.partition(" ")
            if kind != "float64" or not name:
                raise RtctlError(f"recording {self.path}: channel {channel.topic}: field {line!r} is not float64")
            names.append(name)
        return names

    def dtype(self) -> np.dtype:
        if self._dtype is None:
            self._dtype = frame_dtype([Topic(c.topic, "", tuple(range(len(self.fields(c)))))
                                        for c in self.channels])
        return self._dtype


def _read_mcap(path: str, f) -> Recording:
    layout = _Layout(path)
    run, summary, attachments, blocks = {}, None, {}, []
    complete = False
    decompress = zstandard.ZstdDecompressor()
    try:
        for record in StreamReader(f, skip_magic=False, emit_chunks=True).records:
            if isinstance(record, Schema):
                layout.schemas[record.id] = record
            elif isinstance(record, Channel):
                if all(c.id != record.id for c in layout.channels):
                    layout.channels.append(record)
            elif isinstance(record, Chunk):
                blocks.append(_chunk_rows(layout, record, decompress))
            elif isinstance(record, Metadata):
                if record.name == RUN_METADATA:
                    run = dict(record.metadata)
                elif record.name == "summary":
                    summary = json.loads(record.metadata.get("json", "null"))
            elif isinstance(record, Attachment):
                attachments[record.name] = record.data
            elif isinstance(record, (DataEnd, Footer)):
                complete = True
    except (McapError, EOFError, ValueError, struct.error, zstandard.ZstdError) as e:
        if not blocks and not layout.channels:
            raise RtctlError(f"cannot read recording {path}: {type(e).__name__}: {e}") from None
        complete = False                    # cut short: what was whole before the cut is kept
    except OSError as e:
        raise RtctlError(f"cannot read recording {path}: {e.strerror or e}") from None
    columns = json.loads(run["columns"]) if "columns" in run else _columns(layout)
    topics = {c.topic: layout.fields(c) for c in layout.channels}
    rows = _assemble(layout, columns, blocks)
    return Recording([path], columns, rows, _run_values(run), summary, attachments, complete, topics)


def _chunk_rows(layout: _Layout, chunk: Chunk, decompress) -> np.ndarray:
    """A chunk's ticks as a structured array (one record of every channel's message per tick)."""
    if chunk.compression == "zstd":
        data = decompress.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise RtctlError(f"recording {layout.path}: chunk compression {chunk.compression!r} is not one rtctl writes")
    dtype = layout.dtype()
    if len(data) % dtype.itemsize:
        raise RtctlError(f"recording {layout.path}: a chunk of {len(data)} bytes does not hold whole ticks of "
                         f"{dtype.itemsize} bytes: not written by rtctl")
    frame = np.frombuffer(data, dtype)
    for j, channel in enumerate(layout.channels):
        if frame.size and (np.any(frame[f"ch{j}"] != channel.id) or np.any(frame[f"op{j}"] != 0x05)):
            raise RtctlError(f"recording {layout.path}: a chunk's messages are not one per channel per tick: "
                             f"not written by rtctl")
    return frame


def _columns(layout: _Layout) -> list[str]:
    names = ["t"]
    for c in layout.channels:
        names += [n for n in layout.fields(c)[1:] if n not in names]
    return names


def _assemble(layout: _Layout, columns: list[str], blocks: list[np.ndarray]) -> np.ndarray:
    n = sum(b.size for b in blocks)
    rows = np.full((n, len(columns)), np.nan)
    where = {name: i for i, name in enumerate(columns)}
    at = 0
    for block in blocks:
        for j, channel in enumerate(layout.channels):
            data = block[f"data{j}"]
            for k, name in enumerate(layout.fields(channel)):
                if name in where:
                    rows[at:at + block.size, where[name]] = data[:, k]
        at += block.size
    return rows


def _run_values(run: dict[str, str]) -> dict:
    """The run metadata's strings as values (JSON where they are JSON)."""
    out = {}
    for key, text in run.items():
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out
