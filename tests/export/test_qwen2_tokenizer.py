"""Qwen2's tokenizer built from the published slow-tokenizer files, against two implementations nobody here
wrote: tiktoken on the same ranks with Qwen2's split pattern, and transformers' Qwen2Tokenizer on the same files."""

import json
import shutil
import unicodedata

import pytest
from linkvla.core.prompt import PromptTemplate
from linkvla.export.qwen2_tokenizer import (
    INTERNVL2_ADDED,
    QWEN2_SPECIAL,
    QWEN2_SPLIT,
    TokenizerFilesError,
    bytes_to_unicode,
    qwen2_ranks,
    ranks_to_vocab_merges,
    read_tiktoken,
    tokenizer_from_slow_files,
    write_vocab_merges,
)
from linkvla.sim.language import corpus as world_corpus

ADDED = {**QWEN2_SPECIAL, **INTERNVL2_ADDED}
_T = PromptTemplate()
CORPUS = [
    # the prompt template, filled in, with its special tokens
    _T.user_open + "<img>" + "<IMG_CONTEXT>" * 3 + "</img>" + _T.speed.format(speed=6.0) + _T.target
    + _T.instruction.format(instruction="go faster") + _T.question + _T.assistant_open,
    _T.explain_question, _T.trajectory, _T.command.format(command="turn left at the next intersection"),
    # SimLingo-style commentary and the synthetic world's words
    "Follow the route. Accelerate to reach the target speed because the road ahead is clear.",
    "Stop because of the red light; then remain stopped until it turns green.",
    *world_corpus()[:40],
    # numbers and units
    "Current speed: 13.9 m/s (50 km/h), target 30.0,-2.5 m; 1e-6, 3.14159, 100%, -273.15 °C, 1,024 px, 0.5x",
    "2026-12-16T09:06:31Z 12:30 am 1st 22nd 007 ½ ¾ Ⅻ ٣ ๓",
    # runs of spaces, tabs and newlines
    "a  b   c    d\t\te\n\nf\r\n\r\ng \n \n  h   \n", "   leading", "trailing   ", "\n\n\n", "    ", "",
    # punctuation and contractions
    "It's, they're; we've: I'm... you'll! he'd? IT'S THEY'RE -- (a) [b] {c} <d> \"e\" 'f' `g` ~h^ |i| \\j/ @k #l $m &n *o",
    "<|im_start|>user\nhello<|im_end|>\n<|im_start|>assistant\n", "<box>[[12, 34, 56, 78]]</box><ref>car</ref><quad></quad>",
    "a<img>b</img>c<IMG_CONTEXT><|endoftext|>d", "<|im_end", "< img>", "<IMG_CONTEXT", "<|extra_0|>",
    # Chinese, other scripts, emoji
    "前方路口左转，注意行人。限速每小时六十公里。", "請減速慢行", "右折してください", "좌회전하세요", "Überholen verboten, Straße glatt",
    "🚗🚦🛑 👩‍👩‍👧‍👦 🇩🇪 ✋🏽 ❤️", "e\u0301 vs é", "Å vs Å", "ﬁ ﬂ ﬃ",
    # invalid-looking sequences: replacement and control characters, stray combining marks, mojibake
    "\ufffd\ufffd broken \x00\x01\x1b[31m red\x7f", "\u200b\u200d\ufeff zero width", "\u0301\u0302 alone",
    "Ã©tÃ© â€™quoteâ€™", "\ue000 private use \U0010fffd", "\\x80\\xff not bytes",
]


@pytest.fixture(scope="module")
def ours(qwen2_vocab):
    return tokenizer_from_slow_files(qwen2_vocab)


def test_vocabulary_size_and_every_added_token_id(ours):
    assert ours.get_vocab_size(with_added_tokens=True) == 151_655
    for content, i in ADDED.items():
        assert ours.token_to_id(content) == i
        assert ours.encode(content, add_special_tokens=False).ids == [i]
        # never split, whatever surrounds it
        ids = ours.encode(f"x{content}y {content}\n{content}{content}", add_special_tokens=False).ids
        assert ids.count(i) == 4


def test_ids_equal_tiktoken_on_the_same_ranks(ours):
    tiktoken = pytest.importorskip("tiktoken", reason="tiktoken is in the dev extra")
    enc = tiktoken.Encoding("qwen2-internvl2", pat_str=QWEN2_SPLIT, mergeable_ranks=qwen2_ranks(), special_tokens=ADDED)
    for text in CORPUS:
        want = enc.encode(unicodedata.normalize("NFC", text), allowed_special="all")
        assert ours.encode(text, add_special_tokens=False).ids == want, text


def test_ids_equal_transformers_on_the_same_files(ours, qwen2_vocab, tmp_path):
    transformers = pytest.importorskip("transformers", reason="transformers is in the dev extra")
    hf = transformers.Qwen2Tokenizer.from_pretrained(str(qwen2_vocab))
    assert [hf.convert_tokens_to_ids(t) for t in ADDED] == list(ADDED.values())
    for text in CORPUS:
        assert ours.encode(text, add_special_tokens=False).ids == hf(text, add_special_tokens=False)["input_ids"], text
    # and transformers reads the tokenizer.json built here the same way
    ours.save(str(tmp_path / "tokenizer.json"))
    fast = transformers.PreTrainedTokenizerFast(tokenizer_file=str(tmp_path / "tokenizer.json"))
    for text in CORPUS:
        assert fast(text, add_special_tokens=False)["input_ids"] == hf(text, add_special_tokens=False)["input_ids"]


def test_decoding_gives_back_the_normalised_text(ours):
    for text in CORPUS:
        assert ours.decode(ours.encode(text, add_special_tokens=False).ids, skip_special_tokens=False) == \
            unicodedata.normalize("NFC", text)


def test_byte_map_and_a_conversion_by_hand():
    chars = bytes_to_unicode()
    assert len(set(chars.values())) == 256 and all(c.isprintable() and not c.isspace() for c in chars.values())
    assert chars[ord(" ")] == "Ġ" and chars[ord("\n")] == "Ċ" and chars[ord("a")] == "a"
    # "abc" is "ab" + "c", not "a" + "bc": "ab" (rank 3) merges before "bc" (rank 5) could
    ranks = {b"a": 0, b"b": 1, b"c": 2, b"ab": 3, b" ": 4, b"bc": 5, b"abc": 6, b" a": 7}
    vocab, merges = ranks_to_vocab_merges(ranks)
    assert vocab == {"a": 0, "b": 1, "c": 2, "ab": 3, "Ġ": 4, "bc": 5, "abc": 6, "Ġa": 7}
    assert merges == [("a", "b"), ("b", "c"), ("ab", "c"), ("Ġ", "a")]
    with pytest.raises(TokenizerFilesError, match="not the merge of two lower-ranked tokens"):
        ranks_to_vocab_merges({b"a": 0, b"b": 1, b"c": 2, b"abc": 3})


def _small_files(path, added):
    path.mkdir()
    write_vocab_merges(path, *ranks_to_vocab_merges({b"a": 0, b"b": 1, b"ab": 2}))
    (path / "added_tokens.json").write_text(json.dumps(added))
    return path


def test_added_tokens_json_alone_gives_the_ids(tmp_path):
    tok = tokenizer_from_slow_files(_small_files(tmp_path / "ok", {"<|endoftext|>": 3, "<img>": 4}))
    assert tok.encode("ab<img>a", add_special_tokens=False).ids == [2, 4, 0]


def test_an_added_token_id_off_the_vocabulary_end_is_refused(tmp_path):
    with pytest.raises(TokenizerFilesError, match="'<img>' has id 9 .* must follow the vocabulary without gaps"):
        tokenizer_from_slow_files(_small_files(tmp_path / "gap", {"<|endoftext|>": 3, "<img>": 9}))
    with pytest.raises(TokenizerFilesError, match="has id 1"):
        tokenizer_from_slow_files(_small_files(tmp_path / "clash", {"<img>": 1}))


def test_a_malformed_merges_line_names_file_and_line(tmp_path, qwen2_vocab):
    bad = tmp_path / "bad"
    shutil.copytree(qwen2_vocab, bad)
    with open(bad / "merges.txt", "a", encoding="utf-8") as f:
        f.write("a b c\n")
    with pytest.raises(TokenizerFilesError, match=r"merges.txt:151389: expected two space-separated symbols"):
        tokenizer_from_slow_files(bad)


def test_a_malformed_tiktoken_line_names_file_and_line(tmp_path):
    (tmp_path / "r.tiktoken").write_bytes(b"YQ== 0\nYg== 1\nnot-base64! 2\n")
    with pytest.raises(TokenizerFilesError, match=r"r.tiktoken:3: expected `base64-token rank`"):
        read_tiktoken(tmp_path / "r.tiktoken")


def test_the_real_size_preset_prompt_has_qwen2_lengths(tmp_path):
    import numpy as np
    from linkvla.core.prompt import build_prompt, load_tokenizer
    from linkvla.core.shipped import TINY_TOKENIZER
    from linkvla.export.cache_export import preset_tokenizer
    from linkvla.export.config import preset

    assert preset_tokenizer(preset("tiny"), tmp_path) == TINY_TOKENIZER
    cfg = preset("internvl2-1b")
    tok = load_tokenizer(preset_tokenizer(cfg, tmp_path))
    assert tok.get_vocab_size(with_added_tokens=True) == cfg.language.text_vocab == 151_655
    prompt = build_prompt(tok, cfg.layout, cfg.action.codebook(), n_image_tokens=512, speed=6.0,
                          target=np.array([[30.0, -2.0]]), instruction="go faster")
    # By hand, in Qwen2's pieces: <|im_start|> user \n | <img> 512 x <IMG_CONTEXT> </img> |
    # \n Current ␣speed : ␣ 6 . 0 ␣m /s . | ␣Target ␣waypoints : | 1 action token | ␣Instruction : ␣go ␣faster . |
    # ␣Predict ␣the ␣waypoints . <|im_end|> \n | <|im_start|> assistant \n | 2 goal tokens
    assert len(prompt.ids) == 3 + 514 + 11 + 3 + 1 + 5 + 6 + 3 + 2 == 548
