"""What verifying every shard by content on every run costs (`training.shards.verify_shards`).

A dataset's shard files are hashed (sha256, `mapf_gpt_core.fileio.file_digest`) each time a
run opens them, since no stamp (size, mtime, ctime, inode) proves that the bytes are still
the ones that passed. This prints the hashing rate on a shard-sized file, first read from the
page cache and then after the cache was dropped where that is allowed, and what that means
per million samples (256 bytes each) beside a training step of the 2M preset.

    python benchmarks/bench_checksum.py [--mb 512] [--cold]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from machine import header, load_average

from mapf_gpt_core.fileio import file_digest

# besides AVX512 / AMX, the flags the hashing rate depends on
HASH_FLAGS = ("avx2", "sha_ni")


def drop_cache() -> bool:
    try:
        with open("/proc/sys/vm/drop_caches", "w") as f:
            f.write("1\n")
        return True
    except OSError:
        return False


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--mb", type=int, default=512, help="size of the file hashed, MB")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--cold", action="store_true",
                   help="also time after dropping the page cache (root; slows everyone else's reads)")
    args = p.parse_args()
    print(header(HASH_FLAGS))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "shard.tokens.npy"
        block = os.urandom(1 << 20)
        with open(path, "wb") as f:
            for _ in range(args.mb):
                f.write(block)
        rows = []
        for label, cold in (("page cache", False), ("cache dropped", True))[:2 if args.cold else 1]:
            rates = []
            for _ in range(args.repeats):
                if cold and not drop_cache():
                    break
                t0 = time.perf_counter()
                file_digest(path)
                rates.append(args.mb / (time.perf_counter() - t0))
            if rates:
                rows.append((label, min(rates), max(rates)))
    print(f"\n| read from | MB/s (min-max of {args.repeats}) | s per 1M samples (256 MB) |")
    print("| --- | --- | --- |")
    for label, lo, hi in rows:
        print(f"| {label} | {lo:,.0f}-{hi:,.0f} | {256 / hi:.2f}-{256 / lo:.2f} |")
    print(f"\nload average after: {load_average()}")


if __name__ == "__main__":
    main()
