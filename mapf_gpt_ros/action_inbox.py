"""The simulator's inbox for one step's actions: which answers count, which are rejected.

The rules (docs/ROS.md, "Step protocol"): an answer for an older step is late (dropped,
counted); an answer with the wrong agent or shard id on a topic, for a future step, with an
action outside 0..4, agent ids outside the shard, probabilities that are not distributions
(wrong length, NaN, negative, sum not 1), or a second answer for an agent is rejected
(counted, with the reason); the first valid answer of each agent is kept with the checkpoint
that chose it and its probabilities (what a collision shield ranks by). A message's
`decision_ms` must be a finite number from 0 to MAX_DECISION_MS and its `checkpoint_id` at
most MAX_CHECKPOINT_ID characters, and an episode keeps at most MAX_CHECKPOINT_IDS distinct
ids: what the output JSON stores is bounded whatever a sender writes. Pure Python over the
message fields (no ROS calls), so the rules are tested in-process; the simulator node moves
the messages and logs the reasons.
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_core import NUM_ACTIONS
from mapf_gpt_core.shield import check_probabilities, one_hot
from mapf_gpt_ros import conversions as conv

MAX_DECISION_MS = 3.6e6      # an hour: a policy answer slower than that is no answer
MAX_CHECKPOINT_ID = 64       # characters (Policy.checkpoint_id has 12)
MAX_CHECKPOINT_IDS = 64      # distinct checkpoints an episode records (reloads are rarer)


class ActionInbox:
    """`ActionInbox(num_agents, shard_bounds=None)`; `open(step)`, then `offer_agent(agent,
    msg)` / `offer_shard(shard, msg)` per message (-> None, or the reason it was rejected),
    then `close()` -> the number of agents without an action (they wait)."""

    def __init__(self, num_agents: int, shard_bounds: np.ndarray | None = None):
        n = int(num_agents)
        self.num_agents = n
        self.bounds = shard_bounds
        self.actions = np.zeros(n, dtype=np.int64)
        self.received = np.zeros(n, dtype=bool)
        self.checkpoint = np.full(n, -1, dtype=np.int64)  # index into checkpoint_ids
        self.probabilities = np.zeros((n, NUM_ACTIONS), dtype=np.float64)
        self.has_probabilities = np.zeros(n, dtype=bool)
        self.checkpoint_ids: list[str] = []
        self._checkpoint_index: dict[str, int] = {}
        self.step = 0
        self.missed = self.rejected = self.late = 0
        self.decision_ms = 0.0  # slowest policy answer of the current step

    def open(self, step: int) -> None:
        self.step = int(step)
        self.actions[:] = 0
        self.received[:] = False
        self.checkpoint[:] = -1
        self.has_probabilities[:] = False
        self.decision_ms = 0.0

    def close(self) -> int:
        missing = int(self.num_agents - self.received.sum())
        self.missed += missing
        return missing

    def joint_probabilities(self) -> np.ndarray:
        """(N, 5) this step's distributions: the policy's where it sent them, else the
        one-hot of the action taken (a missing agent: of wait)."""
        out = one_hot(self.actions).astype(np.float64)
        out[self.has_probabilities] = self.probabilities[self.has_probabilities]
        return out

    # ------------------------------------------------------------------ offers
    def offer_agent(self, agent: int, msg) -> str | None:
        if msg.agent_id != agent:
            return self.reject(f"agent id {msg.agent_id} on the topic of agent {agent}")
        if msg.step < self.step:
            self.late += 1
            return None
        if msg.step > self.step:
            return self.reject(f"agent {agent} answered step {msg.step} during step {self.step}")
        if not 0 <= msg.action < NUM_ACTIONS:
            return self.reject(f"agent {agent} step {msg.step}: action {msg.action} is not in "
                                f"0..{NUM_ACTIONS - 1}")
        if self.received[agent]:
            return self.reject(f"agent {agent} answered step {msg.step} twice")
        why = self._check_fields(msg, f"agent {agent} step {msg.step}")
        if why is not None:
            return self.reject(why)
        probabilities, why = self._probabilities(msg, 1, f"agent {agent} step {msg.step}")
        if why is not None:
            return self.reject(why)
        self._accept(np.array([agent]), np.array([msg.action]), msg, probabilities)
        return None

    def offer_shard(self, shard: int, msg) -> str | None:
        if msg.shard_id != shard:
            return self.reject(f"shard id {msg.shard_id} on the topic of shard {shard}")
        if msg.step < self.step:
            self.late += 1
            return None
        if msg.step > self.step:
            return self.reject(f"shard {shard} answered step {msg.step} during step {self.step}")
        try:
            ids, actions = conv.read_action_array(msg)
        except conv.MessageError as exc:
            return self.reject(str(exc))
        lo, hi = int(self.bounds[shard]), int(self.bounds[shard + 1])
        if ids.size and (ids.min() < lo or ids.max() >= hi):
            return self.reject(f"shard {shard} step {msg.step}: agent ids outside {lo}..{hi - 1}")
        if np.unique(ids).size != ids.size or self.received[ids].any():
            return self.reject(f"shard {shard} step {msg.step}: duplicate agent ids")
        why = self._check_fields(msg, f"shard {shard} step {msg.step}")
        if why is not None:
            return self.reject(why)
        probabilities, why = self._probabilities(msg, ids.size, f"shard {shard} step {msg.step}")
        if why is not None:
            return self.reject(why)
        self._accept(ids, actions, msg, probabilities)
        return None

    def reject(self, why: str) -> str:
        """Count a rejected message (also for the node's own checks, e.g. its sender)."""
        self.rejected += 1
        return why

    # ------------------------------------------------------------------ internals

    def _check_fields(self, msg, what: str) -> str | None:
        """Why `decision_ms` or `checkpoint_id` cannot be recorded, or None."""
        ms = float(msg.decision_ms)
        if not (np.isfinite(ms) and 0.0 <= ms <= MAX_DECISION_MS):
            return f"{what}: decision_ms {ms!r} is not a number from 0 to {MAX_DECISION_MS:g}"
        checkpoint_id = msg.checkpoint_id
        if len(checkpoint_id) > MAX_CHECKPOINT_ID:
            return (f"{what}: checkpoint_id of {len(checkpoint_id):,} characters "
                    f"(at most {MAX_CHECKPOINT_ID})")
        if checkpoint_id not in self._checkpoint_index and \
                len(self.checkpoint_ids) >= MAX_CHECKPOINT_IDS:
            return (f"{what}: checkpoint {checkpoint_id[:16]!r} would be distinct checkpoint "
                    f"{len(self.checkpoint_ids) + 1} of the episode (at most {MAX_CHECKPOINT_IDS})")
        return None

    @staticmethod
    def _probabilities(msg, n: int, what: str):
        """(the message's (n, 5) distributions or None, None) or (None, why it is rejected)."""
        try:
            p = conv.read_probabilities(msg, n)
            return (None if p is None else check_probabilities(p, n)), None
        except ValueError as exc:  # MessageError (length) or check_probabilities' verdict
            return None, f"{what}: {exc}"

    def _accept(self, ids: np.ndarray, actions: np.ndarray, msg, probabilities) -> None:
        self.actions[ids] = actions
        self.received[ids] = True
        if probabilities is not None:
            self.probabilities[ids] = probabilities
            self.has_probabilities[ids] = True
        self.checkpoint[ids] = self._checkpoint_of(msg.checkpoint_id)
        self.decision_ms = max(self.decision_ms, float(msg.decision_ms))

    def _checkpoint_of(self, checkpoint_id: str) -> int:
        index = self._checkpoint_index.get(checkpoint_id)
        if index is None:
            index = self._checkpoint_index[checkpoint_id] = len(self.checkpoint_ids)
            self.checkpoint_ids.append(checkpoint_id)
        return index
