"""MAPF-GPT's published dataset format: Arrow IPC files with columns `input_tensors: list<int8>`
(256 per row) and `gt_actions: int8`. An Arrow file opened through `pyarrow.memory_map`
exposes its flat int8 values without a copy, so it is read the same way as our shards."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mapf_gpt_core.fileio import InputFileError, atomic_write, check_input_file
from training.shards import NUM_ACTIONS, NUM_TOKENS, VOCAB_SIZE, DatasetError, check_pairs


def read_arrow(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """Open a MAPF-GPT Arrow IPC file; return one (tokens (M,256) uint8 view, actions (M,) uint8) per record batch.

    The file is memory-mapped, and for the usual fixed-stride layout the arrays are views into it
    (no copy). Every value is checked here, at open: tokens must lie in the vocabulary and
    actions in 0..4, as integers (a wider or float column is never wrapped or truncated into
    range), on every open: no stamp of a file proves its bytes unchanged. List offsets must
    lie inside the values buffer, and a file must be a regular file."""
    import pyarrow as pa
    import pyarrow.ipc as ipc

    path = Path(path)
    if not path.exists():
        raise DatasetError(f"Arrow file {path} does not exist")
    try:
        check_input_file(path, "Arrow file")
    except InputFileError as e:
        raise DatasetError(str(e)) from None
    try:
        source = pa.memory_map(str(path), "r")
        reader = ipc.open_file(source)
        return _read_batches(path, reader)
    except (OSError, pa.ArrowInvalid) as e:
        raise DatasetError(f"{path} is not a readable Arrow IPC file: {e}") from e


def _read_batches(path: Path, reader) -> list[tuple[np.ndarray, np.ndarray]]:
    import pyarrow as pa

    names = reader.schema.names
    if "input_tensors" not in names or "gt_actions" not in names:
        raise DatasetError(f"{path}: expected columns input_tensors and gt_actions, found {names}")
    check = True
    out = []
    for b in range(reader.num_record_batches):
        batch = reader.get_batch(b)
        col = batch.column(names.index("input_tensors"))
        acts = batch.column(names.index("gt_actions"))
        if col.null_count or acts.null_count:
            raise DatasetError(f"{path}: null values in batch {b}")
        n = len(col)
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        if not pa.types.is_list(col.type) and not pa.types.is_large_list(col.type) \
                and not pa.types.is_fixed_size_list(col.type):
            raise DatasetError(f"{path}: input_tensors must be a list column, got {col.type}")
        if pa.types.is_fixed_size_list(col.type):
            flat = col.flatten()
            if col.type.list_size != NUM_TOKENS or len(flat) != n * NUM_TOKENS:
                raise DatasetError(f"{path}: batch {b}: rows of {col.type.list_size} tokens, expected {NUM_TOKENS}")
        else:
            offsets = col.offsets.to_numpy(zero_copy_only=False).astype(np.int64)
            if n and (offsets[0] < 0 or offsets[-1] > len(col.values)):
                raise DatasetError(f"{path}: batch {b}: list offsets {int(offsets[0])}..{int(offsets[-1])} "
                                   f"lie outside the {len(col.values):,} values")
            lengths = np.diff(offsets)
            if n and not np.all(lengths == NUM_TOKENS):
                bad = int(np.flatnonzero(lengths != NUM_TOKENS)[0])
                raise DatasetError(f"{path}: row {bad} of batch {b} has {int(lengths[bad])} tokens, expected {NUM_TOKENS}")
            flat = col.values.slice(int(offsets[0]) if n else 0, n * NUM_TOKENS)
        where = f"{path}: batch {b}"
        tokens = _as_uint8(flat.to_numpy(zero_copy_only=False), VOCAB_SIZE, "token", where, check)
        actions = _as_uint8(acts.to_numpy(zero_copy_only=False), NUM_ACTIONS, "action", where, check)
        out.append((tokens.reshape(n, NUM_TOKENS), actions))
    return out


def _as_uint8(values: np.ndarray, bound: int, what: str, where: str, check: bool) -> np.ndarray:
    """`values` as uint8 (a view for 1-byte integers), refusing any value outside 0..bound-1."""
    if values.dtype.kind not in "iu":
        raise DatasetError(f"{where}: {what} values must be integers, got {values.dtype}")
    if values.dtype.itemsize == 1:
        out = values.view(np.uint8)  # a negative int8 becomes >= 128, so one bound check covers it
        if check and out.size and int(out.max()) >= bound:
            i = int(np.flatnonzero(out >= bound)[0])
            raise DatasetError(f"{where}: {what} value {int(values[i])} at flat index {i} is outside 0..{bound - 1}")
        return out
    if values.size and (int(values.min()) < 0 or int(values.max()) >= bound):
        i = int(np.flatnonzero((values < 0) | (values >= bound))[0])
        raise DatasetError(f"{where}: {what} value {int(values[i])} at flat index {i} is outside 0..{bound - 1}")
    return values.astype(np.uint8)


def write_arrow(path: Path, tokens: np.ndarray, actions: np.ndarray, rows_per_batch: int = 1 << 20) -> None:
    """Write (tokens, actions) in MAPF-GPT's published layout (input_tensors list<int8>, gt_actions int8), atomically."""
    import pyarrow as pa
    import pyarrow.ipc as ipc

    tokens = np.asarray(tokens)
    actions = np.asarray(actions)
    check_pairs(tokens, actions, str(path))
    schema = pa.schema([("input_tensors", pa.list_(pa.int8())), ("gt_actions", pa.int8())])

    def write(f):
        with ipc.new_file(f, schema) as writer:
            for start in range(0, max(len(actions), 1), rows_per_batch):
                t = np.ascontiguousarray(tokens[start:start + rows_per_batch]).view(np.int8)
                a = np.ascontiguousarray(actions[start:start + rows_per_batch]).view(np.int8)
                offsets = pa.array(np.arange(0, (len(a) + 1) * NUM_TOKENS, NUM_TOKENS, dtype=np.int32))
                col = pa.ListArray.from_arrays(offsets, pa.array(t.reshape(-1), type=pa.int8()))
                writer.write_batch(pa.record_batch([col, pa.array(a, type=pa.int8())], schema=schema))

    atomic_write(Path(path), write)

