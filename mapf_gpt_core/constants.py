"""Fixed sizes of MAPF-GPT's observation and action spaces, and the instance seed ranges of
every job that draws instances. Imports nothing, so the lightest module may use it.

Sizes: an observation is NUM_TOKENS tokens from a vocabulary of VOCAB_SIZE; the model's
action is one of NUM_ACTIONS (POGEMA order: wait, up, down, left, right). The tokenizer, the
network, the dataset format and the ROS messages all read them from here.

Instance seeds: each job draws its instances from its own range, so no training instance is
ever an evaluation instance and the selection draw never sees the reported set. The ranges
are half-open [start, stop) and disjoint; each job refuses options that would leave its range
(`test/training/test_seed_ranges.py` checks the documented option ranges):

| job | seeds | options that place them |
| --- | --- | --- |
| `generate`, train split | GENERATE_TRAIN_SEEDS | `--seed S`: S + shard * instances-per-shard + i |
| `generate`, val split | GENERATE_VAL_SEEDS | the same offsets from the val range's start |
| `evaluate` | EVALUATE_SEEDS | `--seed S` (0 reported, 1 the selection draw): S * EVALUATE_SEED_STRIDE + (map, agents) tag |
| `ddg` | DDG_SEEDS | iteration K, `--seed S`: K * DDG_ITERATION_SEEDS + S * DDG_RUN_SEED_STRIDE + shard offsets |

Documented option ranges: `generate` any `--seed` >= 0, `--shards` and `--val-shards` whose
seeds stay inside their split's range; `evaluate --seed 0..99` with `--instances` up to
100,000 and map specs short enough that the tag stays inside EVALUATE_SEEDS; `ddg --seed
0..49`, any number of iterations, up to 1,000,000 instances per iteration.
"""

NUM_TOKENS = 256
VOCAB_SIZE = 67
NUM_ACTIONS = 5

# `mapf-gpt generate`: the train and val splits (training.generate).
GENERATE_TRAIN_SEEDS = range(0, 1_000_000_000)
GENERATE_VAL_SEEDS = range(1_000_000_000, 2_000_000_000)

# `mapf-gpt evaluate`: the held-out set and the selection draw (training.evaluate). A draw
# `--seed S` starts S strides in; inside a draw, (map spec, agent count) picks a tag.
EVALUATE_SEEDS = range(2_000_000_000, 10_000_000_000)
EVALUATE_SEED_STRIDE = 10_000_000
EVALUATE_MAX_DRAW = 99          # --seed 0..99
EVALUATE_MAX_INSTANCES = 100_000  # per (map, agents): its tries stay inside one stride
SELECTION_SEED = 1              # the draw that chooses between weights; reports use 0

# `mapf-gpt ddg`: iteration K of run seed S starts at DDG_SEEDS.start + K * DDG_ITERATION_SEEDS
# + S * DDG_RUN_SEED_STRIDE; its val shards (none so far) would start half an iteration in.
DDG_SEEDS = range(10_000_000_000, 2**62)
DDG_ITERATION_SEEDS = 100_000_000
DDG_RUN_SEED_STRIDE = 1_000_000
DDG_MAX_RUN_SEED = 49           # --seed 0..49: run seeds stay inside the train half of an iteration
DDG_MAX_INSTANCES = DDG_RUN_SEED_STRIDE  # per iteration: run seeds never reach each other
