"""Headless Rerun recordings (.rrd) of MAPF episodes; no viewer is spawned.

Shared by `mapf-gpt run --record` and the ROS recorder node. Open a file with
`rerun FILE.rrd`. Entities (2-D, x = column + 0.5, y = row + 0.5, so points sit on the map
image's pixel centres):

- `world/map`            static image of the grid (obstacles dark);
- `world/goals`          static points, one per agent, in the agent's colour;
- `world/agents`         points per step on the sequence timeline `step`;
- `world/trajectories`   static line strips, each agent's whole path;
- `stats/on_goal`, `stats/moved`   per-step counters (Scalars) on `step`;
- `summary`              static text with the episode's metrics (when given).

`write_recording` writes a finished episode in a few columnar calls; `EpisodeRecorder`
streams one step at a time for a live fleet. `rerun` is imported only when used.

Both write atomically: the old file stays whole until the new one is complete, and a write
that fails (a full or read-only disk) raises `fileio.OutputError` and leaves no temporary
file. A finished episode is encoded in memory and written through `fileio.atomic_write`; a
streamed one goes to a temporary file beside the target (readable with `rerun` while the
episode runs), renamed into place by `close`.
"""
from __future__ import annotations

import os
from collections import deque
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mapf_gpt_core.fileio import OutputError, atomic_write, check_writable, commit, discard, temp_for

TIMELINE = "step"


def _rerun():
    try:
        import rerun as rr
    except ImportError as exc:  # pragma: no cover - rerun-sdk is a requirement
        raise RuntimeError("writing .rrd recordings needs the rerun-sdk package") from exc
    return rr


def agent_colors(n: int) -> np.ndarray:
    """(n, 4) uint8 RGBA: well-spread hues (golden-ratio steps), fixed saturation/value."""
    h = (np.arange(n) * 0.6180339887498949) % 1.0
    s, v = 0.75, 0.95
    i = np.floor(h * 6).astype(np.int64) % 6
    f = h * 6 - np.floor(h * 6)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    r = np.choose(i, [v, q, p, p, t, v])
    g = np.choose(i, [t, v, v, q, p, p])
    b = np.choose(i, [p, p, t, v, v, q])
    rgba = np.stack([r, g, b, np.ones(n)], axis=1)
    return (rgba * 255).round().astype(np.uint8)


def _xy(cells: np.ndarray) -> np.ndarray:
    """(…, 2) (row, col) -> (…, 2) float32 (x, y) at cell centres."""
    cells = np.asarray(cells)
    return np.stack([cells[..., 1] + 0.5, cells[..., 0] + 0.5], axis=-1).astype(np.float32)


def _check(grid, trajectory, goals):
    grid = np.asarray(grid, dtype=bool)
    if grid.ndim != 2 or 0 in grid.shape:
        raise ValueError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
    goals = np.asarray(goals)
    if goals.ndim != 2 or goals.shape[1] != 2:
        raise ValueError(f"goals must have shape (N, 2), got {goals.shape}")
    if trajectory is not None:
        trajectory = np.asarray(trajectory)
        if trajectory.ndim != 3 or trajectory.shape[1:] != goals.shape or len(trajectory) == 0:
            raise ValueError(f"trajectory must have shape (T+1, {len(goals)}, 2), "
                             f"got {trajectory.shape}")
        h, w = grid.shape
        if ((trajectory < 0) | (trajectory >= np.array([h, w]))).any():
            raise ValueError(f"trajectory has cells outside the {h}x{w} map")
    return grid, trajectory, goals


def _map_image(grid: np.ndarray) -> np.ndarray:
    return np.where(grid, 40, 235).astype(np.uint8)


def _text_summary(metrics: dict) -> str:
    lines = ["| metric | value |", "| --- | --- |"]
    lines += [f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |"
              for k, v in metrics.items()]
    return "\n".join(lines)


def _write_failed(path: Path, exc: RuntimeError) -> OutputError:
    """Rerun reports a failed file sink as a RuntimeError, whose text does not always carry
    the OS reason (a failed flush says only that the writer thread stopped): name the target,
    and a full disk when the folder's file system has no block left."""
    text = str(exc)
    try:
        full = os.statvfs(path.parent).f_bavail == 0
    except OSError:
        full = False
    if full and "No space left" not in text:
        text = f"No space left on device ({text})"
    return OutputError(f"cannot write {path}: {text}")


def _log_static_world(rr, rec, grid: np.ndarray, goals: np.ndarray, colors: np.ndarray,
                      labels: list[str] | None) -> None:
    rec.log("world/map", rr.Image(_map_image(grid), color_model="L"), static=True)
    rec.log("world/goals", rr.Points2D(_xy(goals), colors=colors, radii=0.2, labels=labels),
            static=True)


def _labels(n: int, max_labels: int) -> list[str] | None:
    return [str(i) for i in range(n)] if n <= max_labels else None


def write_recording(path: str | os.PathLike, grid, trajectory, goals, app_id: str = "mapf_gpt",
                    recording_id: str | None = None, metrics: dict | None = None,
                    max_labels: int = 64) -> Path:
    """Write a finished episode as a headless .rrd file; returns the path.

    grid (H, W) bool (True = obstacle), trajectory (T+1, N, 2) positions per step, goals
    (N, 2). Agents get labels (their index) up to `max_labels` agents. The recording is encoded
    in memory and written atomically (OutputError when it cannot be written)."""
    rr = _rerun()
    grid, trajectory, goals = _check(grid, trajectory, goals)
    path = check_writable(path)
    steps, n = trajectory.shape[0], trajectory.shape[1]
    colors = agent_colors(n)
    labels = _labels(n, max_labels)
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    memory = rec.memory_recording()
    try:
        _log_static_world(rr, rec, grid, goals, colors, labels)
        xy = _xy(trajectory)                                    # (T+1, N, 2)
        seq = rr.TimeColumn(TIMELINE, sequence=np.arange(steps))
        rec.send_columns(
            "world/agents", indexes=[seq],
            columns=rr.Points2D.columns(positions=xy.reshape(-1, 2),
                                        colors=np.tile(colors, (steps, 1)),
                                        radii=np.full(steps * n, 0.4, np.float32)
                                        ).partition(np.full(steps, n)))
        rec.log("world/trajectories",
                rr.LineStrips2D([xy[:, i] for i in range(n)], colors=colors, radii=0.08),
                static=True)
        on_goal = (trajectory == goals[None]).all(axis=2).sum(axis=1)
        moved = np.concatenate([[0], (trajectory[1:] != trajectory[:-1]).any(axis=2).sum(axis=1)])
        rec.send_columns("stats/on_goal", indexes=[seq],
                         columns=rr.Scalars.columns(scalars=on_goal.astype(np.float64)))
        rec.send_columns("stats/moved", indexes=[seq],
                         columns=rr.Scalars.columns(scalars=moved.astype(np.float64)))
        if metrics:
            rec.log("summary", rr.TextDocument(_text_summary(metrics), media_type="text/markdown"),
                    static=True)
        rec.flush()
        data = memory.drain_as_bytes()
    finally:
        rec.disconnect()
    return atomic_write(path, lambda f: f.write(data))


class EpisodeRecorder:
    """Streams a live episode to an .rrd file, one `log_step` per simulator step (the ROS
    recorder node uses this). Call `close(metrics)` at the end to add the agents' line
    strips and the summary and rename the file into place; until then the old file at `path`
    is untouched and the episode streams into the temporary `self.partial` beside it. A failed
    write raises OutputError from `log_step` or `close` and removes the temporary.

    Memory stays flat however long the episode (a lifelong fleet runs for hours): every step
    goes to the file as it comes, and only the last `trail_steps` positions are kept, for the
    agents' line strips drawn at close (the timeline itself has every step)."""

    def __init__(self, path: str | os.PathLike, grid, goals, app_id: str = "mapf_gpt",
                 recording_id: str | None = None, max_labels: int = 64, trail_steps: int = 1000):
        if trail_steps < 1:
            raise ValueError(f"trail_steps must be >= 1, got {trail_steps}")
        self._rr = rr = _rerun()
        grid, _, goals = _check(grid, None, goals)
        self.path, self.partial = temp_for(check_writable(path))
        self.grid = grid
        self.goals = np.array(goals)
        self.colors = agent_colors(len(goals))
        self._labels = _labels(len(goals), max_labels)
        self._positions: deque[np.ndarray] = deque(maxlen=trail_steps)
        self._closed = False
        self._rec = rr.RecordingStream(app_id, recording_id=recording_id)
        with self._writing():
            self._rec.save(self.partial)
            _log_static_world(rr, self._rec, grid, self.goals, self.colors, self._labels)

    @contextmanager
    def _writing(self):
        """Rerun's RuntimeError of a failed file sink -> OutputError; the temporary goes."""
        try:
            yield
        except RuntimeError as e:
            self.abort()
            raise _write_failed(self.path, e) from e

    def abort(self) -> None:
        """Stop without replacing `path`: the temporary file is removed."""
        if not self._closed:
            self._closed = True
            try:
                self._rec.disconnect()
            except RuntimeError:
                pass   # the sink failed already; nothing of it is kept
            discard(self.partial)

    def log_step(self, step: int, positions, goals=None, scalars: dict | None = None) -> None:
        """Positions (N, 2) at `step` (0 = the starts). New goals are logged when given;
        `scalars` (name -> number, e.g. the ROS simulator's missed-action counter) are logged
        as per-step series under stats/."""
        if self._closed:
            raise ValueError("recorder is closed")
        positions = np.asarray(positions)
        if positions.shape != self.goals.shape:
            raise ValueError(f"positions must have shape {self.goals.shape}, got {positions.shape}")
        if goals is not None and np.shape(goals) != self.goals.shape:
            raise ValueError(f"goals must have shape {self.goals.shape}, got {np.shape(goals)}")
        with self._writing():
            self._log_step(step, positions, goals, scalars)

    def _log_step(self, step, positions, goals, scalars) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time(TIMELINE, sequence=int(step))
        if goals is not None:
            goals = np.asarray(goals)
            if not np.array_equal(goals, self.goals):
                self.goals = goals.copy()
                rec.log("world/goals", rr.Points2D(_xy(goals), colors=self.colors, radii=0.2,
                                                   labels=self._labels))
        rec.log("world/agents", rr.Points2D(_xy(positions), colors=self.colors, radii=0.4))
        on_goal = int((positions == self.goals).all(axis=1).sum())
        moved = 0 if not self._positions else int(
            (positions != self._positions[-1]).any(axis=1).sum())
        rec.log("stats/on_goal", rr.Scalars(float(on_goal)))
        rec.log("stats/moved", rr.Scalars(float(moved)))
        for name, value in (scalars or {}).items():
            rec.log(f"stats/{name}", rr.Scalars(float(value)))
        self._positions.append(positions.copy())

    def close(self, metrics: dict | None = None, path: str | os.PathLike | None = None) -> Path:
        """Finish the file and rename it over `path` (default: the recorder's own; another one
        keeps an old file there whole); OutputError if it cannot be written."""
        if self._closed:
            return self.path
        rr, rec = self._rr, self._rec
        with self._writing():
            if self._positions:
                xy = _xy(np.stack(self._positions))
                rec.log("world/trajectories",
                        rr.LineStrips2D([xy[:, i] for i in range(xy.shape[1])],
                                        colors=self.colors, radii=0.08), static=True)
            if metrics:
                rec.log("summary", rr.TextDocument(_text_summary(metrics),
                                                   media_type="text/markdown"), static=True)
            rec.flush()
            rec.disconnect()
        self._closed = True
        return commit(self.partial, self.path if path is None else Path(path))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
