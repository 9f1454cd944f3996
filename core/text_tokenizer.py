"""The text tokenizer a bundle's prompts are encoded with: a `tokenizers` file, on tokenizers 0.x and 1.x.

tokenizers 1.0 split its one class in two: a `Tokenizer` is what one edits (model, normalizer, added
tokens), and its `compile()` returns a `CompiledTokenizer`, which alone encodes and decodes. In 0.x the
`Tokenizer` does both and has no `compile()`. The runtime reads text through the encoding one only, typed
here as TextTokenizer, so a vehicle that installs the runtime alone (and gets 1.x) and a development
environment (where transformers holds tokenizers at 0.x) run the same prompt code.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import tokenizers
from tokenizers import Tokenizer

# tokenizers 1.0 is the release whose Tokenizer no longer encodes (see above).
TOKENIZERS_MAJOR = int(tokenizers.__version__.split(".")[0])


class TextTokenizer(Protocol):
    """What the prompt, the captions and the vocabulary checks call: 0.x's Tokenizer, 1.x's CompiledTokenizer."""

    def encode(self, sequence: str, *, add_special_tokens: bool = True) -> Any: ...  # an Encoding: .ids
    def decode(self, ids: Sequence[int], skip_special_tokens: bool = True) -> str: ...
    def token_to_id(self, token: str) -> int | None: ...
    def get_added_tokens_decoder(self) -> dict[int, Any]: ...  # id -> AddedToken (.content)
    def get_vocab_size(self, with_added_tokens: bool = True) -> int: ...


def text_tokenizer(tokenizer: Tokenizer) -> TextTokenizer:
    """The encoding form of a tokenizer: compiled on tokenizers 1.x, the object itself on 0.x."""
    return tokenizer.compile() if TOKENIZERS_MAJOR >= 1 else tokenizer
