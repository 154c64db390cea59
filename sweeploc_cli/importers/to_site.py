"""A Plan (plan_model.py) turned into site.json's content, for one level (docs/import.md).

boundary    the level's outline (the union of its outline features, else of its units);
            a hole in it (a courtyard) becomes an obstacle: walls all round
accessible  the walkable units, joined across the doorways (openings) between them,
            minus the obstacles inside them (kiosks, columns, fixtures)
obstacles   everything in the boundary that is not accessible, cut into hole-free
            pieces, each of the kind of the unit or fixture it mostly is ("shop" for
            rooms, "wall" for the rest)
landmarks   one per sign candidate: on the front of its room nearest to its anchor,
            facing out into the accessible area; size, elevation (and facing, when the
            plan gives none) are defaults, listed in the landmark's `defaults`
zones       escalators, lifts and moving walkways, with default deflections
"""

from __future__ import annotations

import datetime as dt
import math
import re

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box
from shapely.ops import nearest_points

from sweeploc_cli.errors import InputError
from sweeploc_cli.importers.declination import wmm_declination
from sweeploc_cli.importers.local_frame import LocalFrame, check_lon_lat
from sweeploc_cli.importers.plan_model import (
    LANDMARK,
    MAGNETIC,
    OBSTACLE,
    OPENING,
    OUTLINE,
    ROOM,
    WALKABLE,
    Plan,
    PlanFeature,
)

DEFAULT_CEILING_M = 4.0  # plans rarely give heights
DEFAULT_BOARD = {"width_m": 2.0, "height_m": 0.6, "elevation_m": 2.8}
DEFAULT_CAMERA = {"size_px": [800, 600], "hfov_deg": 60.0}
# Magnetic zones by kind: (max deflection, range), as the bundled venues' generator uses.
ZONE_DEFAULTS = {"escalator": (20.0, 5.0), "lift": (28.0, 6.0), "moving_walkway": (15.0, 4.0)}
DOORWAY_HALF_DEPTH_M = 0.4  # an opening joins walkable units this far either side of it
MIN_PIECE_M2 = 0.05  # slivers left by snapping are dropped
MAX_ANCHOR_TO_FRONT_M = 15.0  # a sign candidate this far from any front is a plan error
FRONT_CLEARANCE_M = 0.5  # validate-site's: the point this far in front must be accessible

AREA_KINDS = (OUTLINE, WALKABLE, ROOM, OBSTACLE)  # what a level's outline and frame come from


def plan_to_site(
    plan: Plan,
    name: str,
    level: str | None = None,
    declination_deg: float | None = None,
    frame: LocalFrame | None = None,
) -> dict:
    """site.json's content for `level` of `plan` (its only level when None); the magnetic
    declination is the World Magnetic Model's at the venue today unless given. frame: the
    local plane (default: centred on this level; the levels of one site share the plan's)."""
    key = choose_level(plan, level)
    features = [f for f in plan.features if f.level in (key, None)]
    for feature in features:
        check_lon_lat(feature.geometry, feature.source)
        if feature.room is not None:
            check_lon_lat(feature.room, feature.source)
    areas = [f for f in features if f.kind in AREA_KINDS]
    if not any(f.kind == WALKABLE for f in areas):
        raise InputError(f"{plan.source}: {level_words(plan, key)} has no walkable unit")
    frame = frame or LocalFrame.around([f.geometry for f in areas])
    local = [_localized(f, frame) for f in features]
    boundary, holes = _boundary(local, plan, key)
    accessible = _accessible(local, boundary)
    obstacles = _obstacles(local, boundary, holes, accessible)
    site_area = boundary.difference(shapely.union_all([o[2] for o in obstacles]))
    landmarks = _landmarks(local, site_area, plan)
    zones = _zones(local)
    geography = frame.as_dict()
    if declination_deg is None:
        declination_deg, source = wmm_declination(frame.lat0, frame.lon0, dt.date.today())
    else:
        source = "given at import"
    geography.update(declination_deg=declination_deg, declination_source=source)
    level_info = plan.levels.get(key) if key else None
    return {
        "schema": "sweeploc.site",
        "schema_version": 2,
        "name": name,
        "description": f"Imported from {plan.format} plan {plan.source}"
        + (f", level {level_info.name} (ordinal {level_info.ordinal:g})" if level_info else "")
        + (f": {plan.title}" if plan.title else ""),
        "ceiling_height_m": DEFAULT_CEILING_M,
        "boundary": _ring(boundary),
        "obstacles": [
            {"id": oid, "kind": kind, "polygon": _ring(poly)} for oid, kind, poly in obstacles
        ],
        "accessible_area": None,
        "landmarks": landmarks,
        "camera": dict(DEFAULT_CAMERA),
        "magnetic_zones": zones,
        "geography": geography,
        "imported": {
            "format": plan.format,
            "source": plan.source,
            "level": key,
            "defaults": ["ceiling_height_m", "camera"],
        },
    }


def plan_frame(plan: Plan) -> LocalFrame:
    """One local plane for every level of the plan, so its levels share their metres."""
    areas = [f for f in plan.features if f.kind in AREA_KINDS]
    for feature in areas:
        check_lon_lat(feature.geometry, feature.source)
    if not areas:
        raise InputError(f"{plan.source} has no area to import")
    return LocalFrame.around([f.geometry for f in areas])


def choose_level(plan: Plan, level: str | None) -> str | None:
    if not plan.levels:
        if level is not None:
            raise InputError(f"{plan.source} has no levels; drop --level")
        return None
    if level is None:
        if len(plan.levels) == 1:
            return next(iter(plan.levels))
        raise InputError(
            f"{plan.source} has {len(plan.levels)} levels ({level_list(plan)}): choose one "
            "with --level"
        )
    for key, info in plan.levels.items():
        if level in (key, info.name) or _same_ordinal(level, info.ordinal):
            return key
    raise InputError(f"{plan.source} has no level {level!r} (it has {level_list(plan)})")


def level_list(plan: Plan) -> str:
    ordered = sorted(plan.levels.values(), key=lambda lv: lv.ordinal)
    return ", ".join(f"{lv.ordinal:g} {lv.name!r}" for lv in ordered)


def level_words(plan: Plan, key: str | None) -> str:
    return f"level {plan.levels[key].name!r}" if key else "the plan"


def _same_ordinal(text: str, ordinal: float) -> bool:
    try:
        return float(text) == ordinal
    except ValueError:
        return False


def _localized(feature: PlanFeature, frame: LocalFrame) -> PlanFeature:
    geometry = frame.to_local(feature.geometry)
    room = frame.to_local(feature.room) if feature.room is not None else None
    return PlanFeature(
        feature.kind, geometry, feature.source, feature.level, feature.name,
        feature.subkind, room, feature.properties,
    )  # fmt: skip


def _areas(features, kind) -> list:
    return [f for f in features if f.kind == kind and f.geometry.area > 0]


def _boundary(features, plan: Plan, key) -> tuple[Polygon, list[Polygon]]:
    """The outer ring of the level, and the holes in it (courtyards)."""
    outlines = _areas(features, OUTLINE)
    parts = outlines or _areas(features, WALKABLE) + _areas(features, ROOM)
    shape = shapely.union_all([f.geometry for f in parts])
    polygons = [g for g in getattr(shape, "geoms", [shape]) if isinstance(g, Polygon)]
    if not polygons:
        raise InputError(f"{plan.source}: {level_words(plan, key)} has no area")
    largest = max(polygons, key=lambda p: p.area)
    if len(polygons) > 1 and sum(p.area for p in polygons) > 1.01 * largest.area:
        raise InputError(
            f"{plan.source}: {level_words(plan, key)} is {len(polygons)} separate buildings; "
            "a site is one connected floor (import one building's features)"
        )
    return Polygon(largest.exterior), [Polygon(ring) for ring in largest.interiors]


def _accessible(features, boundary: Polygon):
    walkable = [f.geometry for f in _areas(features, WALKABLE)]
    pieces = list(walkable)
    for opening in (f for f in features if f.kind == OPENING):
        doorway = opening.geometry.buffer(DOORWAY_HALF_DEPTH_M, cap_style="flat")
        if sum(doorway.intersects(w) for w in walkable) >= 2:  # joins two walkable units
            pieces.append(doorway)
    area = shapely.union_all(pieces).intersection(boundary)
    # Rooms are solid even where a sloppily drawn corridor runs under them.
    solids = [f.geometry for f in _areas(features, OBSTACLE) + _areas(features, ROOM)]
    if solids:
        area = area.difference(shapely.union_all(solids))
    return shapely.set_precision(area, 0.01)


def _obstacles(features, boundary, holes, accessible) -> list[tuple[str, str, Polygon]]:
    """(id, kind, polygon) of every hole-free piece of the boundary that is not accessible:
    each room and solid of the plan where it lies there ("shop" for rooms), the courtyards
    ("other"), and what is left ("wall")."""
    labelled = [(f.geometry, "shop") for f in _areas(features, ROOM)]
    labelled += [(f.geometry, f.subkind or "other") for f in _areas(features, OBSTACLE)]
    labelled += [(hole, "other") for hole in holes]
    rest = boundary.difference(accessible)
    shapes = []
    for shape, kind in labelled:
        part = shapely.set_precision(shape.intersection(rest), 0.01)
        shapes += [(piece, kind) for piece in _polygons(part)]
        rest = rest.difference(shape)
    shapes += [(piece, "wall") for piece in _polygons(shapely.set_precision(rest, 0.01))]
    pieces = [(p, kind) for poly, kind in shapes for p in _without_holes(poly)]
    pieces.sort(key=lambda pk: (round(pk[0].bounds[1], 2), round(pk[0].bounds[0], 2)))
    counts: dict[str, int] = {}
    out = []
    for poly, kind in pieces:
        if poly.area < MIN_PIECE_M2:
            continue
        counts[kind] = counts.get(kind, 0) + 1
        out.append((f"{kind}-{counts[kind]}", kind, poly))
    return out


def _polygons(shape) -> list[Polygon]:
    return [g for g in getattr(shape, "geoms", [shape]) if isinstance(g, Polygon) and g.area > 0]


def _without_holes(poly: Polygon) -> list[Polygon]:
    """poly cut into pieces without holes: split through a hole, left and right of it."""
    if not poly.interiors:
        return [poly]
    x = Polygon(poly.interiors[0]).centroid.x
    minx, miny, maxx, maxy = poly.bounds
    halves = [box(minx - 1, miny - 1, x, maxy + 1), box(x, miny - 1, maxx + 1, maxy + 1)]
    out = []
    for half in halves:
        for part in _polygons(shapely.set_precision(poly.intersection(half), 0.01)):
            out += _without_holes(part)
    return out


def _landmarks(features, site_area, plan: Plan) -> list[dict]:
    """Each sign candidate on the front of its room nearest to its anchor, facing out."""
    fronts = site_area.boundary
    out, used = [], set()
    for feature in (f for f in features if f.kind == LANDMARK):
        anchor = (
            feature.geometry.centroid
            if not isinstance(feature.geometry, Point)
            else feature.geometry
        )
        edge = fronts
        if feature.room is not None and feature.room.area > 0:
            shared = feature.room.buffer(0.05).intersection(fronts)
            if not shared.is_empty:
                edge = shared
        on_front = nearest_points(edge, anchor)[0]
        if on_front.distance(anchor) > MAX_ANCHOR_TO_FRONT_M:
            raise InputError(
                f"{feature.source}: {feature.name!r} is {on_front.distance(anchor):.0f} m from "
                "any wall facing a walkable area"
            )
        given = feature.properties
        facing = given.get("facing_deg")
        defaults = [k for k in ("width_m", "height_m", "elevation_m") if k not in given]
        if facing is None:
            facing = _facing_out(on_front, edge, site_area)
            defaults.insert(0, "facing_deg")
        xy = np.asarray(on_front.coords[0])
        landmark = {
            "id": _unique_id(feature.name or "landmark", used),
            "name": feature.name or "unnamed",
            "xy_m": [round(float(xy[0]), 3), round(float(xy[1]), 3)],
            "facing_deg": round(float(facing) % 360, 2),
            **{k: float(given.get(k, DEFAULT_BOARD[k])) for k in DEFAULT_BOARD},
            "logo": given.get("logo"),
            "defaults": defaults,
            "source": feature.source,
        }
        out.append(landmark)
    return out


def _facing_out(point: Point, edge, site_area) -> float:
    """The heading (deg clockwise from north) from `point` out into the accessible area:
    the normal of the front it stands on, on the side FRONT_CLEARANCE_M ahead is
    accessible; at a corner, where neither normal is, the direction with most room ahead."""
    segments = _segments(edge)
    if len(segments):
        a, b = segments[:, 0], segments[:, 1]
        ab = b - a
        p = np.array(point.coords[0])
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum((ab**2).sum(1), 1e-12), 0, 1)
        nearest = int(np.argmin(np.hypot(*(a + t[:, None] * ab - p).T)))
        dx, dy = ab[nearest] / max(float(np.hypot(*ab[nearest])), 1e-12)
        for nx, ny in ((dy, -dx), (-dy, dx)):
            if site_area.covers(
                Point(p[0] + FRONT_CLEARANCE_M * nx, p[1] + FRONT_CLEARANCE_M * ny)
            ):
                return math.degrees(math.atan2(nx, ny)) % 360.0
    best, best_room = 0.0, -1.0
    for heading in np.arange(0.0, 360.0, 5.0):
        rad = math.radians(heading)
        ahead = Point(point.x + FRONT_CLEARANCE_M * math.sin(rad),
                      point.y + FRONT_CLEARANCE_M * math.cos(rad))  # fmt: skip
        if site_area.covers(ahead):
            room = site_area.boundary.distance(ahead)
            if room > best_room:
                best, best_room = float(heading), room
    return best


def _segments(lines) -> np.ndarray:
    """(n, 2, 2) the straight pieces of a (multi)line or polygon outline."""
    pieces = []
    for part in shapely.get_parts(shapely.boundary(lines) if lines.area > 0 else lines):
        coords = shapely.get_coordinates(part)
        if len(coords) >= 2:
            pieces.append(np.stack([coords[:-1], coords[1:]], axis=1))
    return np.concatenate(pieces) if pieces else np.zeros((0, 2, 2))


def _unique_id(name: str, used: set) -> str:
    base = re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")[:40] or "landmark"
    candidate, n = base, 2
    while candidate in used:
        candidate, n = f"{base}-{n}", n + 1
    used.add(candidate)
    return candidate


def _zones(features) -> list[dict]:
    out, counts = [], {}
    for feature in (f for f in features if f.kind == MAGNETIC):
        kind = feature.subkind or "other"
        deflection, reach = ZONE_DEFAULTS.get(kind, (15.0, 4.0))
        for poly in _polygons(feature.geometry):
            counts[kind] = counts.get(kind, 0) + 1
            out.append({
                "id": f"{kind}-{counts[kind]}", "kind": kind, "polygon": _ring(poly),
                "max_deflection_deg": deflection, "range_m": reach,
            })  # fmt: skip
    return out


def _ring(poly: Polygon) -> list:
    coords = list(shapely.geometry.polygon.orient(poly).exterior.coords)[:-1]
    return [[round(x, 3), round(y, 3)] for x, y in coords]
