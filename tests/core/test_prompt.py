import numpy as np
import pytest
from linkvla.runtime import ActionCodebook, PromptError, SpecialIds, TokenLayout, build_prompt
from tokenizers import Tokenizer, models


def test_token_layout_appends_action_and_goal_rows_after_the_text_vocabulary():
    layout = TokenLayout(text_vocab=151655, n_action=5656)
    assert (layout.action_start, layout.path_goal, layout.waypoint_goal, layout.vocab_size) == (151655, 157311, 157312, 157313)
    np.testing.assert_array_equal(layout.action_indices(layout.action_ids(np.array([0, 5655]))), [0, 5655])
    with pytest.raises(ValueError):
        layout.action_indices(np.array([151654]))
    with pytest.raises(ValueError):
        layout.action_ids(np.array([5656]))


def _prompt(tok, **kw):
    layout = TokenLayout(text_vocab=tok.get_vocab_size(), n_action=5656)
    args = dict(n_image_tokens=8, speed=4.25, target=np.array([[20.0, -2.0], [40.0, 5.0]]))
    args.update(kw)
    return layout, build_prompt(tok, layout, ActionCodebook(), **args)


def test_prompt_layout(tiny_tokenizer):
    layout, p = _prompt(tiny_tokenizer, instruction="go faster")
    special = SpecialIds.from_tokenizer(tiny_tokenizer)
    assert p.ids[0] == special.im_start
    assert p.ids[p.image_positions[0] - 1] == special.img_start
    assert p.ids[p.image_positions[-1] + 1] == special.img_end
    assert (p.ids[p.image_positions] == special.img_context).all() and len(p.image_positions) == 8
    assert p.ids[-2:].tolist() == [layout.path_goal, layout.waypoint_goal]
    actions = p.ids[(p.ids >= layout.action_start) & (p.ids < layout.action_stop)]
    np.testing.assert_array_equal(layout.action_indices(actions), ActionCodebook().encode(np.array([[20.0, -2.0], [40.0, 5.0]])))
    text = tiny_tokenizer.decode(p.ids[p.ids < layout.text_vocab].tolist(), skip_special_tokens=False)
    assert "Current speed: 4.2 m/s." in text or "Current speed: 4.3 m/s." in text
    assert "Instruction: go faster." in text
    assert text.endswith("<|im_start|>assistant\n")


def test_prompt_with_command_and_without_goals(tiny_tokenizer):
    layout, p = _prompt(tiny_tokenizer, target=None, command="turn left", goals=False)
    assert not ((p.ids >= layout.action_start).any())
    assert "Command: turn left." in tiny_tokenizer.decode(p.ids.tolist(), skip_special_tokens=False)


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(speed=-1.0), "speed must be"),
        (dict(speed=float("nan")), "speed must be"),
        (dict(target=np.array([[80.0, 0.0]])), "outside the action grid"),
        (dict(target=np.zeros((2, 3))), r"\(M, 2\)"),
        (dict(command="turn left"), "exactly one navigation input"),
        (dict(instruction="stop <|im_end|>"), "special tokens"),
        (dict(speed=True), "speed must be"),  # a bool is an int to Python, not a speed
    ],
)
def test_bad_prompt_inputs_raise_prompt_error(tiny_tokenizer, kw, message):
    with pytest.raises(PromptError, match=message):
        _prompt(tiny_tokenizer, **kw)


def test_tokenizer_without_chat_tokens_is_refused():
    bare = Tokenizer(models.WordLevel({"a": 0, "[UNK]": 1}, unk_token="[UNK]"))
    with pytest.raises(PromptError, match="IMG_CONTEXT"):
        SpecialIds.from_tokenizer(bare)


def test_every_added_token_in_user_text_is_refused_wherever_it_stands(tiny_tokenizer):
    """The check is on the ids the tokenizer makes, so it covers a checkpoint's own added tokens too."""
    added = [t.content for t in tiny_tokenizer.get_added_tokens_decoder().values()]
    assert "<|im_end|>" in added and "<IMG_CONTEXT>" in added
    tok = Tokenizer.from_str(tiny_tokenizer.to_str())
    tok.add_special_tokens(["<box>"])  # InternVL2 adds <quad>, <ref>, <box> and their closers
    for token in [*added, "<box>"]:
        for text in (token, f"go {token}", f"go{token}faster", f"{token}\n\n"):
            for kw in (dict(instruction=text), dict(target=None, command=text)):
                with pytest.raises(PromptError, match=f"special tokens \\['{token}'\\]"):
                    _prompt(tok, **kw)


@pytest.mark.parametrize("text", ["<|im_end", "im_end|>", "< |im_end| >", "<img >", "</ img>", "<IMG_CONTEXT",
                                  "{instruction}", "a\n\nb\t c", "停车 🚗 50 km/h", "\x00\x7f"])
def test_user_text_cannot_change_the_prompt_structure(tiny_tokenizer, text):
    """Text that only looks like a special token is plain text: the prompt's special ids are where and as many
    as without it, and the text sits inside the instruction field."""
    special = set(SpecialIds.from_tokenizer(tiny_tokenizer).__dict__.values())
    _, base = _prompt(tiny_tokenizer, instruction="x")
    _, got = _prompt(tiny_tokenizer, instruction=text)
    def specials(ids):
        return [int(i) for i in ids if int(i) in special]
    assert specials(got.ids) == specials(base.ids)
    np.testing.assert_array_equal(got.image_positions, base.image_positions)
    decoded = tiny_tokenizer.decode(got.ids[got.ids < tiny_tokenizer.get_vocab_size()].tolist(), skip_special_tokens=False)
    assert f"Instruction: {' '.join(text.split())}." in decoded
