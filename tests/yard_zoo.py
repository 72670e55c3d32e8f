"""A zoo of stockyards drawn directly as DSM stacks, for the volume stage (issue #11).

Each seed draws a different yard, independently of the workflow's simulator: a random orientation
(0-180 deg); bays of windrows (ridged, flat-topped or kidney-shaped, angle of repose 30-45 deg, some
merging into each other, some cut by a reclaimer's 60-80 deg face) separated by 10-15 m machine lanes
with a rail and a stacker-reclaimer (body and boom, moving between dates, the boom often over a pile);
a cone field (cones, truncated cones, merging cones); and what is not stock: flat-roofed buildings,
sheds with 35-45 deg roofs, domes, transfer towers, elevated conveyor galleries, ground conveyors and
trucks.  The DSM is the surface seen as a stereo DSM would: heights above the ground compressed by
0-1.5 %, a Gaussian blur of 1.0-2.2 m (the workflow's merged DSMs measure 1.5-1.75 m,
``bench/dsm_blur.py``), noise of 0.1-1 m correlated over 1-5 m, voids (random blobs and occlusions
behind tall walls) and a per-date height offset.

The truth of a date is the volume of its stock above the ground (the union of its piles, averaged on
0.5 m sub-cells), machinery and structures excluded, piles under a boom included.  Only the bench
and the tests read it, to measure.

Seeds 0-99 are for development; seeds 1000 and up are held out: no threshold was set by looking at them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

DEV_SEEDS = tuple(range(0, 100))
HELD_OUT_SEEDS = tuple(range(1000, 1100))
GSD_M = 1.0
SIZE_PX = 600  # the grid is SIZE_PX x SIZE_PX cells of GSD_M
SUB = 2  # sub-cells per cell edge for rendering

HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (u_m, v_m) in the yard frame -> heights


def seeds_of(spec: str, n: int) -> list[int]:
    """Seeds named by ``spec``: ``dev`` or ``heldout`` (the first ``n`` of them), or a list like ``0-9,12``.

    >>> seeds_of("0-2,7", 0), seeds_of("heldout", 2)
    ([0, 1, 2, 7], [1000, 1001])
    """
    if spec in ("dev", "heldout"):
        return list((DEV_SEEDS if spec == "dev" else HELD_OUT_SEEDS)[:n])
    out: list[int] = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out



@dataclass
class Thing:
    """One object of a date: its height field in the yard frame and its bounding box there."""

    kind: str
    fn: HeightFn
    bbox: tuple[float, float, float, float]  # umin, vmin, umax, vmax (yard frame, metres)
    stock: bool


@dataclass
class Yard:
    """A drawn yard: ``dsms`` ``(T, H, W)`` float32 (NaN = void), ``truth_m3`` ``(T,)``, ``aoi`` ``(H, W)``."""

    seed: int
    dates: list[str]
    dsms: np.ndarray
    truth_m3: np.ndarray
    aoi: np.ndarray
    meta: dict[str, float | str] = field(default_factory=dict)
    stock_m: np.ndarray | None = None  # (T, H, W) true stock heights (measurement only)
    kind_m: np.ndarray | None = None  # (T, H, W) int8 index in KINDS of the tallest non-stock object, -1 = none
    ground_m: np.ndarray | None = None  # (T, H, W) true ground heights, the date's offset included (measurement only)
    noise_m: np.ndarray | None = None  # (T, H, W) the correlated height noise drawn into each DSM (measurement only)

    @property
    def compressed_truth_m3(self) -> np.ndarray:
        """``(T,)`` the truth as the drawn stereo compression leaves it (``compress_pct``): what a volume
        stage that knew the ground and every object would read from these DSMs."""
        return self.truth_m3 * (1.0 + float(self.meta.get("compress_pct", 0.0)) / 100.0)

    @property
    def floor_m3(self) -> np.ndarray:
        """``(T,)`` what a volume stage that knew the ground, every object and each pile's footprint would read:
        the compressed truth plus the drawn noise summed over the stock's footprint grown by twice the blur
        (where the blurred stock lies), inside the AOI.  Neither term can be measured from the DSM alone."""
        if self.stock_m is None or self.noise_m is None:
            return self.compressed_truth_m3
        r = int(math.ceil(2.0 * float(self.meta["blur_m"]) / GSD_M))
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        out = []
        for stock, noise in zip(self.stock_m, self.noise_m):
            fp = cv2.dilate((stock > 0).astype(np.uint8), k).astype(bool) & self.aoi
            out.append(float(noise[fp].sum(dtype=np.float64)) * GSD_M**2)
        return self.compressed_truth_m3 + np.array(out)


KINDS = ("building", "shed", "dome", "tower", "gallery", "ground_conveyor", "rail", "machine", "boom", "truck")


# --- shapes (yard frame: u along the bays, v across; metres) -------------------------------------


def windrow(cu: float, cv: float, length: float, height: float, slope: float, top: float, cut: tuple[float, float] | None,
            bend_radius: float | None) -> tuple[HeightFn, tuple[float, float, float, float]]:  # fmt: skip
    """Hipped windrow, ridged (``top`` 0) or flat-topped, optionally bent into a kidney, optionally cut."""
    half_w = height / slope + top / 2

    def fn(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        du, dv = u - cu, v - cv
        if bend_radius is not None:  # polar coordinates about the bend centre: the axis is an arc
            rr = np.hypot(du, dv - bend_radius)
            ang = np.arctan2(du, bend_radius - dv)
            du, dv = ang * bend_radius, bend_radius - rr
        d = np.minimum(length / 2 - np.abs(du), half_w - np.abs(dv))
        h = np.minimum(height, slope * d)
        if cut is not None:  # reclaimer face at the +u end: h <= face_slope * (cut_u - du)
            h = np.minimum(h, cut[1] * (cut[0] - du))
        return np.maximum(h, 0.0)

    r = length / 2 + half_w + (abs(length**2 / (8 * bend_radius)) if bend_radius else 0.0)
    return fn, (cu - r, cv - r, cu + r, cv + r)


def cone(cu: float, cv: float, radius: float, slope: float, top_h: float | None) -> tuple[HeightFn, tuple]:
    cap = slope * radius if top_h is None else min(top_h, slope * radius)

    def fn(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.clip(slope * (radius - np.hypot(u - cu, v - cv)), 0.0, cap)

    return fn, (cu - radius, cv - radius, cu + radius, cv + radius)


def box(cu: float, cv: float, length: float, width: float, height: float, az: float = 0.0,
        roof_slope: float = 0.0) -> tuple[HeightFn, tuple]:  # fmt: skip
    """Rectangular block, long axis at ``az`` rad in the yard frame; ``roof_slope`` > 0 = pitched roof."""
    c, s = math.cos(az), math.sin(az)

    def fn(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        a = (u - cu) * c + (v - cv) * s
        b = -(u - cu) * s + (v - cv) * c
        inside = (np.abs(a) <= length / 2) & (np.abs(b) <= width / 2)
        return np.where(inside, height + roof_slope * (width / 2 - np.abs(b)), 0.0)

    r = math.hypot(length, width) / 2
    return fn, (cu - r, cv - r, cu + r, cv + r)


def dome(cu: float, cv: float, radius: float, height: float) -> tuple[HeightFn, tuple]:
    """Spherical cap of base ``radius`` and ``height`` (<= radius)."""
    rs = (radius**2 + height**2) / (2 * height)

    def fn(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        r2 = (u - cu) ** 2 + (v - cv) ** 2
        return np.where(r2 < radius**2, np.sqrt(np.maximum(rs**2 - r2, 0.0)) - (rs - height), 0.0)

    return fn, (cu - radius, cv - radius, cu + radius, cv + radius)


# --- the yard -------------------------------------------------------------------------------------


def _layout(rng: np.random.Generator, n_dates: int) -> tuple[list[list[Thing]], dict[str, float | str]]:
    """Per-date objects of one yard (yard frame, centred on 0)."""
    yard_u, yard_v = 400.0, 300.0
    u0, v0 = -yard_u / 2, -yard_v / 2
    static: list[Thing] = []
    # service band along v0: buildings, sheds, domes, towers
    u = u0 + 5
    depth = 0.0
    while u < u0 + yard_u - 30:
        kind = rng.choice(["building", "shed", "dome", "tower", "gap"], p=[0.35, 0.25, 0.15, 0.1, 0.15])
        if kind == "building":
            ln, wd = rng.uniform(15, 60), rng.uniform(10, 28)
            fn, bb = box(u + ln / 2, v0 + 4 + wd / 2, ln, wd, rng.uniform(4.0, 20.0))
        elif kind == "shed":
            ln, wd = rng.uniform(30, 90), rng.uniform(18, 34)
            pitch = math.tan(math.radians(rng.uniform(35, 45)))
            fn, bb = box(u + ln / 2, v0 + 4 + wd / 2, ln, wd, rng.uniform(4.0, 9.0), 0.0, pitch)
        elif kind == "dome":
            ln = wd = 2 * rng.uniform(14, 28)
            fn, bb = dome(u + ln / 2, v0 + 4 + wd / 2, ln / 2, ln / 2 * rng.uniform(0.55, 1.0))
        elif kind == "tower":
            ln = wd = rng.uniform(6, 10)
            fn, bb = box(u + ln / 2, v0 + 4 + wd / 2, ln, wd, rng.uniform(15, 28))
        else:
            ln, wd, fn, bb = rng.uniform(10, 30), 0.0, None, None
        if fn is not None:
            static.append(Thing(str(kind), fn, bb, False))
            depth = max(depth, wd)
        u += ln + rng.uniform(6, 15)
    v_service = v0 + 4 + depth + 4
    # an elevated gallery along the service band, a ground conveyor beside it
    gal_h = rng.uniform(6.0, 15.0)
    fn, bb = box(0.0, v_service + 4, yard_u - 20, rng.uniform(3.0, 5.0), gal_h)
    static.append(Thing("gallery", fn, bb, False))
    fn, bb = box(0.0, v_service + 10, yard_u - 20, 2.5, 1.5)
    static.append(Thing("ground_conveyor", fn, bb, False))
    # bays: windrow zone + lane (rail, machine)
    v = v_service + 16
    bays: list[tuple[float, float]] = []  # (zone centre v, zone width)
    lanes: list[float] = []
    cone_field = rng.uniform() < 0.6
    u_start = u0 + (110.0 if cone_field else 5.0)
    while True:
        zone = rng.uniform(30.0, 52.0)
        lane = rng.uniform(10.0, 15.0)
        if v + zone + lane > v0 + yard_v - 5:
            break
        bays.append((v + zone / 2, zone))
        lanes.append(v + zone + lane / 2)
        fn, bb = box(0.0, v + zone + lane / 2, yard_u - 10, 3.0, 0.6)
        static.append(Thing("rail", fn, bb, False))
        v += zone + lane
    # a gallery crossing the bays on some yards
    if rng.uniform() < 0.4 and bays:
        uc = rng.uniform(u_start + 40, u0 + yard_u - 40)
        fn, bb = box(uc, (v_service + v) / 2, 4.0, v - v_service, rng.uniform(8.0, 16.0), math.pi / 2)
        static.append(Thing("gallery", fn, bb, False))
    # pile slots
    slots: list[dict] = []
    for vc, zone in bays:
        u = u_start
        while u < u0 + yard_u - 50:
            length = rng.uniform(50.0, 200.0)
            if u + length > u0 + yard_u - 5:
                length = u0 + yard_u - 5 - u
                if length < 40:
                    break
            slope = math.tan(math.radians(rng.uniform(30.0, 45.0)))
            top = rng.uniform(2.0, 10.0) if rng.uniform() < 0.4 else 0.0
            h_max = min(16.0, (zone - 2 - top) / 2 * slope)
            slots.append(dict(kind="windrow", cu=u + length / 2, cv=vc, length=length, h=rng.uniform(4.0, h_max),
                              slope=slope, top=top, bend=(rng.choice([-1, 1]) * rng.uniform(150, 400)
                                                          if rng.uniform() < 0.15 else None),
                              static=rng.uniform() < 0.25))  # fmt: skip
            gap = rng.uniform(-15.0, 0.0) if rng.uniform() < 0.2 else rng.uniform(8.0, 20.0)  # <0: merging
            u += length + gap
    if cone_field and bays:
        v_lo, v_hi = bays[0][0] - bays[0][1] / 2, bays[-1][0] + bays[-1][1] / 2
        for _ in range(int(rng.integers(2, 7))):
            slope = math.tan(math.radians(rng.uniform(30.0, 45.0)))
            radius = rng.uniform(9.0, 24.0)
            slots.append(dict(kind="cone", cu=rng.uniform(u0 + 10 + radius, u0 + 100 - radius),
                              cv=rng.uniform(v_lo + radius, v_hi - radius), radius=radius, slope=slope,
                              top=(rng.uniform(0.5, 0.9) * slope * radius if rng.uniform() < 0.3 else None),
                              static=rng.uniform() < 0.25))  # fmt: skip
    state = {k: (rng.uniform(0.5, 1.0), rng.uniform(0.75, 1.0)) for k in range(len(slots))}
    dates: list[list[Thing]] = []
    for t in range(n_dates):
        things = list(static)
        for k, s in enumerate(slots):
            frac, hf = state[k]
            if not s["static"]:
                frac = float(np.clip(frac + rng.normal(0, 0.2), 0.3, 1.0))
                hf = float(np.clip(hf + rng.normal(0, 0.1), 0.6, 1.0))
                state[k] = (frac, hf)
                if rng.uniform() < 0.08:
                    continue  # absent on this date
            if s["kind"] == "windrow":
                length = s["length"] * frac
                cu = s["cu"] - s["length"] / 2 + length / 2
                h = max(3.5, s["h"] * hf)
                cut = None
                if not s["static"] and rng.uniform() < 0.3:
                    cut = (length / 2 - rng.uniform(0.1, 0.4) * length + h / 2,
                           math.tan(math.radians(rng.uniform(60.0, 80.0))))
                fn, bb = windrow(cu, s["cv"], length, h, s["slope"], s["top"], cut, s["bend"])
            else:
                fn, bb = cone(s["cu"], s["cv"], s["radius"] * (0.75 + 0.25 * hf), s["slope"], s["top"])
            things.append(Thing(s["kind"], fn, bb, True))
        # a stacker-reclaimer per lane (some lanes idle): body on the rail, boom over the bay beside it
        for lv in lanes:
            if rng.uniform() < 0.3:
                continue
            mu = rng.uniform(u0 + 20, u0 + yard_u - 20)
            fn, bb = box(mu, lv, 9.0, 9.0, rng.uniform(8.0, 14.0))
            things.append(Thing("machine", fn, bb, False))
            ang = rng.uniform(-0.6, 0.6) + (math.pi / 2 if rng.uniform() < 0.5 else -math.pi / 2)
            reach = rng.uniform(30.0, 45.0)
            fn, bb = box(mu + math.cos(ang) * reach / 2, lv + math.sin(ang) * reach / 2, reach,
                         rng.uniform(2.5, 3.5), rng.uniform(12.0, 22.0), ang)  # fmt: skip
            things.append(Thing("boom", fn, bb, False))
        for _ in range(int(rng.integers(0, 6))):  # trucks on the service road
            fn, bb = box(rng.uniform(u0 + 10, u0 + yard_u - 10), v_service - 2 + rng.uniform(-2, 2), 12.0, 3.0, 4.0,
                         rng.uniform(-0.1, 0.1))  # fmt: skip
            things.append(Thing("truck", fn, bb, False))
        dates.append(things)
    return dates, {"n_slots": len(slots), "n_static": float(len(static))}


def _render(things: list[Thing], uu: np.ndarray, vv: np.ndarray, stock: bool | None,
            kind: str | None = None) -> np.ndarray:  # fmt: skip
    """Union (max) of the objects' heights on sub-cell coordinates; ``stock`` selects piles or not."""
    out = np.zeros(uu.shape, np.float64)
    for th in things:
        if (stock is not None and th.stock != stock) or (kind is not None and th.kind != kind):
            continue
        umin, vmin, umax, vmax = th.bbox
        sel = (uu >= umin) & (uu <= umax) & (vv >= vmin) & (vv <= vmax)
        rows, cols = np.nonzero(sel.any(axis=1))[0], np.nonzero(sel.any(axis=0))[0]
        if rows.size == 0:
            continue
        rs, cs = slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)
        out[rs, cs] = np.maximum(out[rs, cs], th.fn(uu[rs, cs], vv[rs, cs]))
    return out


def _block(a: np.ndarray) -> np.ndarray:
    n = a.shape[0] // SUB
    return a.reshape(n, SUB, n, SUB).mean(axis=(1, 3))


def _correlated_noise(rng: np.random.Generator, shape: tuple[int, int], sigma_m: float, length_m: float) -> np.ndarray:
    white = rng.standard_normal(shape).astype(np.float32)
    s = length_m / GSD_M / 2.0
    f = cv2.GaussianBlur(white, (0, 0), s) if s > 0.3 else white
    return (f / max(float(f.std()), 1e-9) * sigma_m).astype(np.float32)


@dataclass(frozen=True)
class TurnedThing:
    """A zoo object as a simulator shape: heights at UTM ``(x, y)`` through the yard's turn about its centre."""

    thing: Thing
    cx: float
    cy: float
    az: float
    material: int

    def _uv(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dx, dy = np.asarray(x_m) - self.cx, np.asarray(y_m) - self.cy
        c, s = math.cos(self.az), math.sin(self.az)
        return dx * c + dy * s, -dx * s + dy * c

    def height(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        return np.asarray(self.thing.fn(*self._uv(x_m, y_m)), dtype=np.float64)

    def bbox(self) -> tuple[float, float, float, float]:
        umin, vmin, umax, vmax = self.thing.bbox
        u, v = np.array([umin, umax, umax, umin]), np.array([vmin, vmin, vmax, vmax])
        c, s = math.cos(self.az), math.sin(self.az)
        x, y = self.cx + u * c - v * s, self.cy + u * s + v * c
        return float(x.min()), float(y.min()), float(x.max()), float(y.max())

    def volume_m3(self, step_m: float = 0.25) -> float:
        """The object's own volume (its height field over its bounding box, ``step_m`` sub-cells)."""
        umin, vmin, umax, vmax = self.thing.bbox
        uu, vv = np.meshgrid(np.arange(umin, umax, step_m) + step_m / 2, np.arange(vmin, vmax, step_m) + step_m / 2)
        return float(np.sum(self.thing.fn(uu, vv)) * step_m**2)



def yard_objects(seed: int, n_dates: int | None = None) -> tuple[np.random.Generator, float, list[list[Thing]], dict]:
    """The objects of yard ``seed`` (yard frame) date by date, and its orientation ``az`` (rad, the yard's ``u``
    axis from east): ``(rng, az, per_date, meta)``, ``rng`` left where :func:`make_yard` goes on drawing."""
    rng = np.random.default_rng(seed)
    n_dates = int(rng.integers(4, 7)) if n_dates is None else n_dates
    az = rng.uniform(0.0, math.pi)
    per_date, meta = _layout(rng, n_dates)
    return rng, az, per_date, meta


def make_yard(seed: int, n_dates: int | None = None) -> Yard:
    """Draw yard ``seed``: 4-6 dates (or ``n_dates``) of DSMs on a 600 x 600 m, 1 m grid, and their truth."""
    rng, az, per_date, meta = yard_objects(seed, n_dates)
    n_dates = len(per_date)
    n = SIZE_PX * SUB
    centers = (np.arange(n) + 0.5) * GSD_M / SUB - SIZE_PX * GSD_M / 2
    x, y = np.meshgrid(centers, -centers)  # east, north about the grid centre
    uu = x * math.cos(az) + y * math.sin(az)
    vv = -x * math.sin(az) + y * math.cos(az)
    tilt = rng.uniform(-0.005, 0.005, 2)
    und_amp, und_len = rng.uniform(0.0, 0.3), rng.uniform(150.0, 400.0)
    ground = 20.0 + tilt[0] * x + tilt[1] * y + und_amp * np.sin(2 * np.pi * x / und_len) * np.cos(2 * np.pi * y / und_len)
    ground_c = _block(ground)
    aoi = _block(((np.abs(uu) <= 200.0) & (np.abs(vv) <= 150.0)).astype(np.float64)) > 0.5
    blur_m = rng.uniform(1.0, 2.2)
    noise_m, corr_m = rng.uniform(0.1, 1.0), rng.uniform(1.0, 5.0)
    compress = rng.uniform(-0.015, 0.0)
    dsms, truth, stocks, kinds, grounds, noises = [], [], [], [], [], []
    for t, things in enumerate(per_date):
        pile_h = _block(_render(things, uu, vv, True))
        other_h = _block(_render(things, uu, vv, False))
        h = np.maximum(pile_h, other_h) * (1.0 + compress)
        z = cv2.GaussianBlur((ground_c + h).astype(np.float32), (0, 0), blur_m / GSD_M)
        noises.append(_correlated_noise(rng, z.shape, noise_m, corr_m))
        z = z + noises[-1]
        offset_m = np.float32(rng.uniform(-0.3, 0.3))
        z = z + offset_m
        grounds.append((ground_c + offset_m).astype(np.float32))
        void = _correlated_noise(rng, z.shape, 1.0, 8.0) > rng.uniform(2.2, 3.2)  # blobs, 0-1.5 %
        walls = other_h > 6.0  # occlusions: a strip on one side of tall structures
        shift = int(rng.integers(2, 5))
        occl = np.roll(walls, shift, axis=1) & ~walls & (rng.uniform() < 0.5)
        z[void | occl] = np.nan
        dsms.append(z.astype(np.float32))
        truth.append(float(pile_h[aoi].sum() * GSD_M**2))
        stocks.append(pile_h.astype(np.float32))
        per_kind = np.stack([_block(_render(things, uu, vv, False, k)) for k in KINDS])
        kinds.append(np.where(per_kind.max(axis=0) > 0.5, np.argmax(per_kind, axis=0), -1).astype(np.int8))
    meta.update({"azimuth_deg": math.degrees(az), "blur_m": blur_m, "noise_m": noise_m, "corr_m": corr_m,
                 "compress_pct": 100 * compress})  # fmt: skip
    dates = [f"2021-{1 + t // 28:02d}-{1 + t % 28:02d}" for t in range(0, 7 * n_dates, 7)][:n_dates]
    return Yard(seed, dates, np.stack(dsms), np.array(truth), aoi, meta, np.stack(stocks), np.stack(kinds),
                np.stack(grounds), np.stack(noises))
