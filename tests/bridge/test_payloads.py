import cv2
import numpy as np
import pytest
from linkvla.bridge import payloads as pl


@pytest.fixture(scope="module")
def image():
    return np.random.default_rng(0).integers(0, 255, (48, 96, 3), np.uint8)


def test_every_frame_format_decodes(image):
    jpg = cv2.imencode(".jpg", image)[1].tobytes()
    png = cv2.imencode(".png", image)[1].tobytes()
    f = pl.decode_frame(jpg, pl.ATTACHMENT.pack(41, 123_456))
    assert (f.kind, f.seq, f.stamp_ns, f.image.shape) == ("jpeg", 41, 123_456, (48, 96, 3))
    f = pl.decode_frame(png)
    assert f.kind == "png" and f.seq is None and np.array_equal(f.image, image)  # PNG is lossless
    f = pl.decode_frame(pl.encode_raw(image, 7, 99))
    assert (f.kind, f.seq, f.stamp_ns) == ("raw", 7, 99) and np.array_equal(f.image, image)
    f = pl.decode_frame(pl.encode_ros_image(jpg, 12_000_000_345))
    assert f.kind == "ros" and f.stamp_ns == 12_000_000_345 and f.image.shape == (48, 96, 3)


@pytest.mark.parametrize("make, message", [
    (lambda img: cv2.imencode(".jpg", img)[1].tobytes()[:200], "cannot be decoded"),
    (lambda img: pl.encode_raw(img, 1, 1)[:-3], "needs"),
    (lambda img: b"LVRW\x02" + bytes(40), "version 2"),
    (lambda img: b"\x00\x01\x00\x00" + bytes(range(200)), "neither JPEG"),
    (lambda img: bytes(pl.MAX_FRAME_BYTES + 1), "over the"),
    (lambda img: b"", "neither JPEG"),
])
def test_malformed_frames_say_what_is_wrong(image, make, message):
    with pytest.raises(pl.MalformedPayload, match=message):
        pl.decode_frame(make(image))


def test_scalar_inputs():
    assert pl.decode_speed(b"6.5") == 6.5 and pl.decode_speed(b'{"speed": 3}') == 3.0
    for bad, fn in ((b"fast", pl.decode_speed), (b"-3", pl.decode_speed), (b"nan", pl.decode_speed),
                    (b"30", pl.decode_target), (b"\xff\xfe", pl.decode_target)):
        with pytest.raises(pl.MalformedPayload):
            fn(bad)
    with pytest.raises(pl.MalformedPayload, match="UTF-8"):
        pl.decode_text(b"go \xff faster", "instruction")


@pytest.mark.parametrize("payload, points", [
    (b"30,-4", [(30.0, -4.0)]),
    (b'{"x": 1, "y": 2}', [(1.0, 2.0)]),
    (b"[30, -4]", [(30.0, -4.0)]),
    (b"20,0.5;36,-1.25", [(20.0, 0.5), (36.0, -1.25)]),  # the two route points the world gives the model
    (b"[[20, 0.5], [36, -1.25]]", [(20.0, 0.5), (36.0, -1.25)]),
])
def test_a_target_is_one_point_or_several(payload, points):
    assert list(pl.decode_target(payload)) == points


@pytest.mark.parametrize("payload, message", [
    (b"30", "target must be"), (b"30,-4;", "target must be"), (b"[[1, 2, 3]]", "target must be"),
    (b"[]", "target must be"), (b"[[true, 1]]", "target must be"), (b"nan,1", "finite"),
    (b";".join([b"1,2"] * 9), "at most 8"),
])
def test_a_malformed_target_says_what_is_expected(payload, message):
    with pytest.raises(pl.MalformedPayload, match=message):
        pl.decode_target(payload)


def _record():
    path = [[float(i), 0.1 * i] for i in range(1, 21)]
    speed = [[0.5 * i, 0.0] for i in range(1, 11)]
    return {"seq": 5, "frame_stamp_ns": 1_500_000_000_123, "plan_stamp_ns": 1_500_000_100_000, "latency_ms": 12.5,
            "valid": True, "path": path, "speed_waypoints": speed, "controls": {"desired_speed": 2.0, "heading": 0.1}}


def test_binary_plan_round_trip():
    rec = _record()
    back = pl.decode_plan_binary(pl.plan_binary(rec))
    assert back["seq"] == 5 and back["valid"] and back["latency_ms"] == 12.5
    np.testing.assert_allclose(back["path"], rec["path"], atol=1e-6)
    np.testing.assert_allclose(back["speed_waypoints"], rec["speed_waypoints"], atol=1e-6)
    assert len(pl.plan_binary(rec)) == pl.PLAN_HEADER.size + 30 * 8


def test_ros_path_uses_rep103_axes():
    rec = _record()
    pts = pl.decode_ros_path(pl.plan_ros_path(rec))
    np.testing.assert_allclose(pts[:, 0], [p[0] for p in rec["path"]])
    np.testing.assert_allclose(pts[:, 1], [-p[1] for p in rec["path"]])  # y right -> y left


DOC_TYPES = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "f32": "f", "pad": "x"}


def _documented_layout(key: str) -> tuple[str, int]:
    """The struct format and byte count that docs/bridge.md's key table gives for `key`'s header: the magic
    in quotes, then comma-separated fields each naming one type of DOC_TYPES, up to "then"."""
    import re
    from pathlib import Path

    doc = (Path(__file__).parents[2] / "docs" / "bridge.md").read_text()
    (row,) = [line for line in doc.splitlines() if line.startswith(f"| `<prefix>/{key}` |")]
    magic, fields = re.search(r'"(LV[A-Z]{2})"`?,(.*?), then', row).groups()
    # the size is given as "N-byte header" before the magic or "(N bytes)" after the fields
    size = re.search(r'(\d+)-byte header `?"LV', row) or re.search(r"\((\d+) bytes\), then", row)
    size = int(size.group(1))
    fmt = f"<{len(magic)}s"
    for part in fields.split(","):
        words = re.findall(r"[a-z0-9]+", part)
        kinds = ["pad"] if words[:1] == ["pad"] else [w for w in words if w in DOC_TYPES]  # "pad u8": one pad byte
        assert len(kinds) == 1, f"{key}: cannot tell the type of {part!r}"
        fmt += DOC_TYPES[kinds[0]]
    return fmt, size


def test_the_documented_headers_are_the_bytes():
    import struct

    for key, header in (("plan/bin", pl.PLAN_HEADER), ("camera", pl.RAW_HEADER)):
        fmt, size = _documented_layout(key)
        assert fmt == header.format, (key, fmt, header.format)
        assert struct.calcsize(fmt) == size == header.size, (key, size, header.size)
