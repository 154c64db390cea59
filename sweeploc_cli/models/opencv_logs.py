"""OpenCV and FFmpeg print their own complaints about a broken image or video ("readHeader
IHDR chunk shall be first", "moov atom not found") on the process's stderr, before our
one-line error. Importing this silences them, unless the user asks for them with
OPENCV_LOG_LEVEL or OPENCV_FFMPEG_LOGLEVEL (32 shows FFmpeg's)."""

from __future__ import annotations

import os

import cv2

os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # read when OpenCV first opens a file
if "OPENCV_LOG_LEVEL" not in os.environ:
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
