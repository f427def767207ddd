"""Instance seeds of generate (train, val), evaluate (reported set, selection draw) and ddg
iterations never meet, over the documented ranges of their options (mapf_gpt_core.constants)."""
import argparse
import itertools

import pytest

from mapf_gpt_core import constants as C
from mapf_gpt_core.errors import OptionError
from training import ddg
from training import evaluate as ev
from training import collection
from training import generate as gen

EVAL_MAPS = ("maze:21x21", "random:20x20:0.2", "warehouse", "empty:64x64", "perfect-maze:21x21")


def _generate_settings(seed, per):
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    return gen.settings_from_args(p.parse_args(["--seed", str(seed), "--instances-per-shard", str(per)]))


def _disjoint(a: range, b: range) -> bool:
    return a.stop <= b.start or b.stop <= a.start


def _inside(inner: range, outer: range) -> bool:
    return outer.start <= inner.start and inner.stop <= outer.stop


def test_the_job_ranges_are_disjoint_and_ordered():
    ranges = [C.GENERATE_TRAIN_SEEDS, C.GENERATE_VAL_SEEDS, C.EVALUATE_SEEDS, C.DDG_SEEDS]
    for a, b in zip(ranges, ranges[1:]):
        assert a.stop <= b.start
    assert gen.TRAIN_SEED_BASE == 0 and gen.VAL_SEED_BASE == 1_000_000_000  # the shipped data's seeds
    assert ev.EVAL_SEED_BASE == 2_000_000_000 and ddg.DDG_SEED_BASE == 10_000_000_000


def _generate_cases():
    """(seed, instances per shard, train shards, val shards) at the edges of what generate accepts."""
    span = len(C.GENERATE_TRAIN_SEEDS)
    return [(0, 50, 100, 4), (0, 1, span, span), (12345, 50, (span - 12345) // 50, 7),
            (span - 1, 1, 1, 1)]


@pytest.mark.parametrize("seed,per,shards,val_shards", _generate_cases())
def test_generate_splits_stay_in_their_ranges(seed, per, shards, val_shards):
    settings = _generate_settings(seed, per)
    collection.check_seed_ranges(settings, shards, val_shards)  # accepted ...
    train = collection.split_seeds(settings, "train", shards)
    val = collection.split_seeds(settings, "val", val_shards)
    assert _inside(train, C.GENERATE_TRAIN_SEEDS) and _inside(val, C.GENERATE_VAL_SEEDS)  # ... and inside


def test_generate_refuses_seeds_past_its_range():
    settings = _generate_settings(10, 50)
    too_many = (len(C.GENERATE_TRAIN_SEEDS) - 10) // 50 + 1
    with pytest.raises(OptionError, match="outside the train range"):
        collection.check_seed_ranges(settings, too_many, 0)
    with pytest.raises(OptionError, match="outside the val range"):
        collection.check_seed_ranges(settings, 0, too_many)
    with pytest.raises(OptionError, match="outside the train range"):
        collection.check_seed_ranges(_generate_settings(-1, 50), 1, 0)


@pytest.mark.parametrize("spec", EVAL_MAPS)
def test_evaluate_draws_stay_in_range_and_the_selection_draw_never_meets_the_reported_set(spec):
    for agents, count in itertools.product((1, 8, 64, 1024, 9999), (1, 16, 64, C.EVALUATE_MAX_INSTANCES)):
        draws = {s: ev.held_out_seeds(spec, agents, count, s) for s in (0, C.SELECTION_SEED, C.EVALUATE_MAX_DRAW)}
        for seeds in draws.values():
            assert _inside(seeds, C.EVALUATE_SEEDS)
        assert _disjoint(draws[0], draws[C.SELECTION_SEED])
        assert _disjoint(draws[C.SELECTION_SEED], draws[C.EVALUATE_MAX_DRAW])


def test_evaluate_refuses_draws_outside_the_documented_options():
    with pytest.raises(OptionError, match="--seed"):
        ev.held_out_seeds("maze:21x21", 32, 16, C.EVALUATE_MAX_DRAW + 1)
    with pytest.raises(OptionError, match="--seed"):
        ev.held_out_seeds("maze:21x21", 32, 16, -1)
    with pytest.raises(OptionError, match="--instances"):
        ev.held_out_seeds("maze:21x21", 32, C.EVALUATE_MAX_INSTANCES + 1)
    with pytest.raises(OptionError, match="too long"):
        ev.held_out_seeds("x" * 80, 32, 16)  # a tag that would run into ddg's seeds


def test_ddg_iterations_and_run_seeds_never_meet_and_stay_in_range():
    per = 16
    biggest = C.DDG_MAX_INSTANCES // per * per
    runs = [(it, s, n) for it in (0, 1, 2, 99, 10_000) for s in (0, 1, C.DDG_MAX_RUN_SEED) for n in (1, 160, biggest)]
    ranges = {(it, s, n): ddg.iteration_seeds(it, s, n, per) for it, s, n in runs}
    for seeds in ranges.values():
        assert _inside(seeds, C.DDG_SEEDS)
        # the train shards stay below the iteration's val half
        assert seeds.stop <= ddg.DDG_SEED_BASE + (seeds.start - ddg.DDG_SEED_BASE) // C.DDG_ITERATION_SEEDS \
            * C.DDG_ITERATION_SEEDS + C.DDG_ITERATION_SEEDS // 2
    for (a, ra), (b, rb) in itertools.combinations(ranges.items(), 2):
        if a[:2] != b[:2]:  # another iteration or another run seed
            assert _disjoint(ra, rb), (a, b)
    with pytest.raises(OptionError, match="--seed"):
        ddg.iteration_seeds(0, C.DDG_MAX_RUN_SEED + 1, 16, per)
    with pytest.raises(OptionError, match="--instances"):
        ddg.iteration_seeds(0, 0, C.DDG_MAX_INSTANCES + 1, per)


def test_no_two_jobs_share_a_seed():
    span = len(C.GENERATE_TRAIN_SEEDS)
    gen_train = collection.split_seeds(_generate_settings(0, 1), "train", span)
    gen_val = collection.split_seeds(_generate_settings(0, 1), "val", span)
    evaluate = [ev.held_out_seeds(spec, n, C.EVALUATE_MAX_INSTANCES, s)
                for spec in EVAL_MAPS for n in (1, 9999) for s in (0, C.SELECTION_SEED, C.EVALUATE_MAX_DRAW)]
    iterations = [ddg.iteration_seeds(it, s, C.DDG_MAX_INSTANCES, 16) for it in (0, 10_000) for s in (0, 49)]
    jobs = {"generate train": [gen_train], "generate val": [gen_val], "evaluate": evaluate, "ddg": iterations}
    for (a, ra), (b, rb) in itertools.combinations(jobs.items(), 2):
        for x, y in itertools.product(ra, rb):
            assert _disjoint(x, y), (a, b, x, y)
