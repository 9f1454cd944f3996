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


def frames(args) -> Iterator[FrameIn]:
    if args.image:
        yield FrameIn(Path(args.image).name, _read(args.image), _bytes(args.image) if args.record else None)
    elif args.images:
        files = sorted(p for p in Path(args.images).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError(f"no image files ({', '.join(sorted(IMAGE_SUFFIXES))}) in {args.images}")
        for f in files:
            yield FrameIn(f.name, _read(f), _bytes(f) if args.record else None)
    else:
        cap = cv2.VideoCapture(str(args.video))
        if not cap.isOpened():
            raise InputError(f"cannot open video {args.video}")
        i = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            yield FrameIn(f"{Path(args.video).name}#{i}", frame)
            i += 1
        cap.release()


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


