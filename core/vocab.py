"""The unified vocabulary: one id space for text, action and goal tokens (paper, section 3.1).

    [0, K_text)                      text tokens of the tokenizer (special tokens included)
    [K_text, K_text + K_action)      action tokens: id = action_start + codebook index
    K_text + K_action                path-goal token: its output predicts the last path waypoint
    K_text + K_action + 1            waypoint-goal token: its output predicts the last speed waypoint

This is the only place that lays out ids; the model, the exporter and the runtime all ask a TokenLayout.
Putting the action rows after the text rows keeps every text id of the base checkpoint unchanged, so the
extended embedding and head are the base matrices with rows appended, and the action logits are one
contiguous slice of the head (the planner never needs the text rows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_GOAL_TOKENS = 2  # the path-goal and waypoint-goal tokens after the action tokens


@dataclass(frozen=True)
class TokenLayout:
    text_vocab: int  # K_text: rows of the base checkpoint's embedding (151,655 for InternVL2-1B)
    n_action: int  # K_action: len(ActionCodebook) (5,656 for the paper's grid)

    def __post_init__(self) -> None:
        if self.text_vocab < 1 or self.n_action < 1:
            raise ValueError(f"TokenLayout: text_vocab and n_action must be >= 1, got {self}")

    @property
    def action_start(self) -> int:
        return self.text_vocab

    @property
    def action_stop(self) -> int:
        return self.text_vocab + self.n_action

    @property
    def path_goal(self) -> int:
        return self.action_stop

    @property
    def waypoint_goal(self) -> int:
        return self.action_stop + 1

    @property
    def vocab_size(self) -> int:
        return self.action_stop + N_GOAL_TOKENS

    def action_ids(self, indices: np.ndarray) -> np.ndarray:
        """Codebook indices -> vocabulary ids."""
        idx = np.asarray(indices, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_action):
            raise ValueError(f"TokenLayout: codebook indices must lie in [0, {self.n_action}), got {idx}")
        return idx + self.action_start

    def action_indices(self, ids: np.ndarray) -> np.ndarray:
        """Vocabulary ids of action tokens -> codebook indices."""
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size and (ids.min() < self.action_start or ids.max() >= self.action_stop):
            raise ValueError(
                f"TokenLayout: action ids must lie in [{self.action_start}, {self.action_stop}), got {ids}"
            )
        return ids - self.action_start

    def to_dict(self) -> dict:
        return {
            "text_vocab": self.text_vocab,
            "n_action": self.n_action,
            "action_start": self.action_start,
            "path_goal": self.path_goal,
            "waypoint_goal": self.waypoint_goal,
            "vocab_size": self.vocab_size,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "TokenLayout":
        """The bundle's "layout" section; the derived ids it records must be this layout's."""
        layout = cls(text_vocab=d["text_vocab"], n_action=d["n_action"])
        if layout.to_dict() != d:
            raise ValueError(f"layout section {d} is not self-consistent (expected {layout.to_dict()}); re-export the bundle")
        return layout
