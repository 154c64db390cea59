"""Pedestrians: people walking straight through the accessible area near the user.

Each is a human-shaped sprite (head, torso, arms, legs with a walking gait) standing upright on
the floor, always turned towards the camera (a billboard). They occlude boards in the video and
in the truth (through the sprite's own alpha, so the two agree).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import shapely

SPRITE_H = 192
SPRITE_W = 72
GAIT_FRAMES = 4
SKIN = [(60, 90, 160), (80, 120, 190), (110, 150, 210), (40, 60, 100)]


@dataclass
class Pedestrian:
    start: np.ndarray  # (2,) position at t = 0
    velocity: np.ndarray  # (2,) m/s
    height_m: float
    width_m: float
    sprites: list  # GAIT_FRAMES of (bgr uint8, alpha float32)
    stride_hz: float

    def position(self, t: float) -> np.ndarray:
        return self.start + self.velocity * t

    def sprite(self, t: float):
        return self.sprites[int(t * self.stride_hz * GAIT_FRAMES) % GAIT_FRAMES]

    def as_dict(self) -> dict:
        return {
            "start_xy_m": [round(float(v), 3) for v in self.start],
            "velocity_xy_m_s": [round(float(v), 3) for v in self.velocity],
            "height_m": round(self.height_m, 3),
            "width_m": round(self.width_m, 3),
        }


def _draw_person(rng) -> list:
    """GAIT_FRAMES sprites of one person, drawn at 4x and reduced for smooth edges."""
    s = 4
    w, h = SPRITE_W * s, SPRITE_H * s
    skin = SKIN[rng.integers(len(SKIN))]
    shirt = tuple(int(v) for v in rng.integers(20, 235, 3))
    trousers = tuple(int(v) for v in rng.integers(15, 120, 3))
    frames = []
    for k in range(GAIT_FRAMES):
        swing = np.sin(2 * np.pi * k / GAIT_FRAMES)
        canvas = np.zeros((h, w, 4), np.uint8)
        cx = w // 2
        hip_y, foot_y = int(0.52 * h), h - 2
        for side in (-1, 1):
            foot_x = int(cx + side * 0.1 * w + side * swing * 0.12 * w)
            cv2.line(
                canvas,
                (cx + side * int(0.08 * w), hip_y),
                (foot_x, foot_y),
                (*trousers, 255),
                int(0.13 * w),
            )
        torso = np.array(
            [
                [cx - 0.2 * w, 0.2 * h],
                [cx + 0.2 * w, 0.2 * h],
                [cx + 0.16 * w, 0.55 * h],
                [cx - 0.16 * w, 0.55 * h],
            ],
            np.int32,
        )
        cv2.fillPoly(canvas, [torso], (*shirt, 255))
        for side in (-1, 1):
            hand = (int(cx + side * 0.27 * w - side * swing * 0.05 * w), int(0.52 * h))
            cv2.line(
                canvas,
                (cx + side * int(0.2 * w), int(0.23 * h)),
                hand,
                (*shirt, 255),
                int(0.09 * w),
            )
        cv2.ellipse(
            canvas, (cx, int(0.1 * h)), (int(0.11 * w), int(0.08 * h)), 0, 0, 360, (*skin, 255), -1
        )
        small = cv2.resize(canvas, (SPRITE_W, SPRITE_H), interpolation=cv2.INTER_AREA)
        frames.append((small[..., :3].copy(), small[..., 3].astype(np.float32) / 255.0))
    return frames


def spawn_pedestrians(geometry, body_xy, count: int, duration_s: float, rng) -> list[Pedestrian]:
    """`count` people on straight walks that stay accessible and pass within view of the user."""
    people = []
    body = np.asarray(body_xy, float)
    for _ in range(count):
        for _attempt in range(200):
            start = body + rng.uniform(-12, 12, 2)
            gap = np.linalg.norm(start - body)
            if not 1.5 <= gap <= 12 or not geometry.is_accessible(start):
                continue
            angle = rng.uniform(0, 2 * np.pi)
            velocity = rng.uniform(0.8, 1.5) * np.array([np.sin(angle), np.cos(angle)])
            end = start + velocity * duration_s
            path = shapely.LineString([start, end])
            clear_of_user = path.distance(shapely.Point(body)) >= 0.9
            if clear_of_user and geometry.accessible.covers(path.buffer(0.25)):
                people.append(
                    Pedestrian(
                        start,
                        velocity,
                        float(rng.uniform(1.55, 1.9)),
                        float(rng.uniform(0.5, 0.6)),
                        _draw_person(rng),
                        float(rng.uniform(0.8, 1.0)),
                    )
                )
                break
    return people


def occluded_by_people(people, t: float, camera, points) -> np.ndarray:
    """True where a person stands between the camera (3,) and each world point (N, 3)."""
    points = np.asarray(points, float)
    blocked = np.zeros(len(points), bool)
    for person in people:
        p = person.position(t)
        rel = p - camera[:2]
        dist = np.linalg.norm(rel)
        if dist < 0.3:
            continue
        ray = points - camera[None, :]
        ray_h = np.linalg.norm(ray[:, :2], axis=1)
        # Where the ray's horizontal projection is closest to the person's axis.
        along = (ray[:, :2] @ rel) / np.maximum(ray_h**2, 1e-9)
        forward = (along > 0) & (along < 1)
        # The billboard faces the camera: lateral offset measured perpendicular to `rel`.
        side = np.array([rel[1], -rel[0]]) / dist
        reach = (dist / np.maximum(ray[:, :2] @ (rel / dist), 1e-9))[:, None] * ray[:, :2]
        lateral = reach @ side
        z = camera[2] + ray[:, 2] * dist / np.maximum(ray[:, :2] @ (rel / dist), 1e-9)
        u = (lateral / person.width_m + 0.5) * SPRITE_W
        v = (person.height_m - z) / person.height_m * SPRITE_H
        inside = forward & (u >= 0) & (u < SPRITE_W) & (v >= 0) & (v < SPRITE_H)
        if inside.any():
            _, alpha = person.sprite(t)
            ui = np.clip(u[inside].astype(int), 0, SPRITE_W - 1)
            vi = np.clip(v[inside].astype(int), 0, SPRITE_H - 1)
            hit = np.zeros(len(points), bool)
            hit[np.flatnonzero(inside)] = alpha[vi, ui] > 0.5
            blocked |= hit
    return blocked


def draw_people(crop, col0, row0, strip, people, t: float) -> None:
    """Composite people (far to near) into `crop`, a region of `strip` starting at (col0, row0)."""
    origin = strip.origin
    order = sorted(people, key=lambda q: -np.linalg.norm(q.position(t) - origin[:2]))
    for person in order:
        rel = person.position(t) - origin[:2]
        dist = float(np.linalg.norm(rel))
        if dist < 0.4:
            continue
        heading = np.arctan2(rel[0], rel[1])
        col_c = float(strip.column_of(heading)) - col0
        half_w = np.arctan(person.width_m / 2 / dist) * strip.f_px
        top = float(strip.row_of((person.height_m - origin[2]) / dist)) - row0
        bottom = float(strip.row_of(-origin[2] / dist)) - row0
        x0, x1 = int(np.floor(col_c - half_w)), int(np.ceil(col_c + half_w))
        y0, y1 = int(np.floor(top)), int(np.ceil(bottom))
        if x1 <= 0 or y1 <= 0 or x0 >= crop.shape[1] or y0 >= crop.shape[0] or x1 - x0 < 1:
            continue
        bgr, alpha = person.sprite(t)
        bgr = cv2.resize(bgr, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        # Walls nearer than the person hide them, column by column.
        cols = np.arange(x0, x1) + col0
        in_strip = (cols >= 0) & (cols < len(strip.depth))
        visible = np.zeros(x1 - x0, bool)
        visible[in_strip] = strip.depth[cols[in_strip]] > dist
        alpha = alpha * visible[None, :]
        cx0, cy0 = max(x0, 0), max(y0, 0)
        cx1, cy1 = min(x1, crop.shape[1]), min(y1, crop.shape[0])
        a = alpha[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0, None]
        src = bgr[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0].astype(np.float32)
        dst = crop[cy0:cy1, cx0:cx1].astype(np.float32)
        crop[cy0:cy1, cx0:cx1] = (a * src + (1 - a) * dst).astype(np.uint8)
