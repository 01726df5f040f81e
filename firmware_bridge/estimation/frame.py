"""The firmware's local frame: its origin from the first fix, and where a scenario's references sit in it.

PX4 does not know where its simulator put the world. EKF2 sets its origin from the first GPS fix that
passes its checks, and simulator_mavlink initialises its ground-truth projection from the first
HIL_STATE_QUATERNION. `LocalFrame` does the same (docs/design.md §5, issue 18):

- **origin**: the first valid HIL_GPS fix (fix_type ≥ 3), or, when no HIL_GPS has come, the first
  HIL_STATE_QUATERNION's position. That is where the vehicle was when the firmware first learnt it.
- **anchor** says where a scenario's references (ENU metres in the scenario's frame) are:
  - ``"home"`` (the default): about the scenario's geodetic home, the point our plant takes as its home
    (``--home``, PX4's Zürich by default). The references stay where the scenario puts them, whatever
    the simulator. The local positions are then taken about that home (``datum`` = home): that is the
    origin's frame moved by the constant `geodetic_to_enu(home, origin)`, and it is the exact identity
    path for our own plant (no reference is converted, no float changes: our flights stay bit for bit
    what they were). A first fix more than ``max_origin_distance_m`` (10 km) from the home stops the
    take-off (``refusal`` names both points): the scenario was not written for that place, and flying
    to its references would be a fly-away.
  - ``"start"``: about the point where the vehicle starts, for a simulator whose home is unknown.
    Local positions are about the origin (``datum`` = origin), and the scenario's initial position
    maps onto the start point: references are moved by ``reference_offset_enu_m`` = −initial
    position (nothing is moved when the initial position is the scenario's origin).

Pure: no clocks, sockets or files; the caller offers the tick's messages in stream order.
"""

from __future__ import annotations

import math

from quav_sitl.contracts.frames import GeoPoint, geodetic_to_enu

Vec3 = tuple[float, float, float]

ANCHORS = ("home", "start")
MAX_ORIGIN_DISTANCE_M = 10_000.0  # a first fix farther than this from the scenario's home is refused
SOURCE_GPS = "HIL_GPS"
SOURCE_STATE = "HIL_STATE_QUATERNION"


def describe(point: GeoPoint) -> str:
    """A geodetic point as a message shows it: ``47.3977420°N 8.5455940°E 488.0 m``."""
    ns = "N" if point.lat_deg >= 0.0 else "S"
    ew = "E" if point.lon_deg >= 0.0 else "W"
    return f"{abs(point.lat_deg):.7f}°{ns} {abs(point.lon_deg):.7f}°{ew} {point.alt_m:.1f} m"


def distance_m(a: GeoPoint, b: GeoPoint) -> float:
    """Great-circle distance (haversine, R = 6,371 km) plus the altitude difference, combined."""
    r = 6_371_000.0
    p1, p2 = math.radians(a.lat_deg), math.radians(b.lat_deg)
    dp, dl = p2 - p1, math.radians(b.lon_deg - a.lon_deg)
    h = math.sin(0.5 * dp) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(0.5 * dl) ** 2
    ground = 2.0 * r * math.asin(min(1.0, math.sqrt(h)))
    return math.hypot(ground, b.alt_m - a.alt_m)


class LocalFrame:
    """One run's frame: origin (first fix or first ground-truth message), datum, reference offset."""

    def __init__(
        self,
        home: GeoPoint,
        *,
        anchor: str = "home",
        initial_enu_m: Vec3 = (0.0, 0.0, 0.0),
        max_origin_distance_m: float = MAX_ORIGIN_DISTANCE_M,
    ) -> None:
        if anchor not in ANCHORS:
            raise ValueError(f"reference anchor must be one of {', '.join(ANCHORS)}, got {anchor!r}")
        self.home = home
        self.anchor = anchor
        self.initial_enu_m = initial_enu_m
        self.max_origin_distance_m = max_origin_distance_m
        self.reset()

    def reset(self) -> None:
        """Forget the origin (a new run, or a new connection: the vehicle may be elsewhere)."""
        self.origin: GeoPoint | None = None
        self.origin_source: str | None = None
        self.seen_gps = False  # any HIL_GPS, valid or not: then the origin waits for a valid fix
        self.refusal: str | None = None

    # ------------------------------------------------------------------ offers, in stream order

    def offer_gps(self, fix_type: int, lat_e7: int, lon_e7: int, alt_mm: int) -> bool:
        """A HIL_GPS; True if it set the origin."""
        self.seen_gps = True
        if self.origin is not None or int(fix_type) < 3:
            return False
        try:
            point = GeoPoint(int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3)
        except (TypeError, ValueError, OverflowError):
            return False
        return self._set(point, SOURCE_GPS)

    def offer_state(self, lat_e7: int, lon_e7: int, alt_mm: int) -> bool:
        """A HIL_STATE_QUATERNION; it sets the origin only while no HIL_GPS has come."""
        if self.origin is not None or self.seen_gps:
            return False
        try:
            point = GeoPoint(int(lat_e7) * 1e-7, int(lon_e7) * 1e-7, int(alt_mm) * 1e-3)
        except (TypeError, ValueError, OverflowError):
            return False
        return self._set(point, SOURCE_STATE)

    def _set(self, point: GeoPoint, source: str) -> bool:
        if not (
            -90.0 <= point.lat_deg <= 90.0 and -180.0 <= point.lon_deg <= 180.0 and abs(point.alt_m) < 1e5
        ):
            return False
        self.origin, self.origin_source = point, source
        if self.anchor == "home":
            d = distance_m(self.home, point)
            if d > self.max_origin_distance_m:
                self.refusal = (
                    f"take-off refused: the first fix ({source}) at {describe(point)} is {d / 1000.0:.1f} km "
                    f"from the scenario's home {describe(self.home)} (more than "
                    f"{self.max_origin_distance_m / 1000.0:.0f} km): the references are anchored at that "
                    f"home; give the simulator's home (--home) or anchor them at the start point "
                    f'(reference.anchor = "start")'
                )
        return True

    # ------------------------------------------------------------------ what it gives

    @property
    def ready(self) -> bool:
        return self.origin is not None

    @property
    def datum(self) -> GeoPoint:
        """The point local ENU positions are taken about (the home, or the origin: see the module)."""
        if self.anchor == "home" and self.refusal is None:
            return self.home
        assert self.origin is not None, "no origin yet"
        return self.origin

    @property
    def reference_offset_enu_m(self) -> Vec3:
        """What is added to a scenario position to put it in the local frame; exactly zero for "home"."""
        if self.anchor == "home":
            return (0.0, 0.0, 0.0)
        x, y, z = self.initial_enu_m
        return (-x, -y, -z)

    def origin_enu_m(self) -> Vec3:
        """The origin in the local frame (zero when the datum is the origin)."""
        assert self.origin is not None, "no origin yet"
        return geodetic_to_enu(self.datum, self.origin)

    def summary(self) -> str:
        """One line for the log: the origin, its source, the anchor and the datum."""
        if self.origin is None:
            return "frame: no origin yet"
        text = f"frame: origin from the first {self.origin_source} at {describe(self.origin)}"
        if self.anchor == "home":
            e, n, _ = geodetic_to_enu(self.home, self.origin)
            text += (
                f", {math.hypot(e, n):.1f} m from the scenario's home {describe(self.home)}; references "
                f"anchored at the home"
            )
        else:
            text += "; references anchored at the start point"
        return text
