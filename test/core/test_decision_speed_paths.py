"""The decision-speed changes change no decision: the allocator fix (mapf_gpt_core.allocator,
applied on importing mapf_gpt_core.policy) removes the page faults of repeated policy calls,
and the inference shortcuts (model.InferencePlan: block 0's token-and-position-only work looked
up, the MLPs in row slices) do less work.

"Old path": a separate process with MAPF_GPT_KEEP_FREED_MEMORY=0 (glibc's default malloc, as
before the fix), the old CPU batch size of 256 and the plain forward (no shortcuts); it writes its
logits and seeded sampled actions for the same token rows, which this process compares bit for
bit with the new path (the default Policy). Every batch either path runs here holds well over 12
rows: on AVX2 CPUs a matmul of 1-11 rows (other than 4 and 8) rounds differently, so below 12
rows a row's logits are not bitwise those of the same row in a larger batch (model.InferencePlan).
"""
from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from mapf_gpt_core.allocator import OPT_OUT_VARIABLE, keep_freed_memory  # noqa: E402
from mapf_gpt_core.episode import Episode  # noqa: E402
from mapf_gpt_core.instances import generate_instance  # noqa: E402
from mapf_gpt_core.maps import load_map  # noqa: E402
from mapf_gpt_core.model import random_model  # noqa: E402
from mapf_gpt_core.policy import Policy  # noqa: E402

SHIPPED = REPO / "weights" / "default.pt"
OLD_BATCH_SIZE = 256
SEED = 7
# (model, precisions): the 2M preset is slower, so fewer precisions and rows for it
CASES = {"shipped": ("float32", "auto", "bfloat16-full"),
         "tiny-random": ("float32", "auto", "bfloat16-full"),
         "2M-random": ("auto", "bfloat16-full")}
ROWS = {"shipped": 700, "tiny-random": 700, "2M-random": 300}
GLIBC = sys.platform.startswith("linux") and os.confstr("CS_GNU_LIBC_VERSION") is not None


def _model(name: str):
    if name == "shipped":
        return SHIPPED
    return random_model("tiny" if name == "tiny-random" else "2M", seed=3)


def _decisions(name: str, precision: str, tokens: np.ndarray, **options):
    policy = Policy(_model(name), precision=precision, seed=SEED, **options)
    return policy.logits(tokens), policy.act(tokens)


def _observations() -> np.ndarray:
    """Real tokenizer rows along a short random-action episode, then uniform random rows."""
    instance = generate_instance(load_map("random:32x32:0.2", seed=1), 120, seed=1)
    episode = Episode(instance, max_steps=8, keep_trajectory=False)
    rng = np.random.default_rng(0)
    rows = []
    while not episode.done:
        rows.append(episode.observe().copy())
        episode.step(rng.integers(0, 5, instance.num_agents))
    rows.append(rng.integers(0, 67, size=(400, 256), dtype=np.uint8))
    rows = np.concatenate(rows)
    # 100 duplicates among the first 300 rows (every case's share): computed once on the new path
    return np.concatenate([rows[:200], rows[rng.integers(0, 200, size=100)], rows[200:]])


def _old_path(tokens_file: str, out_file: str) -> None:
    """Runs in the child process: the old allocator and batch size."""
    tokens = np.load(tokens_file)
    out = {}
    for name, precisions in CASES.items():
        for precision in precisions:
            logits, actions = _decisions(name, precision, tokens[:ROWS[name]],
                                         batch_size=OLD_BATCH_SIZE, shortcuts=False)
            out[f"{name}|{precision}|logits"] = logits
            out[f"{name}|{precision}|actions"] = actions
    np.savez(out_file, **out)


@pytest.fixture(scope="module")
def old_path(tmp_path_factory):
    folder = tmp_path_factory.mktemp("old_path")
    tokens = _observations()
    np.save(folder / "tokens.npy", tokens)
    env = dict(os.environ, **{OPT_OUT_VARIABLE: "0"})
    subprocess.run([sys.executable, __file__, str(folder / "tokens.npy"),
                    str(folder / "old.npz")], check=True, env=env, cwd=REPO)
    with np.load(folder / "old.npz") as data:
        return tokens, dict(data)


@pytest.mark.parametrize("name,precision",
                         [(n, p) for n, ps in CASES.items() for p in ps])
def test_new_path_gives_the_old_logits_and_sampled_actions(old_path, name, precision):
    tokens, old = old_path
    logits, actions = _decisions(name, precision, tokens[:ROWS[name]])
    np.testing.assert_array_equal(logits, old[f"{name}|{precision}|logits"])
    np.testing.assert_array_equal(actions, old[f"{name}|{precision}|actions"])
    assert len(np.unique(actions)) > 1  # a sampler stuck on one action would match trivially


@pytest.mark.skipif(not GLIBC, reason="the allocator setting exists only for glibc")
def test_importing_the_policy_keeps_freed_memory():
    assert keep_freed_memory() is (os.environ.get(OPT_OUT_VARIABLE, "1") != "0")


def _faults_per_row(policy: Policy, tokens: np.ndarray, windows: int = 4) -> float:
    """Fewest minor faults per row over `windows` windows of three calls each. With several
    threads each one's arena reaches its working size at its own pace, so an early window may
    still grow the heap a little; the old allocator faults every window alike."""
    policy.act(tokens)
    policy.act(tokens)
    fewest = float("inf")
    for _ in range(windows):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(3):
            policy.act(tokens)
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
        fewest = min(fewest, faults / (3 * len(tokens)))
    return fewest


_FAULTS_CHILD = """
import sys, numpy as np
sys.path.insert(0, {repo!r})
sys.path.insert(0, {test_dir!r})
import test_decision_speed_paths as t
from mapf_gpt_core.model import random_model
from mapf_gpt_core.policy import Policy
policy = Policy(random_model("tiny", seed=3), batch_size=512)  # the CPU's own default path
tokens = np.random.default_rng(0).integers(0, 67, size=(1024, 256), dtype=np.uint8)
print(t._faults_per_row(policy, tokens))
"""


@pytest.mark.skipif(not GLIBC, reason="the allocator setting exists only for glibc")
def test_repeated_calls_fault_in_no_fresh_memory_and_the_old_allocator_did():
    """Each row of a tiny-model batch allocates about a megabyte of activations: with glibc's
    default (the opt-out) they are faulted in again every call (77-84 faults a row measured in
    bf16 on an AMX machine, 42.7 in CI, depending on the threads' arenas), with the fix the heap
    is reused. The old path's bound is 5x the new path's: it checks the measurement can tell the
    two apart. The CPU's default precision: emulated bf16 would take minutes on AVX2 alone."""
    code = _FAULTS_CHILD.format(repo=str(REPO), test_dir=str(Path(__file__).parent))
    faults = {}
    for setting in ("1", "0"):
        env = dict(os.environ, **{OPT_OUT_VARIABLE: setting})
        out = subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=REPO,
                             capture_output=True, text=True).stdout
        faults[setting] = float(out.strip().splitlines()[-1])
    assert faults["1"] < 2.0, faults
    assert faults["0"] > 10.0, faults


if __name__ == "__main__":
    _old_path(sys.argv[1], sys.argv[2])
