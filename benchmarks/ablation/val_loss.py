"""Validation loss and accuracy of weights on the whole validation split of the BC data (the
same rows for every mode and iteration), computed with the snapshot's code:

    python benchmarks/ablation/val_loss.py SNAPSHOT DATA WEIGHTS OUT.json
"""
import json
import sys

if len(sys.argv) != 5:
    print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
    sys.exit(2)
snapshot, data, weights, out = sys.argv[1:5]
sys.path.insert(0, snapshot)

import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from mapf_gpt_core.checkpoint import load_checkpoint  # noqa: E402
from training.dataset import load_all  # noqa: E402

torch.set_num_threads(1)
tokens, actions = load_all(data, "val")
model = load_checkpoint(weights)
model.eval()
total, correct = 0.0, 0
with torch.inference_mode():
    for start in range(0, len(actions), 512):
        x = torch.from_numpy(tokens[start:start + 512]).long()
        y = torch.from_numpy(actions[start:start + 512]).long()
        logits = model(x).float()
        total += F.cross_entropy(logits, y, reduction="sum").item()
        correct += int((logits.argmax(-1) == y).sum())
result = {"weights": weights, "val_loss": total / len(actions), "val_acc": correct / len(actions),
          "val_samples": int(len(actions))}
with open(out, "w") as f:
    json.dump(result, f)
print(json.dumps(result))
