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
    ],
)
def test_bad_prompt_inputs_raise_prompt_error(tiny_tokenizer, kw, message):
    with pytest.raises(PromptError, match=message):
        _prompt(tiny_tokenizer, **kw)


def test_tokenizer_without_chat_tokens_is_refused():
    bare = Tokenizer(models.WordLevel({"a": 0, "[UNK]": 1}, unk_token="[UNK]"))
    with pytest.raises(PromptError, match="IMG_CONTEXT"):
        SpecialIds.from_tokenizer(bare)
