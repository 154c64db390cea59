"""Site pack model: load `site.json`, validate it completely, and expose its geometry.

The format is documented in docs/site-pack.md. Loading never stops at the first problem: every
problem is collected with its JSON path so the venue operator can fix them in one pass.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.validation import explain_validity

from sweeploc_cli.errors import SiteError
from sweeploc_cli.json_reader import JsonFileError, read_json_file
from sweeploc_cli.paths import file_name_problem, inside

SCHEMA = "sweeploc.site"
SCHEMA_VERSION = 2  # 2 adds `geography`; a version 1 file reads as version 2 without it
READABLE_VERSIONS = (1, 2)
OBSTACLE_KINDS = (
    "wall",
    "stall",
    "shop",
    "pillar",
    "seating",
    "kiosk",
    "escalator",
    "lift",
    "other",
)
MAX_LANDMARK_WALL_DISTANCE_M = 0.3
LEVELS_NOT_A_LEVEL = "the site has several levels; choose one with --level (or open its folder)"
# A landmark's values an import may have guessed (its `defaults`, docs/import.md).
GUESSABLE = ("facing_deg", "width_m", "height_m", "elevation_m")
FRONT_CLEARANCE_M = 0.5
_COLOR = re.compile(r"^#[0-9A-Fa-f]{6}$")


# Local metres: a venue spans at most a few km. Beyond this a number is a unit mistake (or an
# attack), and shapely's arithmetic overflows on values like 1e300.
MAX_COORDINATE_M = 1e6
# How much of a site is read: an airport has about 500 landmarks and build-site's tables grow
# with the square of the count; a floor plan's polygons have hundreds of corners, not 10,000s.
MAX_ITEMS = {
    "landmarks": 2000,
    "obstacles": 10_000,
    "magnetic_zones": 1000,
    "accessible_area": 1000,
}
MAX_POLYGON_POINTS = 10_000


@dataclass(frozen=True)
class Logo:
    source: str  # "simple-icons" or "image"
    slug: str | None = None
    color: str | None = None  # "#RRGGBB"
    path: Path | None = None  # absolute, for source == "image"


@dataclass(frozen=True)
class Landmark:
    id: str
    name: str
    xy_m: tuple[float, float]
    facing_deg: float
    width_m: float
    height_m: float
    elevation_m: float
    logo: Logo | None  # None: a board showing the name alone (an imported plan's candidate)
    defaults: tuple[str, ...] = ()  # the values an import guessed, for a person to check

    @property
    def facing_vector(self) -> np.ndarray:
        rad = math.radians(self.facing_deg)
        return np.array([math.sin(rad), math.cos(rad)])


@dataclass(frozen=True)
class Obstacle:
    id: str
    kind: str
    polygon: Polygon


@dataclass(frozen=True)
class MagneticZone:
    id: str
    kind: str
    polygon: Polygon
    max_deflection_deg: float
    range_m: float


@dataclass(frozen=True)
class Geography:
    """Where the site is on Earth, and how its map and a compass's north relate
    (docs/site-pack.md#geography): the map's +y is `map_rotation_deg` clockwise from true
    north, and magnetic north is `declination_deg` clockwise (east) of true north, so a true
    bearing is a magnetic heading plus the declination."""

    latitude: float
    longitude: float
    at_xy_m: tuple[float, float]
    map_rotation_deg: float = 0.0
    declination_deg: float = 0.0
    declination_source: str = ""

    @property
    def magnetic_to_map_deg(self) -> float:
        """What to add to a magnetic heading to make it a bearing on the map."""
        return self.declination_deg - self.map_rotation_deg


@dataclass(frozen=True)
class Camera:
    width_px: int
    height_px: int
    hfov_deg: float


@dataclass
class Site:
    name: str
    folder: Path
    ceiling_height_m: float
    boundary: Polygon
    obstacles: list[Obstacle]
    landmarks: list[Landmark]
    camera: Camera
    magnetic_zones: list[MagneticZone] = field(default_factory=list)
    accessible_override: shapely.Geometry | None = None
    description: str = ""
    geography: Geography | None = None

    @property
    def magnetic_to_map_deg(self) -> float:
        """What to add to a phone's (magnetic) heading to make it a map bearing: 0 for a
        site without geography, whose map north is taken for magnetic north."""
        return self.geography.magnetic_to_map_deg if self.geography else 0.0

    @cached_property
    def accessible_area(self) -> shapely.Geometry:
        area = self.boundary.difference(shapely.union_all([o.polygon for o in self.obstacles]))
        if self.accessible_override is not None:
            area = area.intersection(self.accessible_override)
        return area

    @cached_property
    def geometry(self):
        from sweeploc_cli.geometry.visibility import SiteGeometry

        return SiteGeometry(self)

    def landmark_index(self, landmark_id: str) -> int:
        for i, lm in enumerate(self.landmarks):
            if lm.id == landmark_id:
                return i
        raise KeyError(landmark_id)

    def statistics(self) -> dict:
        xy = np.array([lm.xy_m for lm in self.landmarks], dtype=float).reshape(-1, 2)
        nn = float("nan")
        if len(xy) >= 2:
            d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
            np.fill_diagonal(d, np.inf)
            nn = float(d.min(axis=1).mean())
        return {
            "name": self.name,
            "landmarks": len(self.landmarks),
            "obstacles": len(self.obstacles),
            "magnetic_zones": len(self.magnetic_zones),
            "floor_area_m2": round(self.boundary.area, 1),
            "accessible_area_m2": round(self.accessible_area.area, 1),
            "mean_nn_landmark_distance_m": round(nn, 2) if math.isfinite(nn) else None,
            "ceiling_height_m": self.ceiling_height_m,
        }


def site_json_path(path: str | Path) -> Path:
    """Accept the site folder, its site.json, or the name of a bundled site pack."""
    path = resolve_site(path)
    return path / "site.json" if path.is_dir() else path


def resolve_site(path: str | Path) -> Path:
    """`path` itself when it exists; else the bundled site pack of that name (`food_plaza`)."""
    path = Path(path)
    if path.exists() or len(path.parts) != 1:
        return path
    return bundled_site(str(path)) or path


def bundled_site(name: str) -> Path | None:
    """The folder of the bundled site pack `name` (installed as `sweeploc_sites`), or None."""
    try:
        import sweeploc_sites
    except ImportError:  # a partial install without the bundled venues
        return None
    return sweeploc_sites.folder(name)


def bundled_site_names() -> list[str]:
    try:
        import sweeploc_sites
    except ImportError:
        return []
    return sweeploc_sites.names()


def load_site(path: str | Path) -> Site:
    """Load and fully validate a site pack; raise SiteError listing every problem."""
    site, problems = check_site(path)
    if problems:
        raise SiteError(site_json_path(path), problems)
    return site


def check_site(path: str | Path) -> tuple[Site | None, list[str]]:
    """Return (site or None, problems) without raising for content problems."""
    json_path = site_json_path(path)
    if not json_path.exists():
        raise SiteError(json_path, ["no such site pack (expected a folder with site.json)"])
    try:
        raw = read_json_file(json_path)
    except (OSError, UnicodeDecodeError) as exc:
        raise SiteError(json_path, [f"cannot read: {exc}"]) from None
    except JsonFileError as exc:
        raise SiteError(json_path, [str(exc)]) from None
    except ValueError as exc:  # JSONDecodeError or JsonNestingError
        raise SiteError(json_path, [f"not valid JSON: {exc}"]) from None
    if not isinstance(raw, dict):
        raise SiteError(json_path, ["top level must be a JSON object"])
    if "levels" in raw:  # models/levels.py reads these; a command opens one of its levels
        raise SiteError(json_path, [LEVELS_NOT_A_LEVEL])
    parser = _SiteParser(raw, json_path.parent)
    site = parser.parse()
    return (site if not parser.problems else None), parser.problems


class _SiteParser:
    """Turns raw JSON into a Site, recording (path, message) problems instead of raising."""

    def __init__(self, raw: dict, folder: Path):
        self.raw = raw
        self.folder = folder
        self.problems: list[str] = []

    def problem(self, where: str, message: str) -> None:
        self.problems.append(f"{where}: {message}")

    # -- primitive readers -------------------------------------------------------------

    def number(self, obj: dict, key: str, where: str, *, positive=False, default=None):
        value = obj.get(key, default)
        if value is None:
            self.problem(f"{where}.{key}", "missing")
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.problem(f"{where}.{key}", f"must be a number, got {value!r}")
            return None
        if not math.isfinite(value):
            self.problem(f"{where}.{key}", "must be finite")
            return None
        if abs(value) > MAX_COORDINATE_M:
            self.problem(f"{where}.{key}", f"must be within +-{MAX_COORDINATE_M:g}, got {value:g}")
            return None
        if positive and value <= 0:
            self.problem(f"{where}.{key}", f"must be positive, got {value}")
            return None
        return float(value)

    def point(self, value, where: str):
        ok = (
            isinstance(value, (list, tuple))
            and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            and all(math.isfinite(v) and abs(v) <= MAX_COORDINATE_M for v in value)
        )
        if not ok:
            self.problem(
                where, f"must be [x, y] in metres within +-{MAX_COORDINATE_M:g}, got {value!r}"
            )
            return None
        return (float(value[0]), float(value[1]))

    def polygon(self, value, where: str) -> Polygon | None:
        if not isinstance(value, list) or len(value) < 3:
            self.problem(where, "must be a list of at least 3 [x, y] points")
            return None
        if len(value) > MAX_POLYGON_POINTS:
            self.problem(where, f"has {len(value):,} points; at most {MAX_POLYGON_POINTS:,}")
            return None
        points = [self.point(p, f"{where}[{i}]") for i, p in enumerate(value)]
        if any(p is None for p in points):
            return None
        poly = Polygon(points)
        if not poly.is_valid:
            self.problem(where, f"invalid polygon ({explain_validity(poly)})")
            return None
        if poly.area <= 0:
            self.problem(where, "polygon has zero area")
            return None
        return poly

    def ident(self, obj: dict, where: str, seen: set) -> str | None:
        value = obj.get("id")
        if not isinstance(value, str) or not value:
            self.problem(f"{where}.id", "must be a non-empty string")
            return None
        if value in seen:
            self.problem(f"{where}.id", f"duplicate id {value!r}")
        seen.add(value)
        return value

    def items(self, key: str, required: bool) -> list:
        value = self.raw.get(key)
        if value is None:
            if required:
                self.problem(key, "missing")
            return []
        if not isinstance(value, list):
            self.problem(key, "must be a list")
            return []
        if len(value) > MAX_ITEMS[key]:
            self.problem(
                key, f"has {len(value):,} entries; a site is read up to {MAX_ITEMS[key]:,}"
            )
            return value[: MAX_ITEMS[key]]  # the rest is still checked, in bounded time
        return value

    # -- sections ----------------------------------------------------------------------

    def parse(self) -> Site | None:
        raw = self.raw
        if raw.get("schema") != SCHEMA:
            self.problem("schema", f"must be {SCHEMA!r}, got {raw.get('schema')!r}")
        version = raw.get("schema_version")
        if version not in READABLE_VERSIONS:
            self.problem(
                "schema_version",
                f"unsupported version {version!r} (this SweepLoc reads "
                f"{' and '.join(map(str, READABLE_VERSIONS))})",
            )
        geography = self.geography(version)
        ceiling = self.number(raw, "ceiling_height_m", "$", positive=True, default=4.0)
        boundary = self.polygon(raw.get("boundary"), "boundary")
        obstacles = self.obstacles(boundary)
        camera = self.camera()
        accessible_override = self.accessible_override()
        zones = self.magnetic_zones()
        site = None
        if boundary is not None and ceiling is not None and camera is not None:
            site = Site(
                name=str(raw.get("name") or self.folder.name),
                folder=self.folder,
                ceiling_height_m=ceiling,
                boundary=boundary,
                obstacles=obstacles,
                landmarks=[],
                camera=camera,
                magnetic_zones=zones,
                accessible_override=accessible_override,
                description=str(raw.get("description", "")),
                geography=geography,
            )
            if site.accessible_area.is_empty or site.accessible_area.area < 1e-6:
                self.problem("accessible_area", "the accessible area is empty")
        site_landmarks = self.landmarks(site, ceiling)
        if site is not None:
            site.landmarks = site_landmarks
        return site

    def geography(self, version) -> Geography | None:
        raw = self.raw.get("geography")
        if raw is None:
            return None
        if version == 1:
            self.problem("geography", "needs schema_version 2")
            return None
        if not isinstance(raw, dict):
            self.problem("geography", "must be an object")
            return None
        lat = self.number(raw, "latitude", "geography")
        lon = self.number(raw, "longitude", "geography")
        at = self.point(raw.get("at_xy_m", [0.0, 0.0]), "geography.at_xy_m")
        rotation = self.number(raw, "map_rotation_deg", "geography", default=0.0)
        declination = self.number(raw, "declination_deg", "geography", default=0.0)
        if lat is not None and abs(lat) > 90:
            self.problem("geography.latitude", f"must be within +-90, got {lat:g}")
        if lon is not None and abs(lon) > 180:
            self.problem("geography.longitude", f"must be within +-180, got {lon:g}")
        if declination is not None and abs(declination) > 180:
            self.problem("geography.declination_deg", f"must be within +-180, got {declination:g}")
        if None in (lat, lon, at, rotation, declination):
            return None
        assert lat is not None and lon is not None and at is not None
        source = str(raw.get("declination_source", ""))
        return Geography(lat, lon, at, rotation % 360.0, declination, source)

    def obstacles(self, boundary: Polygon | None) -> list[Obstacle]:
        result, seen = [], set()
        for i, raw in enumerate(self.items("obstacles", required=False)):
            where = f"obstacles[{i}]"
            if not isinstance(raw, dict):
                self.problem(where, "must be an object")
                continue
            oid = self.ident(raw, where, seen)
            kind = raw.get("kind", "other")
            if kind not in OBSTACLE_KINDS:
                self.problem(f"{where}.kind", f"unknown kind {kind!r} (one of {OBSTACLE_KINDS})")
            poly = self.polygon(raw.get("polygon"), f"{where}.polygon")
            if poly is not None and boundary is not None and not boundary.buffer(1e-6).covers(poly):
                self.problem(f"{where}.polygon", "lies (partly) outside the boundary")
            if oid is not None and poly is not None:
                result.append(Obstacle(oid, kind, poly))
        return result

    def camera(self) -> Camera | None:
        raw = self.raw.get("camera", {"size_px": [800, 600], "hfov_deg": 60.0})
        if not isinstance(raw, dict):
            self.problem("camera", "must be an object")
            return None
        size = raw.get("size_px")
        if not (
            isinstance(size, list)
            and len(size) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size)
        ):
            self.problem(
                "camera.size_px", f"must be [width, height] positive integers, got {size!r}"
            )
            return None
        hfov = self.number(raw, "hfov_deg", "camera", positive=True)
        if hfov is not None and not 10 <= hfov <= 170:
            self.problem("camera.hfov_deg", f"must be between 10 and 170 degrees, got {hfov}")
            return None
        return None if hfov is None else Camera(size[0], size[1], hfov)

    def accessible_override(self):
        value = self.raw.get("accessible_area")
        if value is None:
            return None
        if not isinstance(value, list) or not value:
            self.problem("accessible_area", "must be null or a non-empty list of polygons")
            return None
        if len(value) > MAX_ITEMS["accessible_area"]:
            self.problem("accessible_area", f"has {len(value):,} polygons; at most 1,000")
            return None
        polys = [self.polygon(ring, f"accessible_area[{i}]") for i, ring in enumerate(value)]
        polys = [p for p in polys if p is not None]
        return shapely.union_all(polys) if polys else None

    def magnetic_zones(self) -> list[MagneticZone]:
        result, seen = [], set()
        for i, raw in enumerate(self.items("magnetic_zones", required=False)):
            where = f"magnetic_zones[{i}]"
            if not isinstance(raw, dict):
                self.problem(where, "must be an object")
                continue
            zid = self.ident(raw, where, seen)
            poly = self.polygon(raw.get("polygon"), f"{where}.polygon")
            deflection = self.number(raw, "max_deflection_deg", where)
            reach = self.number(raw, "range_m", where, default=5.0)
            if deflection is not None and not 0 <= deflection <= 180:
                self.problem(f"{where}.max_deflection_deg", "must be within 0..180")
            if reach is not None and reach < 0:
                self.problem(f"{where}.range_m", "must not be negative")
            if None not in (zid, poly, deflection, reach):
                result.append(
                    MagneticZone(zid, str(raw.get("kind", "other")), poly, deflection, reach)
                )
        return result

    def landmarks(self, site: Site | None, ceiling: float | None) -> list[Landmark]:
        raws = self.items("landmarks", required=True)
        if not raws and "landmarks" in self.raw:
            self.problem("landmarks", "a site needs at least one landmark")
        edges = _edge_lines(site) if site is not None else None
        result, seen = [], set()
        for i, raw in enumerate(raws):
            where = f"landmarks[{i}]"
            if not isinstance(raw, dict):
                self.problem(where, "must be an object")
                continue
            lid = self.ident(raw, where, seen)
            name = raw.get("name", lid)
            xy = self.point(raw.get("xy_m"), f"{where}.xy_m")
            facing = self.number(raw, "facing_deg", where)
            width = self.number(raw, "width_m", where, positive=True)
            height = self.number(raw, "height_m", where, positive=True)
            elevation = self.number(raw, "elevation_m", where, positive=True)
            if None not in (elevation, height, ceiling) and elevation + height / 2 > ceiling:
                self.problem(f"{where}.elevation_m", "the board reaches above the ceiling")
            logo = self.logo(raw["logo"], f"{where}.logo") if raw.get("logo") is not None else None
            if raw.get("logo") is not None and logo is None:
                continue
            defaults = self.defaults(raw.get("defaults", []), f"{where}.defaults")
            if None in (lid, xy, facing, width, height, elevation):
                continue
            landmark = Landmark(
                lid, str(name), xy, facing % 360.0, width, height, elevation, logo, defaults
            )
            if site is not None:
                self.check_placement(landmark, site, edges, where)
            result.append(landmark)
        return result

    def check_placement(self, lm: Landmark, site: Site, edges, where: str) -> None:
        point = Point(lm.xy_m)
        distance = float(edges.distance(point))
        if distance > MAX_LANDMARK_WALL_DISTANCE_M:
            self.problem(
                f"{where}.xy_m",
                f"{distance:.2f} m from the nearest wall or obstacle edge (a board must be "
                f"within {MAX_LANDMARK_WALL_DISTANCE_M} m of one)",
            )
            return
        ahead = Point(np.asarray(lm.xy_m) + FRONT_CLEARANCE_M * lm.facing_vector)
        if not site.accessible_area.covers(ahead):
            self.problem(
                f"{where}.facing_deg",
                f"the board faces into a wall or obstacle (the point {FRONT_CLEARANCE_M} m in "
                f"front of it at {lm.facing_deg:.0f} deg is not accessible)",
            )

    def defaults(self, raw, where: str) -> tuple[str, ...]:
        if not isinstance(raw, list) or not all(k in GUESSABLE for k in raw):
            self.problem(where, f"must list some of {', '.join(GUESSABLE)}, got {raw!r}")
            return ()
        return tuple(raw)

    def logo(self, raw, where: str) -> Logo | None:
        if not isinstance(raw, dict):
            self.problem(where, "must be an object with a 'source'")
            return None
        source = raw.get("source")
        color = raw.get("color")
        if color is not None and (not isinstance(color, str) or not _COLOR.match(color)):
            self.problem(f"{where}.color", f"must be '#RRGGBB', got {color!r}")
            color = None
        if source == "simple-icons":
            from sweeploc_cli.models.logos import brand_icon

            slug = raw.get("slug")
            icon = brand_icon(slug) if isinstance(slug, str) else None
            if icon is None:
                self.problem(f"{where}.slug", f"unknown simple-icons slug {slug!r}")
                return None
            return Logo("simple-icons", slug=slug, color=color or f"#{icon.hex}")
        if source == "image":
            rel = raw.get("path")
            if not isinstance(rel, str):
                self.problem(f"{where}.path", "must be a path relative to the site folder")
                return None
            bad_name = file_name_problem(rel)
            if bad_name:
                self.problem(f"{where}.path", f"{rel[:60]!r} {bad_name}")
                return None
            if Path(rel).is_absolute() or not inside(self.folder, self.folder / rel):
                # a site pack reads only its own files (issue 12, finding 12)
                self.problem(f"{where}.path", f"{rel!r} is outside the site folder")
                return None
            path = (self.folder / rel).resolve()
            from sweeploc_cli.models.logos import MAX_IMAGE_PIXELS, image_readable, too_many_pixels

            too_big = too_many_pixels(path) if path.is_file() else None
            if too_big:
                self.problem(f"{where}.path", f"{rel!r}: more than {MAX_IMAGE_PIXELS:,} pixels")
                return None
            if not image_readable(path):
                self.problem(f"{where}.path", f"cannot read image {rel!r}")
                return None
            return Logo("image", path=path, color=color)
        self.problem(f"{where}.source", f"must be 'simple-icons' or 'image', got {source!r}")
        return None


def things_to_check(site: Site) -> list[str]:
    """What a person should still check or supply before trusting the site (validate-site
    lists them; they are not problems): values an import guessed, and boards without a logo
    when the site has no survey photos of its own (the rendered survey then shows their
    names only, which real signs rarely match)."""
    notes = []
    has_survey = (site.folder / "survey" / "annotations.json").is_file()
    for i, lm in enumerate(site.landmarks):
        where = f"landmarks[{i}] {lm.name!r}"
        if lm.defaults:
            notes.append(f"{where}: {', '.join(lm.defaults)} guessed at import; measure them")
        if lm.logo is None and not has_survey:
            notes.append(f"{where}: no logo; supply a logo image or survey photos (SITE/survey/)")
    return notes


def _edge_lines(site: Site) -> shapely.Geometry:
    """All wall and obstacle outlines, where a signboard may hang."""
    rings = [site.boundary.exterior, *site.boundary.interiors]
    rings += [o.polygon.exterior for o in site.obstacles]
    return shapely.union_all(rings)
