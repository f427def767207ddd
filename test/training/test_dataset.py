"""Shards, manifest, Arrow IPC and the memory-mapped loader."""
import json

import numpy as np
import pytest

from mapf_gpt_core.cli import run_main
from mapf_gpt_core import fileio
from training import arrow_ipc, dataset, loader, pairs, shards


def _pairs(n, seed=0):
    rng = np.random.default_rng(seed)
    tokens = rng.integers(0, shards.VOCAB_SIZE, (n, shards.NUM_TOKENS), dtype=np.uint8)
    actions = rng.integers(0, shards.NUM_ACTIONS, n, dtype=np.uint8)
    return tokens, actions


def _dataset(root, sizes=(50, 70, 30), val=20):
    manifest = shards.empty_manifest({"test": True})
    for i, n in enumerate(sizes):
        t, a = _pairs(n, seed=i)
        manifest["splits"]["train"]["shards"].append(shards.write_shard(root, "train", i, t, a))
    t, a = _pairs(val, seed=99)
    manifest["splits"]["val"]["shards"].append(shards.write_shard(root, "val", 0, t, a))
    fileio.atomic_write_json(root / shards.MANIFEST, shards.update_counts(manifest))
    return manifest


def test_arrow_round_trip_matches_mapf_gpt_schema(tmp_path):
    import pyarrow as pa
    import pyarrow.ipc as ipc

    tokens, actions = _pairs(300)
    path = tmp_path / "part_0.arrow"
    arrow_ipc.write_arrow(path, tokens, actions, rows_per_batch=128)
    # read back with plain pyarrow, the way MAPF-GPT's loader does
    with pa.memory_map(str(path)) as src:
        table = ipc.open_file(src).read_all()
    assert table.schema.field("input_tensors").type == pa.list_(pa.int8())
    assert table.schema.field("gt_actions").type == pa.int8()
    rows = np.stack(table["input_tensors"].to_numpy(zero_copy_only=False)).astype(np.uint8)
    np.testing.assert_array_equal(rows, tokens)
    np.testing.assert_array_equal(table["gt_actions"].to_numpy().astype(np.uint8), actions)
    # and with our reader (zero copy views, several record batches)
    back_t, back_a = loader.load_all(path)
    np.testing.assert_array_equal(back_t, tokens)
    np.testing.assert_array_equal(back_a, actions)


def test_arrow_written_by_plain_pyarrow_is_read(tmp_path):
    """A file laid out like the published dataset (built row-wise from Python lists)."""
    import pyarrow as pa
    import pyarrow.ipc as ipc

    tokens, actions = _pairs(40, seed=3)
    schema = pa.schema([("input_tensors", pa.list_(pa.int8())), ("gt_actions", pa.int8())])
    table = pa.Table.from_arrays([pa.array(tokens.astype(np.int8).tolist(), type=pa.list_(pa.int8())),
                                  pa.array(actions.astype(np.int8))], schema=schema)
    folder = tmp_path / "train"
    folder.mkdir()
    with open(folder / "chunk_0_part_0.arrow", "wb") as f, ipc.new_file(f, schema) as w:
        w.write(table)
    back_t, back_a = loader.load_all(folder)
    np.testing.assert_array_equal(back_t, tokens)
    np.testing.assert_array_equal(back_a, actions)


def test_converter_both_ways(tmp_path):
    _dataset(tmp_path / "a")
    assert run_main(dataset.main, _ns(tool="to-arrow", dataset=str(tmp_path / "a"), out=str(tmp_path / "a.arrow"), split="train")) == 0
    assert run_main(dataset.main, _ns(tool="from-arrow", arrow=str(tmp_path / "a.arrow"), out=str(tmp_path / "b"),
                       val_arrow=None, rows_per_shard=64)) == 0
    shards.verify_dataset(tmp_path / "b")
    t1, a1 = loader.load_all(tmp_path / "a")
    t2, a2 = loader.load_all(tmp_path / "b")
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(a1, a2)
    assert shards.read_manifest(tmp_path / "b")["counts"]["train"]["shards"] == 3  # 150 rows / 64


def _ns(**kw):
    import argparse
    return argparse.Namespace(**kw)


def test_corrupt_and_missing_data_are_named(tmp_path):
    with pytest.raises(shards.DatasetError, match="does not exist"):
        loader.open_sources(tmp_path / "nope")
    root = tmp_path / "d"
    _dataset(root)
    (root / "train" / "shard_000001.tokens.npy").write_bytes(b"garbage")
    with pytest.raises(shards.DatasetError, match="corrupt"):
        shards.verify_dataset(root)
    with pytest.raises(shards.DatasetError, match="shard_000001"):
        loader.open_sources(root)
    (root / shards.MANIFEST).write_text("{not json")
    with pytest.raises(shards.DatasetError, match="corrupt manifest"):
        loader.open_sources(root)
    bad = tmp_path / "bad.arrow"
    bad.write_bytes(b"ARROW1 but not really")
    with pytest.raises(shards.DatasetError, match="not a readable Arrow"):
        loader.open_sources(bad)


def test_dedupe_keeps_first_occurrences_in_order():
    tokens, actions = _pairs(6)
    tokens[3] = tokens[1]
    actions[3] = actions[1]          # exact duplicate pair -> removed
    tokens[4] = tokens[2]
    actions[4] = (actions[2] + 1) % 5  # same observation, other action -> a different pair
    t, a, removed = pairs.dedupe_pairs(tokens, actions, "pair")
    assert removed == 1
    np.testing.assert_array_equal(t, tokens[[0, 1, 2, 4, 5]])
    t, a, removed = pairs.dedupe_pairs(tokens, actions, "observation")
    assert removed == 2
    np.testing.assert_array_equal(a, actions[[0, 1, 2, 5]])


def test_loader_covers_every_row_once_per_epoch_and_resumes_exactly(tmp_path):
    _dataset(tmp_path)
    sources = loader.open_sources(tmp_path)
    assert all(isinstance(s.tokens, np.memmap) for s in sources)  # memory-mapped, not loaded
    batches = loader.BatchLoader(sources, batch_size=10, seed=5, mix_sources=2)
    it = iter(batches)
    epoch = [next(it) for _ in range(batches.batches_per_epoch())]
    seen = np.concatenate([t for t, _ in epoch])
    all_t, _ = loader.load_all(tmp_path)
    assert len(seen) == 150
    assert len({r.tobytes() for r in seen}) == len({r.tobytes() for r in all_t})
    # resume: a fresh loader given the state after 4 batches yields exactly batch 5, 6, ...
    ref = loader.BatchLoader(sources, batch_size=10, seed=5, mix_sources=2)
    it = iter(ref)
    for _ in range(4):
        next(it)
    state = json.loads(json.dumps(ref.state_dict()))
    expected = [next(it) for _ in range(15)]  # crosses into the next epoch
    again = loader.BatchLoader(sources, batch_size=10, seed=5, mix_sources=2)
    again.load_state_dict(state)
    it2 = iter(again)
    for (t1, a1), (t2, a2) in zip(expected, (next(it2) for _ in range(15))):
        np.testing.assert_array_equal(t1, t2)
        np.testing.assert_array_equal(a1, a2)


def test_loader_ranks_get_disjoint_batches(tmp_path):
    _dataset(tmp_path)
    sources = loader.open_sources(tmp_path)
    per_rank = []
    for rank in range(2):
        it = iter(loader.BatchLoader(sources, batch_size=10, seed=1, rank=rank, world_size=2))
        per_rank.append({r.tobytes() for _ in range(7) for r in next(it)[0]})
    assert per_rank[0].isdisjoint(per_rank[1])
    assert len(per_rank[0]) + len(per_rank[1]) == 140


def test_balance_waits_drops_only_parked_waits_down_to_the_cap():
    tokens, actions = _pairs(1000, seed=7)
    actions[:600] = 0                       # 60 % waits
    actions[600:] = 1 + actions[600:] % 4   # the rest are moves
    tokens[:500, 123] = 20                  # 500 of them parked on their goal (relative goal 0, 0)
    tokens[:500, 124] = 20
    tokens[500:, 123] = 30                  # the rest are not on their goal
    t, a, dropped = pairs.balance_waits(tokens, actions, 0.2, seed=1)
    assert (a == 0).mean() <= 0.2 + 1e-9
    assert dropped == 1000 - len(a) and dropped == 500  # capped by the 500 parked rows: (600-k)/(1000-k) <= .2 needs k=500
    assert (a == 0).sum() == 100
    # the waits away from the goal all survive, and so does every move
    assert ((t[:, 123] == 30) & (a == 0)).sum() == 100
    assert (a != 0).sum() == 400
    t2, a2, _ = pairs.balance_waits(tokens, actions, 0.5, seed=1)
    assert abs((a2 == 0).mean() - 0.5) < 0.002
    np.testing.assert_array_equal(pairs.balance_waits(tokens, actions, 0.5, seed=1)[0], t2)  # seeded


def _flip_a_data_byte(path):
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x01  # the last row's last value: the header and the shape stay valid
    path.write_bytes(bytes(data))


def test_a_flipped_byte_is_refused_with_the_shard_name_when_a_run_opens_it(tmp_path):
    root = tmp_path / "d"
    _dataset(root)
    _flip_a_data_byte(root / "train" / "shard_000001.actions.npy")
    with pytest.raises(shards.DatasetError, match=r"train/shard_000001.actions.npy.*corrupt"):
        loader.open_sources(root, "train")
    with pytest.raises(shards.DatasetError, match="shard_000001"):
        loader.load_all(root, "train")  # what `dataset to-arrow` reads
    assert len(loader.open_sources(root, "val")) == 1  # the val split is intact


def test_checksums_are_paid_on_every_open(tmp_path, monkeypatch):
    """No stamp of a file (size, mtime, inode) proves its bytes: every open hashes them."""
    root = tmp_path / "d"
    _dataset(root)
    hashed = []
    real = shards.file_digest
    monkeypatch.setattr(shards, "file_digest", lambda p: hashed.append(p.name) or real(p))
    loader.open_sources(root, "train")
    assert len(hashed) == 6  # three shards, two files each
    hashed.clear()
    loader.open_sources(root, "train")
    assert len(hashed) == 6  # unchanged stamps: hashed again all the same
    path = root / "train" / "shard_000002.tokens.npy"
    _flip_a_data_byte(path)  # rewritten in place with the same size: caught
    with pytest.raises(shards.DatasetError, match="shard_000002.tokens.npy.*corrupt"):
        loader.open_sources(root, "train")


def test_a_read_only_dataset_is_still_verified(tmp_path, monkeypatch):
    root = tmp_path / "d"
    _dataset(root)

    def read_only(path, obj, **kw):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(shards, "atomic_write_json", read_only)
    assert len(loader.open_sources(root, "train")) == 3  # verified; the cache just is not kept
    _flip_a_data_byte(root / "train" / "shard_000000.tokens.npy")
    with pytest.raises(shards.DatasetError, match="corrupt"):
        loader.open_sources(root, "train")


@pytest.mark.parametrize("garbage", [b"\x93NUMPY\x01\x00\x10\x00{'descr': '|u1', 'fortran_ord", b"\x93NUMPY\x01\x00"])
def test_a_corrupt_npy_header_is_one_line(tmp_path, garbage, capsys):
    root = tmp_path / "d"
    _dataset(root)
    for path in (root / "train" / "shard_000000.tokens.npy",):
        path.write_bytes(garbage)
    with pytest.raises(shards.DatasetError, match="shard_000000"):
        shards.open_npy_pair(root / "train" / "shard_000000.tokens.npy", root / "train" / "shard_000000.actions.npy")
    folder = tmp_path / "plain"  # a folder of shards without a manifest: no checksums to compare
    folder.mkdir()
    for name in ("shard_000000.tokens.npy", "shard_000000.actions.npy"):
        (folder / name).write_bytes((root / "train" / name).read_bytes())
    assert run_main(dataset.main, _ns(tool="info", dataset=str(folder), split="train")) == 2
    err = capsys.readouterr().err.strip()
    assert "shard_000000.tokens.npy" in err and len(err.splitlines()) == 1


def test_train_and_to_arrow_refuse_a_corrupt_shard(tmp_path, capsys):
    import argparse

    from training import train

    root = tmp_path / "d"
    _dataset(root)
    _flip_a_data_byte(root / "train" / "shard_000002.tokens.npy")
    assert run_main(dataset.main, _ns(tool="to-arrow", dataset=str(root), out=str(tmp_path / "x.arrow"), split="train")) == 2
    assert "shard_000002.tokens.npy" in capsys.readouterr().err and not (tmp_path / "x.arrow").exists()
    p = argparse.ArgumentParser()
    train.add_arguments(p)
    args = p.parse_args(["--data", str(root), "--out", str(tmp_path / "run"), "--preset", "tiny", "--max-steps", "1"])
    assert run_main(train.main, args) == 2
    err = capsys.readouterr().err
    assert "shard_000002.tokens.npy" in err and "corrupt" in err


def _arrow_file(path, tokens, actions, token_type=None, action_type=None):
    import pyarrow as pa
    import pyarrow.ipc as ipc

    token_type = token_type or pa.int8()
    action_type = action_type or pa.int8()
    schema = pa.schema([("input_tensors", pa.list_(token_type)), ("gt_actions", action_type)])
    table = pa.Table.from_arrays([pa.array([list(map(int, r)) for r in tokens], type=pa.list_(token_type)),
                                  pa.array(list(actions), type=action_type)], schema=schema)
    with open(path, "wb") as f, ipc.new_file(f, schema) as w:
        w.write(table)
    return path


@pytest.mark.parametrize("case", ["actions 256..260 int64", "actions 0.7..4.7 float", "action -1",
                                  "token 67", "token -3", "tokens int16 67+256"])
def test_arrow_values_outside_the_ranges_are_refused_at_open_and_import(tmp_path, case):
    import pyarrow as pa

    tokens, actions = _pairs(20, seed=5)
    tok_type = act_type = None
    acts = actions.astype(np.int64).tolist()
    toks = tokens.astype(np.int64)
    if case == "actions 256..260 int64":
        acts, act_type = [a + 256 for a in acts], pa.int64()
    elif case == "actions 0.7..4.7 float":
        acts, act_type = [a + 0.7 for a in acts], pa.float32()
    elif case == "action -1":
        acts[3] = -1
    elif case == "token 67":
        toks[2, 7] = 67
    elif case == "token -3":
        toks[2, 7] = -3
    else:
        toks[2, 7], tok_type = 67 + 256, pa.int16()
    path = _arrow_file(tmp_path / "bad.arrow", toks, acts, tok_type, act_type)
    with pytest.raises(shards.DatasetError, match="bad.arrow"):
        loader.open_sources(path)
    assert run_main(dataset.main, _ns(tool="from-arrow", arrow=str(path), out=str(tmp_path / "imp"),
                            val_arrow=None, rows_per_shard=64)) == 2
    assert not (tmp_path / "imp" / shards.MANIFEST).exists()


def test_arrow_with_wider_integer_columns_in_range_still_reads(tmp_path):
    import pyarrow as pa

    tokens, actions = _pairs(20, seed=6)
    path = _arrow_file(tmp_path / "wide.arrow", tokens.astype(np.int64), actions.astype(np.int64),
                       pa.int16(), pa.int64())
    t, a = loader.load_all(path)
    np.testing.assert_array_equal(t, tokens)
    np.testing.assert_array_equal(a, actions)


def test_an_arrow_file_is_range_checked_on_every_open(tmp_path, monkeypatch):
    tokens, actions = _pairs(30, seed=8)
    path = tmp_path / "part.arrow"
    arrow_ipc.write_arrow(path, tokens, actions)
    checks = []
    real = arrow_ipc._as_uint8
    monkeypatch.setattr(arrow_ipc, "_as_uint8", lambda v, b, w, where, check: checks.append(check) or real(v, b, w, where, check))
    loader.open_sources(path)
    loader.open_sources(path)
    assert checks == [True, True, True, True]  # tokens and actions, on each open
