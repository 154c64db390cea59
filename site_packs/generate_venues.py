#!/usr/bin/env python
"""Generate SweepLoc's venues as site packs (format: docs/site-pack.md).

    python site_packs/generate_venues.py [--out-dir DIR]

writes DIR/food_plaza/site.json and the mall (the paper's two test sites; the mall has two
levels: DIR/mall/site.json lists DIR/mall/levels/1 and DIR/mall/levels/2), and
DIR/terminal/site.json and DIR/airport/site.json (the scale issue's venues), DIR defaulting to
this folder.
Everything is deterministic: the only randomness (stall/shop widths, board sizes, brand
order) comes from fixed seeds, so re-running rewrites identical files. Each venue is checked
against the paper's test-site statistics and the script fails if a target is missed.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import simple_icons_pack as sip
from shapely.geometry import LineString, Point, Polygon, box
from shapely.geometry.polygon import orient
from shapely.ops import unary_union

# Brands per venue (simple-icons slugs). Disjoint sets; food/drink/grocery for the plaza,
# fashion/electronics/retail/telecom for the mall. Order is shuffled with a fixed seed.
FOOD_BRANDS = [
    "mcdonalds",
    "burgerking",
    "kfc",
    "starbucks",
    "tacobell",
    "cocacola",
    "redbull",
    "monster",
    "jameson",
    "carlsberggroup",
    "chupachups",
    "amul",
    "ubereats",
    "deliveroo",
    "doordash",
    "justeat",
    "foodpanda",
    "zomato",
    "swiggy",
    "ifood",
    "glovo",
    "postmates",
    "instacart",
    "meituan",
    "dunzo",
    "hellofresh",
    "yelp",
    "tabelog",
    "happycow",
    "untappd",
    "vivino",
    "dazhongdianping",
    "tablecheck",
    "chemex",
    "delonghi",
    "buymeacoffee",
    "kofi",
    "lidl",
    "aldisud",
    "tesco",
    "carrefour",
    "albertheijn",
    "picardsurgeles",
    "grandfrais",
    "edeka",
    "rewe",
    "kaufland",
    "coop",
    "iceland",
    "morrisons",
    "zabka",
    "picnic",
    "bigbasket",
    "monoprix",
    "franprix",
]
MALL_BRANDS = [
    "adidas",
    "nike",
    "puma",
    "reebok",
    "newbalance",
    "fila",
    "anta",
    "lining",
    "hellyhansen",
    "handm",
    "uniqlo",
    "bata",
    "apple",
    "samsung",
    "lg",
    "xiaomi",
    "huawei",
    "lenovo",
    "acer",
    "dell",
    "hp",
    "jbl",
    "beats",
    "nikon",
    "fujifilm",
    "leica",
    "razer",
    "playstation",
    "oneplus",
    "oppo",
    "motorola",
    "nokia",
    "fitbit",
    "panasonic",
    "ikea",
    "mediamarkt",
    "fnac",
    "boulanger",
    "cultura",
    "argos",
    "fairphone",
    "rossmann",
    "dm",
    "muller",
    "leroymerlin",
    "petsathome",
    "macys",
    "vodafone",
    "o2",
    "orange",
    "deutschetelekom",
]
CAMERA = {"size_px": [800, 600], "hfov_deg": 60.0}


def airport_brands(count: int, seed: int = 5000, exclude: tuple = ()) -> list[str]:
    """`count` simple-icons brands for an airport, none of the paper venues' (nor those of
    `exclude`) and no two with one title, drawn with a fixed seed from the whole pack
    (airlines, shops, services: an airport's signs are everyone's)."""
    taken = set(FOOD_BRANDS) | set(MALL_BRANDS) | set(exclude)
    titles = {sip.get_icon(slug).title for slug in taken}
    slugs = []
    for name in sorted(n for n in dir(sip) if n.startswith("SI_")):
        icon = getattr(sip, name)
        if icon.slug not in taken and icon.title not in titles:
            titles.add(icon.title)
            slugs.append(icon.slug)
    return random.Random(seed).sample(slugs, count)


@dataclass
class Target:
    landmarks: int
    floor_m2: float
    floor_tol: float  # relative
    nn_m: float
    nn_tol: float  # absolute, metres


@dataclass
class Venue:
    name: str
    description: str
    ceiling_m: float
    boundary: Polygon
    obstacles: list = field(default_factory=list)  # (id, kind, Polygon)
    boards: list = field(default_factory=list)  # (xy, facing_deg)
    zones: list = field(default_factory=list)  # (id, kind, Polygon, max_deflection, range)

    def add(self, kind: str, poly: Polygon) -> None:
        """Add an obstacle with id KIND-N, N counting per kind."""
        n = sum(k == kind for _, k, _ in self.obstacles) + 1
        self.obstacles.append((f"{kind}-{n}", kind, poly))


# ---------------------------------------------------------------- geometry helpers


def heading(vec) -> float:
    """Compass heading (clockwise from north, +y north) of a 2-D direction."""
    return math.degrees(math.atan2(vec[0], vec[1])) % 360.0


def unit_row(a, b, depth: float, n: int, rng: random.Random, jitter: float):
    """Split the front line a->b into n units of jittered width, each a block `depth` deep.

    The accessible side is on the LEFT of a->b (fronts are walked anticlockwise around the
    hall), so blocks extend to the right. Cut positions are rounded to 1 cm so that board
    centres (unit midpoints) are exact at the 3-decimal precision of the file.
    Returns [(Polygon, front_midpoint, facing_deg)].
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    t = (b - a) / length
    left = np.array([-t[1], t[0]])
    widths = np.array([1.0 + rng.uniform(-jitter, jitter) for _ in range(n)])
    cuts = np.round(np.concatenate([[0.0], np.cumsum(widths) / widths.sum() * length]), 2)
    units = []
    for s0, s1 in zip(cuts[:-1], cuts[1:], strict=True):
        p0, p1 = a + t * s0, a + t * s1
        poly = Polygon([p0, p1, p1 - left * depth, p0 - left * depth])
        units.append((poly, tuple((p0 + p1) / 2), heading(left)))
    return units


def add_row(venue: Venue, kind: str, a, b, depth, n, rng, jitter) -> None:
    """Add a row of units as obstacles with one signboard centred on each unit's front."""
    for poly, mid, facing in unit_row(a, b, depth, n, rng, jitter):
        venue.add(kind, poly)
        venue.boards.append((mid, facing))


def square(cx: float, cy: float, side: float) -> Polygon:
    return box(cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2)


# ---------------------------------------------------------------- venues


def build_food_plaza() -> Venue:
    """70 x 50 m hall: stall rows on all four walls (4 m deep) broken by four entrances,
    chamfered corner stalls, a pillar grid, planter/screen seating islands and a central
    island of back-to-back kiosks."""
    rng = random.Random(55)
    W, H, D = 70.0, 50.0, 4.0
    v = Venue(
        "food_plaza",
        "Food court hall (70 x 50 m): food stalls along all four walls with "
        "an entrance in the middle of each side, chamfered corner stalls, a 4 x 2 pillar "
        "grid, planter/screen seating islands and a central island of eight kiosks.",
        4.5,
        box(0, 0, W, H),
    )
    # Corner stalls with a 45-degree front: a square corner would put the first boards of two
    # rows ~2.5 m apart (and leave a dead corner); the chamfer carries its own board instead.
    for corner, u, w in [
        ((0, 0), (1, 0), (0, 1)),
        ((W, 0), (0, 1), (-1, 0)),
        ((W, H), (-1, 0), (0, -1)),
        ((0, H), (0, -1), (1, 0)),
    ]:
        c, u, w = np.array(corner, float), np.array(u, float), np.array(w, float)
        v.add("stall", Polygon([c, c + 7 * u, c + 7 * u + D * w, c + D * u + 7 * w, c + 7 * w]))
        v.boards.append((tuple(c + 5.5 * (u + w)), heading(u + w)))
    # Stall fronts walked anticlockwise (hall on the left); gaps between them are entrances:
    # south 8 m (main), north 6 m, east/west 5 m.
    fronts = [
        ((7, 4), (31, 4), 6),
        ((39, 4), (63, 4), 7),
        ((66, 7), (66, 22.5), 4),
        ((66, 27.5), (66, 43), 4),
        ((63, 46), (38, 46), 7),
        ((32, 46), (7, 46), 7),
        ((4, 43), (4, 27.5), 4),
        ((4, 22.5), (4, 7), 4),
    ]
    for a, b, n in fronts:
        add_row(v, "stall", a, b, D, n, rng, jitter=0.06)
    # Central island: two rows of 3 m deep kiosks back to back, facing north and south.
    add_row(v, "kiosk", (27, 28), (43, 28), 3.0, 4, rng, jitter=0.0)
    add_row(v, "kiosk", (43, 22), (27, 22), 3.0, 4, rng, jitter=0.0)
    # Pillars on a regular structural grid, clear of the island and the seating.
    for x in (16.4, 28.8, 41.2, 53.6):
        for y in (18.0, 32.0):
            v.add("pillar", square(x, y, 0.8))
    # Seating islands: long planters in each quadrant and screens beside the kiosk island;
    # they occlude like everything else (partial views of the stall fronts are the point).
    for poly in [
        box(19.6, 10.4, 25.6, 11.6),
        box(44.4, 10.4, 50.4, 11.6),
        box(19.6, 38.4, 25.6, 39.6),
        box(44.4, 38.4, 50.4, 39.6),
        box(21.6, 22.5, 22.6, 27.5),
        box(47.4, 22.5, 48.4, 27.5),
    ]:
        v.add("seating", poly)
    return v


def build_mall(level: int = 1) -> Venue:
    """200 x 80 m mall floor, symmetric about x = 100 and y = 40: a 12 m east-west corridor
    lined with 34 m deep shops, a 32 x 40 m atrium in the middle with escalators and lifts,
    and 10 m side corridors from the atrium to the north and south entrances.

    Level 2 is built by the same rules with other shop widths (another seed); its escalators
    and lifts stand where level 1's do, as they must to join the floors."""
    rng = random.Random(51 if level == 1 else 50 + level * 1000)
    W, H = 200.0, 80.0
    ax0, ax1, ay0, ay1 = 84.0, 116.0, 20.0, 60.0  # atrium
    cy0, cy1 = 34.0, 46.0  # main corridor
    sx0, sx1 = 95.0, 105.0  # side corridors
    v = Venue(
        "mall" if level == 1 else f"mall-level-{level}",
        ("" if level == 1 else f"Level {level} of the mall. ")
        + "Shopping mall floor (200 x 80 m): 12 m main corridor with shops on both "
        "sides and entrances at both ends, central 32 x 40 m atrium with four escalators "
        "and two lifts, 10 m side corridors to the north and south entrances.",
        6.0,
        box(0, 0, W, H),
    )
    # Main corridor shops, fronts walked anticlockwise around the accessible space.
    rows = [
        ((0, cy0), (ax0, cy0), 10),
        ((ax1, cy0), (W, cy0), 10),
        ((W, cy1), (ax1, cy1), 10),
        ((ax0, cy1), (0, cy1), 9),
    ]
    for a, b, n in rows:  # shops run back to the outer wall (34 m deep either side)
        add_row(v, "shop", a, b, cy0, n, rng, jitter=0.35)
    # The corner shops of those rows also sign their face onto the atrium.
    for y in ((ay0 + cy0) / 2, (cy1 + ay1) / 2):
        v.boards += [((ax0, y), 90.0), ((ax1, y), 270.0)]
    # Atrium quadrants (between atrium wall and side corridor), two 10 m deep shops each:
    # the inner one signs the atrium, the outer one the side corridor.
    for (x0, x1), side_x, side_f in (((ax0, sx0), sx0, 90.0), ((sx1, ax1), sx1, 270.0)):
        for inner, outer, atrium_y, atrium_f in (
            ((ay1, ay1 + 10), (ay1 + 10, H), ay1, 180.0),
            ((ay0 - 10, ay0), (0, ay0 - 10), ay0, 0.0),
        ):
            v.add("shop", box(x0, inner[0], x1, inner[1]))
            v.add("shop", box(x0, outer[0], x1, outer[1]))
            v.boards += [(((x0 + x1) / 2, atrium_y), atrium_f), ((side_x, sum(outer) / 2), side_f)]
    # Escalators (1.6 x 10 m) flank the atrium's north and south halves and the lifts sit on
    # the north-south axis; all are steel masses that push the compass off.
    escalators = [
        box(88.0, 48.5, 89.6, 58.5),
        box(110.4, 48.5, 112.0, 58.5),
        box(88.0, 21.5, 89.6, 31.5),
        box(110.4, 21.5, 112.0, 31.5),
    ]
    for i, poly in enumerate(escalators, start=1):
        v.add("escalator", poly)
        v.zones.append((f"escalator-{i}", "escalator", poly, 20.0, 5.0))
    for i, poly in enumerate([square(100.0, 54.0, 3.0), square(100.0, 26.0, 3.0)], start=1):
        v.add("lift", poly)
        v.zones.append((f"lift-{i}", "lift", poly, 28.0, 6.0))
    return v


def build_airport() -> Venue:
    """An airport terminal of about 100,000 m2: a 400 x 100 m hall with check-in and shops
    along its walls, entrances in the south wall and a food court of back-to-back kiosks in
    the middle, and two 40 x 750 m piers (concourses) to the north, each a 20 m walkway lined
    with gate lounges and shops and a line of moving walkways down its middle."""
    rng = random.Random(500)
    W, H, D = 400.0, 100.0, 10.0  # the hall; shops 10 m deep
    piers = [(60.0, 100.0), (300.0, 340.0)]  # x ranges; each runs y = H .. H + L
    L = 750.0
    boundary = unary_union([box(0, 0, W, H)] + [box(x0, H - 1, x1, H + L) for x0, x1 in piers])
    v = Venue(
        "airport",
        "Airport terminal (about 100,000 m2): a 400 x 100 m hall with check-in and shops "
        "along its walls, three entrances in the south wall and a food court of kiosks in "
        "the middle; two 40 x 750 m piers to the north, each a 20 m walkway between gate "
        "lounges and shops, with moving walkways down the middle.",
        8.0,
        orient(boundary.simplify(0.0)),
    )
    # Hall, fronts walked anticlockwise around the open floor (floor on the left). South wall:
    # check-in and shops, broken by three 12 m entrances.
    for a, b, n in [((10, D), (94, D), 10), ((106, D), (194, D), 10),
                    ((206, D), (294, D), 10), ((306, D), (390, D), 10)]:  # fmt: skip
        add_row(v, "shop", a, b, D, n, rng, jitter=0.15)
    # Corner blocks close the hall's four corners (no boards: service rooms).
    for x0, y0 in ((0, 0), (W - 10, 0), (0, H - 10), (W - 10, H - 10)):
        v.add("wall", box(x0, y0, x0 + 10, y0 + 10))
    add_row(v, "shop", (W - D, 10), (W - D, 90), D, 8, rng, jitter=0.15)  # east wall
    add_row(v, "shop", (D, 90), (D, 10), D, 8, rng, jitter=0.15)  # west wall
    # North wall, between and beside the piers' mouths.
    for a, b, n in [((390, H - D), (340, H - D), 5), ((300, H - D), (100, H - D), 20),
                    ((60, H - D), (10, H - D), 5)]:  # fmt: skip
        add_row(v, "shop", a, b, D, n, rng, jitter=0.15)
    # Food court: two rows of 3 m deep kiosks back to back, facing north and south.
    add_row(v, "kiosk", (152, 53), (248, 53), 3.0, 12, rng, jitter=0.0)
    add_row(v, "kiosk", (248, 47), (152, 47), 3.0, 12, rng, jitter=0.0)
    for x in (60.0, 120.0, 280.0, 340.0):  # the hall's columns
        for y in (35.0, 65.0):
            v.add("pillar", square(x, y, 1.2))
    # Piers: gate lounges and shops 10 m deep on both sides of a 20 m walkway, from 10 m into
    # the pier to a row of three at its far end.
    walk_len = 60.0
    for p, (x0, x1) in enumerate(piers, start=1):
        y0, y1, end = H + D, H + L, 6.0
        add_row(v, "shop", (x0 + D, y1 - end), (x0 + D, y0), D, 95, rng, jitter=0.2)  # west
        add_row(v, "shop", (x1 - D, y0), (x1 - D, y1 - end), D, 95, rng, jitter=0.2)  # east
        add_row(v, "shop", (x1 - D, y1 - end), (x0 + D, y1 - end), end, 3, rng, jitter=0.0)
        # Moving walkways (1.4 m wide) down the middle, 60 m long with 40 m gaps: steel
        # trusses and motors that push the compass off like the mall's escalators. Only
        # zones: they are about a metre high, so they hide no sign, and people stand on them.
        cx = (x0 + x1) / 2
        for k, y in enumerate(np.arange(y0 + 40, y1 - walk_len, walk_len + 40), start=1):
            poly = box(cx - 0.7, y, cx + 0.7, y + walk_len)
            v.zones.append((f"walkway-{p}-{k}", "moving_walkway", poly, 15.0, 4.0))
    return v


def build_terminal() -> Venue:
    """A regional airport terminal of about 30,000 m2, the airport's rules at a third of its
    size: a 200 x 80 m hall with shops along its walls, two entrances in the south wall and
    a food court of kiosks in the middle, and one 40 x 350 m pier to the north, a 20 m
    walkway between gate lounges and shops with moving walkways down its middle."""
    rng = random.Random(150)
    W, H, D = 200.0, 80.0, 10.0
    x0, x1, L = 80.0, 120.0, 350.0  # the pier, y = H .. H + L
    boundary = unary_union([box(0, 0, W, H), box(x0, H - 1, x1, H + L)])
    v = Venue(
        "terminal",
        "Regional airport terminal (about 30,000 m2): a 200 x 80 m hall with shops along "
        "its walls, two entrances in the south wall and a food court of kiosks in the "
        "middle; one 40 x 350 m pier to the north, a 20 m walkway between gate lounges and "
        "shops, with moving walkways down the middle.",
        8.0,
        orient(boundary.simplify(0.0)),
    )
    for a, b, n in [((10, D), (94, D), 10), ((106, D), (190, D), 10)]:  # south, one entrance
        add_row(v, "shop", a, b, D, n, rng, jitter=0.15)
    for cx, cy in ((0, 0), (W - 10, 0), (0, H - 10), (W - 10, H - 10)):
        v.add("wall", box(cx, cy, cx + 10, cy + 10))
    add_row(v, "shop", (W - D, 10), (W - D, 70), D, 6, rng, jitter=0.15)  # east wall
    add_row(v, "shop", (D, 70), (D, 10), D, 6, rng, jitter=0.15)  # west wall
    for a, b, n in [((190, H - D), (x1, H - D), 8), ((x0, H - D), (10, H - D), 8)]:  # north
        add_row(v, "shop", a, b, D, n, rng, jitter=0.15)
    add_row(v, "kiosk", (64, 43), (136, 43), 3.0, 8, rng, jitter=0.0)  # food court
    add_row(v, "kiosk", (136, 37), (64, 37), 3.0, 8, rng, jitter=0.0)
    for x in (40.0, 160.0):
        for y in (28.0, 52.0):
            v.add("pillar", square(x, y, 1.2))
    y0, y1, end, walk_len = H + D, H + L, 6.0, 60.0
    add_row(v, "shop", (x0 + D, y1 - end), (x0 + D, y0), D, 40, rng, jitter=0.2)  # west
    add_row(v, "shop", (x1 - D, y0), (x1 - D, y1 - end), D, 40, rng, jitter=0.2)  # east
    add_row(v, "shop", (x1 - D, y1 - end), (x0 + D, y1 - end), end, 3, rng, jitter=0.0)
    cx = (x0 + x1) / 2
    for k, y in enumerate(np.arange(y0 + 40, y1 - walk_len, walk_len + 40), start=1):
        poly = box(cx - 0.7, y, cx + 0.7, y + walk_len)
        v.zones.append((f"walkway-1-{k}", "moving_walkway", poly, 15.0, 4.0))
    return v


# ---------------------------------------------------------------- serialisation


def ring(poly: Polygon) -> list:
    """Anticlockwise exterior ring, closing point dropped, rounded to mm."""
    coords = list(orient(poly).exterior.coords)[:-1]
    return [[round(x, 3), round(y, 3)] for x, y in coords]


def logo_for(slug: str) -> tuple[str, dict]:
    icon = sip.get_icon(slug)
    return icon.title, {"source": "simple-icons", "slug": slug, "color": "#" + icon.hex.upper()}


def to_site(v: Venue, prefix: str, brands: list, seed: int, sizes: dict) -> dict:
    """Assemble the site.json dict; board sizes and brand order are drawn from `seed`."""
    rng = random.Random(seed)
    brands = list(brands)
    rng.shuffle(brands)  # so neighbouring stalls are not all from the same brand family
    if len(brands) != len(v.boards):
        raise ValueError(f"{v.name}: {len(v.boards)} boards but {len(brands)} brands")
    landmarks = []
    digits = max(2, len(str(len(v.boards))))
    for i, ((xy, facing), slug) in enumerate(zip(v.boards, brands, strict=True), start=1):
        name, logo = logo_for(slug)
        landmarks.append(
            {
                "id": f"{prefix}{i:0{digits}d}",
                "name": name,
                "xy_m": [round(xy[0], 3), round(xy[1], 3)],
                "facing_deg": round(facing % 360, 3),
                **{k: round(rng.uniform(*rg), 2) for k, rg in sizes.items()},
                "logo": logo,
            }
        )
    return {
        "schema": "sweeploc.site",
        "schema_version": 1,
        "name": v.name,
        "description": v.description,
        "ceiling_height_m": v.ceiling_m,
        "boundary": ring(v.boundary),
        "obstacles": [{"id": i, "kind": k, "polygon": ring(p)} for i, k, p in v.obstacles],
        "accessible_area": None,
        "landmarks": landmarks,
        "camera": CAMERA,
        "magnetic_zones": [
            {"id": i, "kind": k, "polygon": ring(p), "max_deflection_deg": d, "range_m": r}
            for i, k, p, d, r in v.zones
        ],
    }


def dump(site: dict) -> str:
    """indent=1 JSON, but with each [x, y] pair kept on one line so polygons stay readable."""
    text = json.dumps(site, indent=1, allow_nan=False, ensure_ascii=False)
    return re.sub(r"\[\s*(-?[\d.]+),\s*(-?[\d.]+)\s*\]", r"[\1, \2]", text) + "\n"


# ---------------------------------------------------------------- checks and statistics


def site_stats(site: dict) -> dict:
    """Statistics computed from the serialised site (what the tool will actually read)."""
    boundary = Polygon(site["boundary"])
    solids = unary_union([Polygon(o["polygon"]) for o in site["obstacles"]])
    xy = np.array([lm["xy_m"] for lm in site["landmarks"]])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return {
        "landmarks": len(xy),
        "floor_m2": boundary.area,
        "accessible_m2": boundary.difference(solids).area,
        "mean_nn_m": d.min(axis=1).mean(),
    }


def check_geometry(site: dict) -> list[str]:
    """Every rule of the site format plus the board-placement rules; returns problems."""
    problems = []
    boundary = Polygon(site["boundary"])
    polys = [(o["id"], Polygon(o["polygon"])) for o in site["obstacles"]]
    if not boundary.is_valid:
        problems.append("boundary invalid")
    for oid, p in polys:
        if not p.is_valid or not p.within(boundary):
            problems.append(f"obstacle {oid} invalid or outside the boundary")
    for i, (ida, a) in enumerate(polys):
        for idb, b in polys[i + 1 :]:
            if a.intersection(b).area > 1e-6:
                problems.append(f"obstacles {ida} and {idb} overlap")
    access = boundary.difference(unary_union([p for _, p in polys]))
    parts = sorted(getattr(access, "geoms", [access]), key=lambda g: -g.area)
    if parts[0].area < 0.99 * access.area:
        problems.append(f"accessible area split into {len(parts)} parts")
    edges = [boundary.exterior] + [p.exterior for _, p in polys]
    ids = [o["id"] for o in site["obstacles"]] + [lm["id"] for lm in site["landmarks"]]
    if len(set(ids)) != len(ids):
        problems.append("duplicate ids")
    for lm in site["landmarks"]:
        f = math.radians(lm["facing_deg"])
        normal, tangent = (
            np.array([math.sin(f), math.cos(f)]),
            np.array([math.cos(f), -math.sin(f)]),
        )
        c, half = np.array(lm["xy_m"]), lm["width_m"] / 2
        board = LineString([c - tangent * half, c + tangent * half])
        if not any(e.buffer(1e-3).contains(board) for e in edges):
            problems.append(f"{lm['id']}: board not along a single wall/obstacle edge")
        for s in (-half, 0.0, half):  # both board ends and the centre must face open floor
            if not access.contains(Point(c + tangent * s + normal * 0.5)):
                problems.append(f"{lm['id']}: faces into a solid at offset {s:+.2f} m")
        if sip.get_icon(lm["logo"]["slug"]).title != lm["name"]:
            problems.append(f"{lm['id']}: name does not match its icon")
    return problems


def verify(site: dict, target: Target) -> dict:
    """Raise if the geometry is invalid or a paper target is missed; return the stats."""
    stats = site_stats(site)
    problems = check_geometry(site)
    if stats["landmarks"] != target.landmarks:
        problems.append(f"{stats['landmarks']} landmarks, want {target.landmarks}")
    if abs(stats["floor_m2"] / target.floor_m2 - 1) > target.floor_tol:
        problems.append(f"floor area {stats['floor_m2']:.0f}, want {target.floor_m2:.0f}")
    if abs(stats["mean_nn_m"] - target.nn_m) > target.nn_tol:
        problems.append(f"mean NN {stats['mean_nn_m']:.2f} m, want {target.nn_m} m")
    if problems:
        raise SystemExit(f"{site['name']}: " + "; ".join(problems))
    return stats


# ---------------------------------------------------------------- main

VENUES = [
    # builder, id prefix, brands, seed, board size ranges, paper target
    (
        build_food_plaza,
        "fp",
        FOOD_BRANDS,
        5501,
        {"width_m": (1.2, 2.0), "height_m": (0.5, 0.9), "elevation_m": (2.5, 3.0)},
        Target(55, 3500.0, 0.10, 3.7, 0.4),
    ),
    (
        build_mall,
        "ml",
        MALL_BRANDS,
        5101,
        {"width_m": (2.0, 3.5), "height_m": (0.6, 1.2), "elevation_m": (3.3, 4.2)},
        Target(51, 16000.0, 0.10, 8.4, 0.8),
    ),
    # The mall's second level (the levels issue): the mall's rules, other brands.
    (
        lambda: build_mall(level=2),
        "mb",
        airport_brands(51, seed=5102),
        5102,
        {"width_m": (2.0, 3.5), "height_m": (0.6, 1.2), "elevation_m": (3.3, 4.2)},
        Target(51, 16000.0, 0.10, 8.4, 0.8),
    ),
    # Not paper venues: the scale issue's regional terminal (about 30,000 m2 and 150
    # landmarks) and airport (about 100,000 m2 and 500 landmarks).
    (
        build_terminal,
        "tm",
        airport_brands(147, seed=5001),
        15001,
        {"width_m": (1.8, 3.0), "height_m": (0.6, 1.1), "elevation_m": (3.0, 4.0)},
        Target(147, 30000.0, 0.10, 7.6, 1.5),
    ),
    (
        build_airport,
        "ap",
        airport_brands(496),
        50001,
        {"width_m": (1.8, 3.0), "height_m": (0.6, 1.1), "elevation_m": (3.0, 4.0)},
        Target(496, 100000.0, 0.10, 7.6, 0.8),
    ),
]


# Levels are single-level packs in their venue's folder (docs/site-pack.md, "Several levels").
FOLDERS = {"mall": "mall/levels/1", "mall-level-2": "mall/levels/2"}
MALL_LEVELS = {
    "schema": "sweeploc.site",
    "schema_version": 2,
    "name": "mall",
    "description": "Two-level shopping mall (200 x 80 m a floor); escalators and lifts join "
    "the levels at the same place on both.",
    "levels": [
        {"id": "1", "name": "Ground floor", "ordinal": 0, "path": "levels/1"},
        {"id": "2", "name": "First floor", "ordinal": 1, "path": "levels/2"},
    ],
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    if set(FOOD_BRANDS) & set(MALL_BRANDS) or len(set(FOOD_BRANDS + MALL_BRANDS)) != len(
        FOOD_BRANDS
    ) + len(MALL_BRANDS):
        raise SystemExit("brand lists must be disjoint and free of duplicates")
    for build, prefix, brands, seed, sizes, target in VENUES:
        site = to_site(build(), prefix, brands, seed, sizes)
        stats = verify(site, target)
        out = args.out_dir / FOLDERS.get(site["name"], site["name"]) / "site.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(dump(site), encoding="utf-8")
        print(
            f"{site['name']}: landmarks {stats['landmarks']}, floor area "
            f"{stats['floor_m2']:.1f} m2, accessible area {stats['accessible_m2']:.1f} m2, "
            f"mean nearest-neighbour landmark distance {stats['mean_nn_m']:.2f} m -> {out}"
        )
    out = args.out_dir / "mall" / "site.json"
    out.write_text(dump(MALL_LEVELS), encoding="utf-8")
    print(f"mall: levels {', '.join(lv['id'] for lv in MALL_LEVELS['levels'])} -> {out}")


if __name__ == "__main__":
    main()
