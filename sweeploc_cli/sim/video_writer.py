"""Encoding frames to video as they are made (frames are never all held in memory)."""

from __future__ import annotations

from pathlib import Path

import cv2

from sweeploc_cli.errors import SweepLocError


class VideoSink:
    """MPEG-4 Part 2 ('mp4v', the encoder this OpenCV build has) at a constant frame rate."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]):
        self.path = Path(path)
        self.size = size
        self.writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if not self.writer.isOpened():
            raise SweepLocError(f"cannot open a video encoder for {path}")
        self.frames = 0

    def write(self, frame) -> None:
        if (frame.shape[1], frame.shape[0]) != self.size:
            raise ValueError(f"frame size {frame.shape[1]}x{frame.shape[0]} != {self.size}")
        self.writer.write(frame)
        self.frames += 1

    def close(self) -> None:
        self.writer.release()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
