"""Air-ground radio: ground base stations and the downlink SINR a UAV sees, seeded, in numpy batches.

One model for the navigation environments (single- and multi-agent: the reward charges time in outage,
the observation can carry the recent SINR) and the bench (a vehicle's ground link degrades and drops in
outage). Plane coordinates are north, east in metres, heights above the ground in metres, powers in dBm.

Per UAV at (p, h_uav) and base station s at (b_s, h_bs):

    d_s      = sqrt(|p - b_s|^2 + (h_uav - h_bs)^2), at least reference_m
    L_s      = reference_loss_db + 10 path_loss_exponent log10(d_s / reference_m)      (log-distance)
             + X_s(p)                                                                  (shadowing)
             + blockage_loss_db * (obstacles that block the line of sight)             (blockage)
    P_s      = tx_power_dbm - L_s                                                      (received power)
    serving  = argmax_s P_s (the UAV is handed to the strongest station)
    SINR     = P_serving / (noise + load * sum_{s != serving} P_s)                     (linear, mW)
    outage   = SINR < outage_sinr_db

Shadowing X_s is log-normal (normal in dB) with standard deviation shadowing_sigma_db, spatially
correlated: independent normal values on a square grid of spacing shadowing_decorrelation_m over the
arena, one grid per station, interpolated bilinearly and renormalised by the root of the sum of the
squared weights so the marginal is N(0, sigma^2) everywhere (the correlation falls to 0 at one grid
spacing). A coverage hole is then a place on the map, the same every time the vehicle flies through it.

Blockage: the obstacles are vertical cylinders standing on the ground, obstacle_height_m tall (or each
its own height: a bench world's, `world_obstacles`). A cylinder blocks the link when the ground track
of the line of sight passes within its radius and the line's height at the point nearest the
cylinder's axis is below the cylinder's top.

Interference: the other stations transmit on the same channel a fraction `load` of the time; their power
is counted times load (the mean interference).

`generate_radio_map` places the stations (uniform in the arena, not inside an obstacle) and draws the
shadowing grids from one seed; `RadioField` holds E maps at once and evaluates M (env, position) pairs
in one call.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from hil.errors import ConfigError
from hil.sim.world import Box, Cylinder, World

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

_MAX_TRIES = 1000


@dataclass(frozen=True, slots=True)
class RadioParams:
    """The base stations and the link budget. Lengths in metres, powers in dBm, losses in dB."""

    base_stations: int = 4
    """Ground stations placed per map."""
    bs_height_m: float = 25.0
    """Antenna height of every station above the ground."""
    uav_height_m: float = 60.0
    """The UAV's height above the ground (the navigation plane)."""
    obstacle_height_m: float = 80.0
    """Height of every obstacle cylinder (above the UAV's height: a cylinder it would hit blocks the link
    from a station behind it at any distance; lower than the UAV, only near stations are blocked)."""
    tx_power_dbm: float = 43.0
    """Every station's transmit power (including antenna gains)."""
    reference_m: float = 1.0
    """d0 of the log-distance law; shorter distances count as d0."""
    reference_loss_db: float = 40.0
    """Path loss at d0 (free space at 2.4 GHz and 1 m: 40 dB)."""
    path_loss_exponent: float = 2.5
    """n of the log-distance law (free space 2; an urban air-ground link 2-3)."""
    shadowing_sigma_db: float = 6.0
    """Standard deviation of the log-normal shadowing (0: none)."""
    shadowing_decorrelation_m: float = 100.0
    """Grid spacing of the shadowing field: its correlation falls to 0 at this distance."""
    blockage_loss_db: float = 10.0
    """Extra loss for each obstacle blocking the line of sight."""
    noise_dbm: float = -97.0
    """Receiver noise: -174 dBm/Hz + 10 log10(10 MHz) + a 7 dB noise figure."""
    load: float = 0.3
    """Fraction of the time each non-serving station transmits (interference), in [0, 1]."""
    outage_sinr_db: float = 0.0
    """The link is in outage when the SINR is below this."""
    sinr_scale_db: float = 20.0
    """The observation reads (SINR - outage_sinr_db) / sinr_scale_db, clipped to [-1, 1]."""

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"radio.{f.name} = {v!r}: expected a finite number")
        if not isinstance(self.base_stations, int) or self.base_stations < 1:
            raise ConfigError(f"radio.base_stations = {self.base_stations!r}: expected an integer >= 1")
        for name in (
            "reference_m",
            "shadowing_decorrelation_m",
            "obstacle_height_m",
            "uav_height_m",
            "sinr_scale_db",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"radio.{name} = {getattr(self, name)!r}: expected > 0")
        for name in ("path_loss_exponent", "shadowing_sigma_db", "blockage_loss_db", "bs_height_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"radio.{name} = {getattr(self, name)!r}: expected >= 0")
        if not 0.0 <= self.load <= 1.0:
            raise ConfigError(f"radio.load = {self.load!r}: expected a fraction in [0, 1]")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: The `paper` scale (2 km arena, 120 m wide cylinders): four macro cells. Over maps 0-9, 2-34 % (mean
#: 11 %) of the spawn square is in outage, in holes behind cylinders and between cells.
RADIO_PAPER = RadioParams()

#: The `quad` scale (50 m arena, 1.5 m poles, the F450 at 3 m): four Wi-Fi-like access points at 0 dBm,
#: a 5 dB outage threshold. Over maps 0-9, 5-19 % (mean 11 %) of the spawn square is in outage.
RADIO_QUAD = RadioParams(
    base_stations=4,
    bs_height_m=1.5,
    uav_height_m=3.0,
    obstacle_height_m=6.0,
    tx_power_dbm=0.0,
    path_loss_exponent=2.5,
    shadowing_sigma_db=6.0,
    shadowing_decorrelation_m=3.0,
    blockage_loss_db=10.0,
    outage_sinr_db=5.0,
    noise_dbm=-97.0,
    load=0.3,
)

RADIO_PRESETS: dict[str, RadioParams] = {"paper": RADIO_PAPER, "quad": RADIO_QUAD}


@dataclass(frozen=True)
class RadioMap:
    """One map's stations and shadowing grids: stations [S, 2], grids [S, G, G] (dB, before sigma)."""

    stations_ne_m: F64
    shadow_unit: F64
    grid_origin_m: float
    """North and east of grid point (0, 0): -arena_half_m."""
    grid_spacing_m: float


def generate_radio_map(
    params: RadioParams,
    arena_half_m: float,
    centers_ne_m: F64,
    radii_m: F64,
    present: B,
    seed: int,
) -> RadioMap:
    """The stations (uniform in the arena, outside every obstacle) and shadowing grids of map `seed`."""
    if not 0 <= seed < 2**63:
        raise ConfigError(f"radio map seed {seed!r}: expected an integer in [0, 2**63)")
    if arena_half_m <= 0 or not math.isfinite(arena_half_m):
        raise ConfigError(f"radio map arena_half_m {arena_half_m!r}: expected a positive number")
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5AD10]))
    stations = np.zeros((params.base_stations, 2))
    for s in range(params.base_stations):
        for _ in range(_MAX_TRIES):
            b = rng.uniform(-arena_half_m, arena_half_m, size=2)
            d = np.hypot(*(centers_ne_m - b).T) - radii_m
            if not np.any(present & (d < 0.0)):
                stations[s] = b
                break
        else:
            raise ConfigError(f"radio map seed {seed}: no free place for base station {s}")
    g = math.ceil(2.0 * arena_half_m / params.shadowing_decorrelation_m) + 1
    spacing = 2.0 * arena_half_m / (g - 1)
    return RadioMap(
        stations_ne_m=stations,
        shadow_unit=rng.standard_normal((params.base_stations, g, g)),
        grid_origin_m=-arena_half_m,
        grid_spacing_m=spacing,
    )


@dataclass
class LinkSample:
    """The downlink at M positions: each station's received power [M, S], the serving station, SINR."""

    received_dbm: F64
    serving: I64
    sinr_db: F64
    outage: B
    blocked: npt.NDArray[np.int64]
    """Obstacles blocking each station's line of sight [M, S]."""


class RadioField:
    """E radio maps (one per environment) stacked, evaluated for M (env, position) pairs at once."""

    def __init__(self, params: RadioParams, arena_half_m: float, num_envs: int) -> None:
        if num_envs < 1:
            raise ConfigError(f"radio field num_envs {num_envs!r}: expected >= 1")
        self.params = params
        self.arena_half_m = arena_half_m
        s = params.base_stations
        g = math.ceil(2.0 * arena_half_m / params.shadowing_decorrelation_m) + 1
        self.stations = np.zeros((num_envs, s, 2))
        self.shadow = np.zeros((num_envs, s, g, g))
        self.spacing = 2.0 * arena_half_m / (g - 1)
        self.g = g
        self.centers = np.zeros((num_envs, 0, 2))
        self.radii = np.zeros((num_envs, 0))
        self.present = np.zeros((num_envs, 0), dtype=bool)
        self.heights = np.zeros((num_envs, 0))

    def load(
        self,
        i: int,
        radio_map: RadioMap,
        centers_ne_m: F64,
        radii_m: F64,
        present: B,
        heights_m: F64 | None = None,
    ) -> None:
        """Environment i flies map radio_map among these obstacles (the episode's); each cylinder is
        heights_m tall (None: params.obstacle_height_m, the navigation maps' cylinders)."""
        k = centers_ne_m.shape[0]
        if self.centers.shape[1] != k:
            n = self.stations.shape[0]
            self.centers, self.radii = np.zeros((n, k, 2)), np.zeros((n, k))
            self.present, self.heights = np.zeros((n, k), dtype=bool), np.zeros((n, k))
        self.stations[i] = radio_map.stations_ne_m
        self.shadow[i] = radio_map.shadow_unit
        self.centers[i], self.radii[i], self.present[i] = centers_ne_m, radii_m, present
        self.heights[i] = self.params.obstacle_height_m if heights_m is None else heights_m

    def shadowing_db(self, env: I64, pos_ne_m: F64) -> F64:
        """X_s at M positions [M, S] (module docstring: bilinear, renormalised to sigma)."""
        u = np.clip((pos_ne_m - (-self.arena_half_m)) / self.spacing, 0.0, self.g - 1 - 1e-9)
        i0 = np.floor(u).astype(np.int64)
        f = u - i0
        grid = self.shadow  # [E, S, G, G], indexed in place (no copy per sample)
        m = env[:, None]
        s = np.arange(grid.shape[1])[None, :]
        a, b = i0[:, 0][:, None], i0[:, 1][:, None]
        fa, fb = f[:, 0][:, None], f[:, 1][:, None]
        w00, w10, w01, w11 = (1 - fa) * (1 - fb), fa * (1 - fb), (1 - fa) * fb, fa * fb
        val = (
            w00 * grid[m, s, a, b]
            + w10 * grid[m, s, a + 1, b]
            + w01 * grid[m, s, a, b + 1]
            + w11 * grid[m, s, a + 1, b + 1]
        )
        norm = np.sqrt(w00**2 + w10**2 + w01**2 + w11**2)
        return np.asarray(self.params.shadowing_sigma_db * val / norm, dtype=np.float64)

    def blockers(self, env: I64, pos_ne_m: F64) -> npt.NDArray[np.int64]:
        """Obstacles blocking each station's line of sight to M positions [M, S] (module docstring).

        The ground track station -> UAV against every cylinder axis, by components (squared distances,
        no square roots): this is most of a sample's cost."""
        p = self.params
        m, s = env.shape[0], self.stations.shape[1]
        if self.centers.shape[1] == 0:
            return np.zeros((m, s), dtype=np.int64)
        b0 = self.stations[env]  # [M, S, 2]
        dn = pos_ne_m[:, None, 0] - b0[..., 0]  # [M, S]
        de = pos_ne_m[:, None, 1] - b0[..., 1]
        dd = np.maximum(dn * dn + de * de, 1e-12)
        c = self.centers[env]  # [M, K, 2]
        wn = c[:, None, :, 0] - b0[..., 0, None]  # [M, S, K]
        we = c[:, None, :, 1] - b0[..., 1, None]
        frac = np.clip((wn * dn[..., None] + we * de[..., None]) / dd[..., None], 0.0, 1.0)
        rn = wn - frac * dn[..., None]
        re = we - frac * de[..., None]
        r = self.radii[env][:, None, :]
        hit = self.present[env][:, None, :] & (rn * rn + re * re < r * r)
        hit &= p.bs_height_m + frac * (p.uav_height_m - p.bs_height_m) < self.heights[env][:, None, :]
        return np.asarray(hit.sum(axis=2), dtype=np.int64)

    def sample(self, env: I64 | npt.ArrayLike, pos_ne_m: F64 | npt.ArrayLike) -> LinkSample:
        """The downlink at positions [M, 2] of environments env [M] (module docstring)."""
        e = np.asarray(env, dtype=np.int64).reshape(-1)
        pos = np.asarray(pos_ne_m, dtype=np.float64)
        if pos.shape != (e.shape[0], 2):
            raise ConfigError(f"radio sample: positions of shape {pos.shape}: expected ({e.shape[0]}, 2)")
        if not np.all(np.isfinite(pos)):
            raise ConfigError(f"radio sample: positions {pos.tolist()!r}: not finite")
        if e.size and (e.min() < 0 or e.max() >= self.stations.shape[0]):
            raise ConfigError(
                f"radio sample: env indices {e.tolist()!r}: expected in [0, {len(self.stations)})"
            )
        p = self.params
        horiz = np.linalg.norm(self.stations[e] - pos[:, None, :], axis=-1)
        d = np.maximum(np.hypot(horiz, p.uav_height_m - p.bs_height_m), p.reference_m)
        blocked = self.blockers(e, pos)
        loss = (
            p.reference_loss_db
            + 10.0 * p.path_loss_exponent * np.log10(d / p.reference_m)
            + self.shadowing_db(e, pos)
            + p.blockage_loss_db * blocked
        )
        rx = p.tx_power_dbm - loss
        serving = np.argmax(rx, axis=1)
        lin = 10.0 ** (rx / 10.0)
        rows = np.arange(e.shape[0])
        signal = lin[rows, serving]
        interference = p.load * (lin.sum(axis=1) - signal)
        sinr = 10.0 * np.log10(signal / (10.0 ** (p.noise_dbm / 10.0) + interference))
        return LinkSample(
            received_dbm=np.asarray(rx, dtype=np.float64),
            serving=np.asarray(serving, dtype=np.int64),
            sinr_db=np.asarray(sinr, dtype=np.float64),
            outage=np.asarray(sinr < p.outage_sinr_db),
            blocked=blocked,
        )

    def sinr_feature(self, sinr_db: F64) -> F64:
        """What the observation reads of an SINR: (SINR - outage threshold) / sinr_scale_db in [-1, 1]."""
        p = self.params
        return np.asarray(
            np.clip((sinr_db - p.outage_sinr_db) / p.sinr_scale_db, -1.0, 1.0), dtype=np.float64
        )


def world_obstacles(world: World) -> tuple[F64, F64, B, F64]:
    """A bench world's obstacles as the radio model's cylinders: centres [K, 2], radii, present, heights.

    Cylinders as they are; a box as the cylinder around it (radius half its diagonal, so it blocks a
    little more than the box does)."""
    rows = []
    for o in world.obstacles:
        if isinstance(o, Cylinder):
            rows.append((o.center_n_m, o.center_e_m, o.radius_m, o.height_m))
        elif isinstance(o, Box):
            rows.append((o.center_n_m, o.center_e_m, 0.5 * math.hypot(o.size_n_m, o.size_e_m), o.height_m))
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return a[:, :2].copy(), a[:, 2].copy(), np.ones(len(a), dtype=bool), a[:, 3].copy()
