"""Rerun recordings, read back with Rerun's own reader (rerun.chunk.RrdReader)."""
import numpy as np
import pytest
import rerun.chunk as rr_chunk  # rerun-sdk is a hard requirement: a missing one must fail

from mapf_gpt_core.recording import EpisodeRecorder, agent_colors, write_recording

GRID = np.zeros((5, 6), dtype=bool)
GRID[1, 1] = GRID[3, 2] = True
TRAJ = np.array([[[0, 0], [4, 5], [2, 2]],
                 [[1, 0], [4, 4], [2, 2]],
                 [[2, 0], [3, 4], [2, 3]]])
GOALS = np.array([[2, 0], [3, 4], [0, 5]])


def read_back(path):
    reader = rr_chunk.RrdReader(str(path))
    (entry,) = reader.recordings()
    columns = {}
    for chunk in reader.store().stream().to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name != "step" and ":" not in name:
                continue  # row ids, log_time
            columns.setdefault((chunk.entity_path, name), []).extend(batch.column(name).to_pylist())
    return entry, columns


def per_step(columns, entity, component):
    steps = columns[(entity, "step")]
    values = columns[(entity, component)]
    return [v for _, v in sorted(zip(steps, values), key=lambda sv: sv[0])]


def cell_centres(cells):
    return [[c + 0.5, r + 0.5] for r, c in cells]


def check_episode(path, app_id):
    entry, cols = read_back(path)
    assert entry.application_id == app_id
    entities = {e for e, _ in cols}
    assert {"/world/map", "/world/goals", "/world/agents", "/world/trajectories",
            "/stats/on_goal", "/stats/moved"} <= entities
    agents = per_step(cols, "/world/agents", "Points2D:positions")
    assert agents == [cell_centres(step) for step in TRAJ.tolist()]
    assert cols[("/world/goals", "Points2D:positions")] == [cell_centres(GOALS.tolist())]
    (strips,) = cols[("/world/trajectories", "LineStrips2D:strips")]
    assert strips == [cell_centres(TRAJ[:, i].tolist()) for i in range(3)]
    assert per_step(cols, "/stats/on_goal", "Scalars:scalars") == [[0.0], [0.0], [2.0]]
    assert per_step(cols, "/stats/moved", "Scalars:scalars") == [[0.0], [2.0], [3.0]]
    (image,) = cols[("/world/map", "Image:buffer")]
    pixels = np.array(image, dtype=np.uint8).reshape(GRID.shape)
    np.testing.assert_array_equal(pixels < 128, GRID)
    return cols


def test_write_recording_holds_map_agents_goals_paths_and_counters(tmp_path):
    path = write_recording(tmp_path / "sub" / "ep.rrd", GRID, TRAJ, GOALS, app_id="mapf_test",
                           metrics={"ISR": 2 / 3, "SoC": 7})
    assert path.exists() and [p.name for p in path.parent.iterdir()] == ["ep.rrd"]
    cols = check_episode(path, "mapf_test")
    (text,) = cols[("/summary", "TextDocument:text")]
    assert "| SoC | 7 |" in text[0] and "| ISR | 0.6667 |" in text[0]


def test_streaming_recorder_writes_the_same_content(tmp_path):
    with EpisodeRecorder(tmp_path / "live.rrd", GRID, GOALS, app_id="mapf_live") as rec:
        for t, positions in enumerate(TRAJ):
            rec.log_step(t, positions)
    check_episode(tmp_path / "live.rrd", "mapf_live")


def test_streaming_recorder_logs_extra_per_step_counters(tmp_path):
    with EpisodeRecorder(tmp_path / "live.rrd", GRID, GOALS) as rec:
        for t, positions in enumerate(TRAJ):
            rec.log_step(t, positions, scalars={"missed_actions": 2 * t})
    _, cols = read_back(tmp_path / "live.rrd")
    assert per_step(cols, "/stats/missed_actions", "Scalars:scalars") == [[0.0], [2.0], [4.0]]


def test_a_long_episode_keeps_every_step_but_only_the_last_trail_in_memory(tmp_path):
    # a lifelong fleet records for hours: the timeline has every step, the line strips drawn
    # at close the last trail_steps, and nothing more stays in memory
    with EpisodeRecorder(tmp_path / "long.rrd", GRID, GOALS, trail_steps=2) as rec:
        for t, positions in enumerate(TRAJ):
            rec.log_step(t, positions)
        assert len(rec._positions) == 2
    _, cols = read_back(tmp_path / "long.rrd")
    assert per_step(cols, "/world/agents", "Points2D:positions") == [cell_centres(s) for s in TRAJ.tolist()]
    (strips,) = cols[("/world/trajectories", "LineStrips2D:strips")]
    assert strips == [cell_centres(TRAJ[1:, i].tolist()) for i in range(3)]
    assert per_step(cols, "/stats/moved", "Scalars:scalars") == [[0.0], [2.0], [3.0]]
    with pytest.raises(ValueError, match="trail_steps"):
        EpisodeRecorder(tmp_path / "bad.rrd", GRID, GOALS, trail_steps=0)


def test_bad_inputs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="trajectory must have shape"):
        write_recording(tmp_path / "x.rrd", GRID, TRAJ[:, :2], GOALS)
    with pytest.raises(ValueError, match="outside"):
        write_recording(tmp_path / "x.rrd", GRID, TRAJ + 10, GOALS)
    assert not list(tmp_path.iterdir())


def test_agent_colours_are_distinct():
    colors = agent_colors(50)
    assert colors.shape == (50, 4) and colors.dtype == np.uint8
    assert len({tuple(c) for c in colors}) == 50
