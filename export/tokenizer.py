"""The tiny preset's tokenizer: a byte-level BPE like Qwen2's, trained on driving-prompt text (the prompt
template, and the instructions, commentary and captions of the synthetic world, linkvla.sim.language).

Built with the `tokenizers` package, as Qwen2's own tokenizer.json is, so the runtime loads both through
one code path. The chat-template special tokens are appended after the learned vocabulary, as in Qwen2
(<|endoftext|> 151643, <|im_start|> 151644, ...), so text_vocab = 506 learned + 6 special = 512.

    python -m linkvla.export.tokenizer   # rewrites core/assets/tiny-tokenizer.json
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from linkvla.core.prompt import SPECIAL_TOKENS, PromptTemplate
from linkvla.core.shipped import TINY_TEXT_VOCAB, TINY_TOKENIZER
from linkvla.sim.language import corpus as world_corpus
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers

_INSTRUCTIONS = (
    "go faster", "slow down", "drive slower", "accelerate", "stop the car", "stop now", "come to a stop",
    "change to the left lane", "change to the right lane", "keep the lane", "follow the road",
    "drive towards the red car", "drive towards the cone", "drive at 5 m/s", "drive at 10 m/s",
    "turn left at the intersection", "turn right at the intersection", "go straight", "overtake the truck",
)
_COMMENTARY = (
    "Follow the route.", "Remain in the current lane.", "Accelerate to reach the target speed.",
    "Decelerate because of the vehicle ahead.", "Stop because of the red light.", "Change lanes to the left to "
    "avoid the obstacle.", "Maintain the current speed since the road is clear.", "Brake for the pedestrian.",
)


def _corpus() -> list[str]:
    t = PromptTemplate()
    lines = [t.user_open, t.question, t.assistant_open, t.target, t.trajectory, t.explain_question]
    lines += [t.speed.format(speed=v / 10) for v in range(0, 400, 7)]
    lines += [t.command.format(command=c) for c in ("turn left", "turn right", "go straight", "follow the lane")]
    lines += [t.instruction.format(instruction=i) for i in _INSTRUCTIONS]
    lines += list(_COMMENTARY)
    lines += [t.instruction.format(instruction=i) for i in world_corpus()]  # the synthetic world's words
    lines += [" ".join(p) for p in itertools.permutations(("the", "car", "lane", "road", "speed"), 3)]
    return lines


def build_tiny_tokenizer() -> Tokenizer:
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=TINY_TEXT_VOCAB - len(SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tok.train_from_iterator(_corpus(), trainer=trainer)
    tok.add_special_tokens(list(SPECIAL_TOKENS))
    if tok.get_vocab_size(with_added_tokens=True) != TINY_TEXT_VOCAB:
        raise RuntimeError(
            f"tiny tokenizer has {tok.get_vocab_size(with_added_tokens=True)} tokens, expected {TINY_TEXT_VOCAB}: "
            "the corpus is too small to learn enough merges"
        )
    return tok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Rebuild the tiny preset's tokenizer file.")
    parser.add_argument("-o", "--output", type=Path, default=TINY_TOKENIZER)
    args = parser.parse_args(argv)
    build_tiny_tokenizer().save(str(args.output))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
