"""Where linkvla-run's frames come from: one image, a folder of images or a video.

Each source yields FrameIn items; a bad file becomes an exception in its item, so the run reports it and
goes on with the next frame. A replayed recording (linkvla-run --replay; bridge/recording.py) yields the
same items, with its frames' times, recorded inputs and recorded plans filled in.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .preprocess import InputError, load_image

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff"}


@dataclass
class FrameIn:
    name: str
    image: np.ndarray | Exception
    encoded: bytes | None = None  # the file's bytes (JPEG, PNG), recorded as they are
    stamp_ns: int | None = None  # the recording's time of a replayed frame
    inputs: dict | None = None  # a replayed frame's recorded inputs
    recorded: dict | None = None  # a replayed frame's recorded plan


def frames(*, image: Path | None = None, images: Path | None = None, video: Path | None = None,
           keep_bytes: bool = False) -> Iterator[FrameIn]:
    """The frames of one source: an image file, a folder of image files in name order, or a video. keep_bytes:
    each image file's bytes too, as a recording keeps them (a video's frames have none)."""
    if image is not None:
        yield FrameIn(Path(image).name, _read(image), _bytes(image) if keep_bytes else None)
    elif images is not None:
        files = sorted(p for p in Path(images).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError(f"no image files ({', '.join(sorted(IMAGE_SUFFIXES))}) in {images}")
        for f in files:
            yield FrameIn(f.name, _read(f), _bytes(f) if keep_bytes else None)
    elif video is not None:
        cap = cv2.VideoCapture(str(video))
        if not cap.isOpened():
            raise InputError(f"cannot open video {video}")
        i = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            yield FrameIn(f"{Path(video).name}#{i}", frame)
            i += 1
        cap.release()
    else:
        raise ValueError("frames() needs one source: image, images or video")


def _bytes(path: Path) -> bytes | None:
    try:
        return Path(path).read_bytes()
    except OSError:
        return None


def _read(path) -> np.ndarray | Exception:
    try:
        return load_image(path)
    except InputError as e:
        return e


