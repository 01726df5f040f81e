"""The Earth's magnetic field at a geodetic point, as PX4 uses it.

PX4 (v1.14, ``src/lib/world_magnetic_model``) does not evaluate a field model on board: it holds
tables of declination, inclination and total strength sampled on a 10° latitude/longitude grid
(−90..90, −180..180) from NOAA's World Magnetic Model, and interpolates them bilinearly between the
four grid corners around the point (latitude clamped to the grid, longitude wrapped into it). EKF2
takes the declination from there for the GPS position and checks the measured field's strength and
inclination against it.

This module does the same thing without PX4's tables: the grid nodes are computed here from the
World Magnetic Model WMM2020 (NOAA NCEI / BGS, epoch 2020.0, valid 2020–2025, US-government work in
the public domain: the main-field and secular-variation Gauss coefficients of ``WMM.COF``, degrees
1–12, in nT and nT/yr, below), evaluated at the surface of the WGS-84 ellipsoid on the date of PX4's
tables (`WMM_DATE_YEAR`), then bilinearly interpolated as PX4 interpolates its tables. Against PX4's
table values the interpolated field agrees to within 0.01° in declination and inclination and
0.1 % in strength (`tests/test_geomag.py`). `wmm_field_ned_nt` is the model itself, without the grid.

Units: angles in radians (declination positive east of true north, inclination positive downward),
strength and components in gauss (1 G = 10⁵ nT = 100 µT). Every function is pure (its only state is a
cache of grid nodes).
"""

from __future__ import annotations

import math
from functools import cache

Vec3 = tuple[float, float, float]

# The decimal year the field is evaluated at: the date of PX4's tables (WMM-2020, 2022.2767).
WMM_DATE_YEAR = 2022.2767
WMM_EPOCH_YEAR = 2020.0
GRID_STEP_DEG = 10.0  # PX4's sampling resolution
NT_PER_GAUSS = 1e5

# WGS-84 ellipsoid and the model's reference radius (km), as the WMM technical report
_WGS84_A_KM = 6378.137
_WGS84_F = 1.0 / 298.257223563
_WGS84_E2 = _WGS84_F * (2.0 - _WGS84_F)
_REF_RADIUS_KM = 6371.2

# WMM2020 (n, m, g, h, ġ, ḣ): nT, nT/yr. Source: NOAA NCEI, WMM2020 coefficient file WMM.COF
# (https://www.ncei.noaa.gov/products/world-magnetic-model), public domain.
_WMM2020: tuple[tuple[int, int, float, float, float, float], ...] = (
    (1, 0, -29404.5, 0.0, 6.7, 0.0),
    (1, 1, -1450.7, 4652.9, 7.7, -25.1),
    (2, 0, -2500.0, 0.0, -11.5, 0.0),
    (2, 1, 2982.0, -2991.6, -7.1, -30.2),
    (2, 2, 1676.8, -734.8, -2.2, -23.9),
    (3, 0, 1363.9, 0.0, 2.8, 0.0),
    (3, 1, -2381.0, -82.2, -6.2, 5.7),
    (3, 2, 1236.2, 241.8, 3.4, -1.0),
    (3, 3, 525.7, -542.9, -12.2, 1.1),
    (4, 0, 903.1, 0.0, -1.1, 0.0),
    (4, 1, 809.4, 282.0, -1.6, 0.2),
    (4, 2, 86.2, -158.4, -6.0, 6.9),
    (4, 3, -309.4, 199.8, 5.4, 3.7),
    (4, 4, 47.9, -350.1, -5.5, -5.6),
    (5, 0, -234.4, 0.0, -0.3, 0.0),
    (5, 1, 363.1, 47.7, 0.6, 0.1),
    (5, 2, 187.8, 208.4, -0.7, 2.5),
    (5, 3, -140.7, -121.3, 0.1, -0.9),
    (5, 4, -151.2, 32.2, 1.2, 3.0),
    (5, 5, 13.7, 99.1, 1.0, 0.5),
    (6, 0, 65.9, 0.0, -0.6, 0.0),
    (6, 1, 65.6, -19.1, -0.4, 0.1),
    (6, 2, 73.0, 25.0, 0.5, -1.8),
    (6, 3, -121.5, 52.7, 1.4, -1.4),
    (6, 4, -36.2, -64.4, -1.4, 0.9),
    (6, 5, 13.5, 9.0, -0.0, 0.1),
    (6, 6, -64.7, 68.1, 0.8, 1.0),
    (7, 0, 80.6, 0.0, -0.1, 0.0),
    (7, 1, -76.8, -51.4, -0.3, 0.5),
    (7, 2, -8.3, -16.8, -0.1, 0.6),
    (7, 3, 56.5, 2.3, 0.7, -0.7),
    (7, 4, 15.8, 23.5, 0.2, -0.2),
    (7, 5, 6.4, -2.2, -0.5, -1.2),
    (7, 6, -7.2, -27.2, -0.8, 0.2),
    (7, 7, 9.8, -1.9, 1.0, 0.3),
    (8, 0, 23.6, 0.0, -0.1, 0.0),
    (8, 1, 9.8, 8.4, 0.1, -0.3),
    (8, 2, -17.5, -15.3, -0.1, 0.7),
    (8, 3, -0.4, 12.8, 0.5, -0.2),
    (8, 4, -21.1, -11.8, -0.1, 0.5),
    (8, 5, 15.3, 14.9, 0.4, -0.3),
    (8, 6, 13.7, 3.6, 0.5, -0.5),
    (8, 7, -16.5, -6.9, 0.0, 0.4),
    (8, 8, -0.3, 2.8, 0.4, 0.1),
    (9, 0, 5.0, 0.0, -0.1, 0.0),
    (9, 1, 8.2, -23.3, -0.2, -0.3),
    (9, 2, 2.9, 11.1, -0.0, 0.2),
    (9, 3, -1.4, 9.8, 0.4, -0.4),
    (9, 4, -1.1, -5.1, -0.3, 0.4),
    (9, 5, -13.3, -6.2, -0.0, 0.1),
    (9, 6, 1.1, 7.8, 0.3, -0.0),
    (9, 7, 8.9, 0.4, -0.0, -0.2),
    (9, 8, -9.3, -1.5, -0.0, 0.5),
    (9, 9, -11.9, 9.7, -0.4, 0.2),
    (10, 0, -1.9, 0.0, 0.0, 0.0),
    (10, 1, -6.2, 3.4, -0.0, -0.0),
    (10, 2, -0.1, -0.2, -0.0, 0.1),
    (10, 3, 1.7, 3.5, 0.2, -0.3),
    (10, 4, -0.9, 4.8, -0.1, 0.1),
    (10, 5, 0.6, -8.6, -0.2, -0.2),
    (10, 6, -0.9, -0.1, -0.0, 0.1),
    (10, 7, 1.9, -4.2, -0.1, -0.0),
    (10, 8, 1.4, -3.4, -0.2, -0.1),
    (10, 9, -2.4, -0.1, -0.1, 0.2),
    (10, 10, -3.9, -8.8, -0.0, -0.0),
    (11, 0, 3.0, 0.0, -0.0, 0.0),
    (11, 1, -1.4, -0.0, -0.1, -0.0),
    (11, 2, -2.5, 2.6, -0.0, 0.1),
    (11, 3, 2.4, -0.5, 0.0, 0.0),
    (11, 4, -0.9, -0.4, -0.0, 0.2),
    (11, 5, 0.3, 0.6, -0.1, -0.0),
    (11, 6, -0.7, -0.2, 0.0, 0.0),
    (11, 7, -0.1, -1.7, -0.0, 0.1),
    (11, 8, 1.4, -1.6, -0.1, -0.0),
    (11, 9, -0.6, -3.0, -0.1, -0.1),
    (11, 10, 0.2, -2.0, -0.1, 0.0),
    (11, 11, 3.1, -2.6, -0.1, -0.0),
    (12, 0, -2.0, 0.0, 0.0, 0.0),
    (12, 1, -0.1, -1.2, -0.0, -0.0),
    (12, 2, 0.5, 0.5, -0.0, 0.0),
    (12, 3, 1.3, 1.3, 0.0, -0.1),
    (12, 4, -1.2, -1.8, -0.0, 0.1),
    (12, 5, 0.7, 0.1, -0.0, -0.0),
    (12, 6, 0.3, 0.7, 0.0, 0.0),
    (12, 7, 0.5, -0.1, -0.0, -0.0),
    (12, 8, -0.2, 0.6, 0.0, 0.1),
    (12, 9, -0.5, 0.2, -0.0, -0.0),
    (12, 10, 0.1, -0.9, -0.0, -0.0),
    (12, 11, -1.1, -0.0, -0.0, 0.0),
    (12, 12, -0.3, 0.5, -0.1, -0.1),
)
_N_MAX = 12


def _legendre(theta: float) -> tuple[list[list[float]], list[list[float]]]:
    """Schmidt semi-normalised P_n^m(cos θ) and dP_n^m/dθ, n ≤ 12 (the standard recursions)."""
    c, s = math.cos(theta), math.sin(theta)
    size = _N_MAX + 1
    p = [[0.0] * size for _ in range(size)]
    dp = [[0.0] * size for _ in range(size)]
    p[0][0] = 1.0
    p[1][1], dp[1][1] = s, c
    for n in range(2, size):  # sectoral terms
        k = math.sqrt((2.0 * n - 1.0) / (2.0 * n))
        p[n][n] = k * s * p[n - 1][n - 1]
        dp[n][n] = k * (s * dp[n - 1][n - 1] + c * p[n - 1][n - 1])
    for m in range(size):  # the rest, upward in n for each order m
        for n in range(max(m + 1, 1), size):
            a = math.sqrt(n * n - m * m)
            b = math.sqrt((n - 1) * (n - 1) - m * m) if n - 1 > m else 0.0
            p2 = p[n - 2][m] if n >= 2 else 0.0
            dp2 = dp[n - 2][m] if n >= 2 else 0.0
            p[n][m] = ((2 * n - 1) * c * p[n - 1][m] - b * p2) / a
            dp[n][m] = ((2 * n - 1) * (c * dp[n - 1][m] - s * p[n - 1][m]) - b * dp2) / a
    return p, dp


def wmm_field_ned_nt(
    lat_deg: float, lon_deg: float, alt_km: float = 0.0, year: float = WMM_DATE_YEAR
) -> Vec3:
    """WMM2020's main field (north, east, down; nT) at a geodetic point (WGS-84 height ``alt_km``)."""
    phi = math.radians(lat_deg)
    lam = math.radians(lon_deg)
    # geodetic → geocentric spherical (r, φ')
    sphi = math.sin(phi)
    rc = _WGS84_A_KM / math.sqrt(1.0 - _WGS84_E2 * sphi * sphi)
    xy = (rc + alt_km) * math.cos(phi)
    z = (rc * (1.0 - _WGS84_E2) + alt_km) * sphi
    r = math.hypot(xy, z)
    phi_c = math.atan2(z, xy)
    theta = min(max(math.pi / 2.0 - phi_c, 1e-9), math.pi - 1e-9)  # colatitude, off the poles
    p, dp = _legendre(theta)
    dt = year - WMM_EPOCH_YEAR
    ratio = _REF_RADIUS_KM / r
    b_r = b_t = b_p = 0.0
    for n, m, g, h, gd, hd in _WMM2020:
        gt, ht = g + dt * gd, h + dt * hd
        cm, sm = math.cos(m * lam), math.sin(m * lam)
        f = ratio ** (n + 2)
        b_r += (n + 1) * f * (gt * cm + ht * sm) * p[n][m]
        b_t -= f * (gt * cm + ht * sm) * dp[n][m]
        b_p += f * m * (gt * sm - ht * cm) * p[n][m]
    b_p /= math.sin(theta)
    x_c, y, z_c = -b_t, b_p, -b_r  # geocentric north, east, down
    psi = phi_c - phi  # rotate into the geodetic frame
    north = x_c * math.cos(psi) - z_c * math.sin(psi)
    down = x_c * math.sin(psi) + z_c * math.cos(psi)
    return (north, y, down)


@cache
def _node(i_lat: int, i_lon: int) -> tuple[float, float, float]:
    """(declination rad, inclination rad, strength G) at grid node (−90 + 10·i_lat, −180 + 10·i_lon)."""
    lat = -90.0 + GRID_STEP_DEG * i_lat
    lon = -180.0 + GRID_STEP_DEG * i_lon
    x, y, z = wmm_field_ned_nt(lat, lon)
    h = math.hypot(x, y)
    return (math.atan2(y, x), math.atan2(z, h), math.sqrt(h * h + z * z) / NT_PER_GAUSS)


def _interpolate(lat_deg: float, lon_deg: float, k: int) -> float:
    """PX4's lookup: clamp latitude, wrap longitude, bilinear between the four corners."""
    if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
        raise ValueError(f"not a geodetic point: {lat_deg}, {lon_deg}")
    lat = min(max(lat_deg, -90.0), 90.0)
    lon = (lon_deg + 180.0) % 360.0 - 180.0
    i = min(int((lat + 90.0) // GRID_STEP_DEG), 17)
    j = min(int((lon + 180.0) // GRID_STEP_DEG), 35)
    u = min(max((lat - (-90.0 + GRID_STEP_DEG * i)) / GRID_STEP_DEG, 0.0), 1.0)
    v = min(max((lon - (-180.0 + GRID_STEP_DEG * j)) / GRID_STEP_DEG, 0.0), 1.0)
    sw, se = _node(i, j)[k], _node(i, j + 1)[k]
    nw, ne = _node(i + 1, j)[k], _node(i + 1, j + 1)[k]
    if k == 0:  # declination: interpolate on the branch of the SW corner (PX4's table wraps near poles)
        se, nw, ne = (sw + math.remainder(c - sw, math.tau) for c in (se, nw, ne))
    south = sw + v * (se - sw)
    north = nw + v * (ne - nw)
    value = south + u * (north - south)
    return math.remainder(value, math.tau) if k == 0 else value


def declination_rad(lat_deg: float, lon_deg: float) -> float:
    """Magnetic declination (rad, positive east of true north) at a geodetic point."""
    return _interpolate(lat_deg, lon_deg, 0)


def inclination_rad(lat_deg: float, lon_deg: float) -> float:
    """Magnetic inclination (rad, positive when the field points down) at a geodetic point."""
    return _interpolate(lat_deg, lon_deg, 1)


def strength_gauss(lat_deg: float, lon_deg: float) -> float:
    """Total field strength (gauss) at a geodetic point."""
    return _interpolate(lat_deg, lon_deg, 2)


def field_ned_gauss(lat_deg: float, lon_deg: float) -> Vec3:
    """The Earth's field (north, east, down; gauss) at a geodetic point, from PX4-style lookups."""
    d = declination_rad(lat_deg, lon_deg)
    i = inclination_rad(lat_deg, lon_deg)
    b = strength_gauss(lat_deg, lon_deg)
    h = b * math.cos(i)
    return (h * math.cos(d), h * math.sin(d), b * math.sin(i))
