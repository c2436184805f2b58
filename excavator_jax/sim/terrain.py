"""Lunar-like terrain: a seeded cratered heightfield, user DEMs, and differentiable height queries.

A terrain is a ``(rows, cols)`` float32 grid of heights in metres over the square
``[-half_extent, half_extent]²`` centred on the excavator (row index along y, column index along
x, as MuJoCo's heightfields). Generated terrains are a sum of craters whose diameters follow a
power-law size–frequency distribution (cumulative ``N(>D) ∝ D^-slope``, the form of lunar crater
counts) plus fine roughness, and a graded pad where the excavator stands.

The surface between the grid nodes is MuJoCo's: each cell is split into two triangles along the
diagonal from its node ``(row, col)`` to ``(row + 1, col + 1)``, and MuJoCo collides the scene's
heightfield geom with the prisms under those triangles (``mjc_ConvexHField``). Heights are
queried on those triangles (:func:`height_at`), so the collision checks see the ground MuJoCo
sees, not a smoother one (bilinear interpolation differs from it by up to about 5 cm between the
nodes of the generated terrains). The surface is piecewise planar, so the slope of each triangle
is exact and :func:`flatness` can bound the distance to the ground from the vertical gap under a
point. Every query is differentiable in the point and in the grid.

The queries are jitted, the layout (``config``) static: called from the host each is one program
per shape of its arguments, where its operations run one by one would compile a program each;
called within a jitted function, each is traced into it.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from excavator_jax.core import rng
from excavator_jax.core.errors import InputError
from excavator_jax.core.host import entry_point


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """Parameters of the terrain grid and of the crater model.

    Attributes:
      rows, cols: grid size; must match the ``terrain`` hfield of the MJCF asset.
      half_extent: metres from the centre to the grid's edge (the hfield's radius).
      num_craters: craters drawn per terrain.
      min_diameter, max_diameter: crater diameter range, metres.
      slope: exponent of the cumulative size–frequency distribution ``N(>D) ∝ D^-slope``.
      depth_ratio: crater depth over diameter (fresh small lunar craters: about 0.1–0.2).
      rim_ratio: rim height over diameter.
      roughness: standard deviation of the fine roughness, metres.
      roughness_modes: number of random Fourier modes making up the roughness.
      pad_radius: radius of the graded pad around the excavator, metres (height 0 inside).
      max_abs_height: heights are clipped to this range, metres (the hfield spans ±1 m).
    """

    rows: int = 48
    cols: int = 48
    half_extent: float = 12.0
    num_craters: int = 16
    min_diameter: float = 0.8
    max_diameter: float = 7.0
    slope: float = 2.0
    depth_ratio: float = 0.12
    rim_ratio: float = 0.03
    roughness: float = 0.03
    roughness_modes: int = 12
    pad_radius: float = 3.5
    max_abs_height: float = 1.0


def grid_xy(config: TerrainConfig = TerrainConfig()) -> tuple[jax.Array, jax.Array]:
    """World x and y coordinates of the grid nodes, each ``(rows, cols)``, metres."""
    xs = jnp.linspace(-config.half_extent, config.half_extent, config.cols)
    ys = jnp.linspace(-config.half_extent, config.half_extent, config.rows)
    return jnp.meshgrid(xs, ys, indexing="xy")


def _crater_profile(r: jax.Array, diameter: jax.Array, config: TerrainConfig) -> jax.Array:
    """Height of a simple bowl crater with a raised rim at distance ``r`` from its centre."""
    radius = 0.5 * diameter
    depth = config.depth_ratio * diameter
    rim = config.rim_ratio * diameter
    x = r / radius
    inside = (rim + depth) * x**2 - depth
    xc = jnp.maximum(x, 1.0)
    outside = rim / (xc * xc * xc)
    return jnp.where(x < 1.0, inside, outside)


class _Craters(NamedTuple):
    """The random parameters of one generated terrain.

    Attributes:
      diameters: ``(num_craters,)`` metres.
      centres: ``(num_craters, 2)`` metres, ``(x, y)``.
      freqs, phases: ``(2, roughness_modes)`` the roughness modes' spatial frequencies (rad/m)
        and phases (rad) along x and y.
      amps: ``(roughness_modes,)`` their standard-normal amplitudes.
    """

    diameters: jax.Array
    centres: jax.Array
    freqs: jax.Array
    phases: jax.Array
    amps: jax.Array


def _draw(seed: jax.Array | int, config: TerrainConfig) -> _Craters:
    """Crater and roughness parameters of one terrain seed."""
    key = jax.random.key(jnp.asarray(seed, jnp.uint32))
    k_pos, k_size, k_freq, k_phase, k_amp = jax.random.split(key, 5)
    lo, hi, b = config.min_diameter, config.max_diameter, config.slope
    # Inverse CDF of a power law truncated to [lo, hi]: P(D > d) ∝ d^-b.
    u = jax.random.uniform(k_size, (config.num_craters,))
    diameters = (lo**-b - u * (lo**-b - hi**-b)) ** (-1.0 / b)
    # The multi-axis draws flat (``rng``: the same bits, less for XLA to compile).
    centres = rng.uniform(
        k_pos, (config.num_craters, 2), minval=-config.half_extent, maxval=config.half_extent
    )
    freqs = rng.uniform(k_freq, (2, config.roughness_modes), minval=0.3, maxval=2.0)
    phases = rng.uniform(k_phase, (2, config.roughness_modes), maxval=2 * jnp.pi)
    amps = jax.random.normal(k_amp, (config.roughness_modes,))
    return _Craters(diameters, centres, freqs, phases, amps)


def _seed_arg(seed: jax.Array | int) -> jax.Array | np.ndarray:
    """A host seed (a Python or NumPy integer, any up to ``2**32 - 1``) as the ``uint32`` the
    draw keys on, before it enters a jitted function (where a Python integer of ``2**31`` or
    more would not fit the ``int32`` it is traced as); a device or traced seed as it is."""
    return seed if isinstance(seed, jax.Array) else np.asarray(seed).astype(np.uint32)


def terrain_height(
    seed: jax.Array | int, x: jax.Array, y: jax.Array, config: TerrainConfig = TerrainConfig()
) -> jax.Array:
    """Exact height of a generated terrain at points ``(x, y)`` (broadcast together), metres.

    ``generate_heightfield`` evaluates this on the grid; the environment then queries the grid's
    triangles (``height_at``), which differ from this by the interpolation error.
    """
    return _terrain_height(_seed_arg(seed), x, y, config)


@entry_point("config")
def _terrain_height(seed, x, y, config: TerrainConfig) -> jax.Array:
    craters = _draw(seed, config)
    freqs, phases = craters.freqs, craters.phases
    x, y = jnp.asarray(x)[..., None], jnp.asarray(y)[..., None]
    dist = jnp.sqrt(jnp.square(x - craters.centres[:, 0]) + jnp.square(y - craters.centres[:, 1]))
    heights = jnp.sum(_crater_profile(dist, craters.diameters, config), axis=-1)
    # Separable modes: sin(kx·x + φx)·sin(ky·y + φy), cheap on a grid (outer products).
    waves = jnp.sin(x * freqs[0] + phases[0]) * jnp.sin(y * freqs[1] + phases[1])
    heights = heights + config.roughness * 2.0 / jnp.sqrt(config.roughness_modes) * jnp.sum(
        waves * craters.amps, -1
    )
    r = jnp.sqrt(jnp.square(x[..., 0]) + jnp.square(y[..., 0]))
    pad = jnp.clip((r - config.pad_radius) / 2.0, 0.0, 1.0)
    limit = config.max_abs_height
    return jnp.clip(heights * pad, -limit, limit).astype(jnp.float32)


def generate_heightfield(
    seed: jax.Array | int, config: TerrainConfig = TerrainConfig()
) -> jax.Array:
    """Draw a cratered lunar-like heightfield on the grid.

    Args:
      seed: integer terrain seed (a scenario's ``terrain_seed``); traced values are fine.
      config: terrain parameters.

    Returns:
      ``(rows, cols)`` float32 heights, metres.
    """
    return _heightfield(_seed_arg(seed), config)


@entry_point("config")
def _heightfield(seed, config: TerrainConfig) -> jax.Array:
    xs = jnp.linspace(-config.half_extent, config.half_extent, config.cols)
    ys = jnp.linspace(-config.half_extent, config.half_extent, config.rows)
    return _terrain_height(seed, xs[None, :], ys[:, None], config)


def validate_dem(heights: np.ndarray, config: TerrainConfig = TerrainConfig()) -> np.ndarray:
    """Check a user DEM and return it as float32.

    Raises:
      InputError: naming what is wrong (shape, non-finite values, heights out of range).
    """
    heights = np.asarray(heights)
    if heights.shape != (config.rows, config.cols):
        raise InputError(
            f"dem: expected shape ({config.rows}, {config.cols}) heights in metres, got {heights.shape}"
        )
    if not np.issubdtype(heights.dtype, np.number):
        raise InputError(f"dem: expected numeric heights, got dtype {heights.dtype}")
    if not np.all(np.isfinite(heights)):
        raise InputError("dem: contains NaN or inf heights")
    if np.max(np.abs(heights)) > config.max_abs_height:
        raise InputError(
            f"dem: heights must lie within ±{config.max_abs_height} m, "
            f"got range [{heights.min():.3g}, {heights.max():.3g}]"
        )
    return heights.astype(np.float32)


def load_dem(path: str, config: TerrainConfig = TerrainConfig()) -> np.ndarray:
    """Load a user digital elevation model from a ``.npy`` file of heights in metres."""
    try:
        heights = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise InputError(f"dem: cannot read {path!r} as a .npy array ({err})") from None
    return validate_dem(heights, config)


@entry_point("config")
def height_at(
    heights: jax.Array, xy: jax.Array, config: TerrainConfig = TerrainConfig()
) -> jax.Array:
    """Terrain height under points, on the grid's triangles (clamped at the grid's edge).

    Args:
      heights: ``(rows, cols)`` heights, metres.
      xy: ``(..., 2)`` world x, y, metres.
      config: the grid's layout.

    Returns:
      ``(...)`` heights, metres; differentiable in ``xy`` and ``heights``.
    """
    return height_at_xy(heights, xy[..., 0], xy[..., 1], config)


class _Cell(NamedTuple):
    """Where points fall on the grid: the flat index ``k`` of each one's cell (its node
    ``(row, col)`` in ``heights.reshape(-1)``) and the fractions ``fu`` (along x, the columns) and
    ``fv`` (along y, the rows) of the way across it, each ``(...)``."""

    k: jax.Array
    fu: jax.Array
    fv: jax.Array


def _cell(x: jax.Array, y: jax.Array, config: TerrainConfig) -> _Cell:
    e = config.half_extent
    u = jnp.clip((x + e) / (2 * e) * (config.cols - 1), 0.0, config.cols - 1.0)
    v = jnp.clip((y + e) / (2 * e) * (config.rows - 1), 0.0, config.rows - 1.0)
    i0 = jnp.clip(jnp.floor(v), 0, config.rows - 2).astype(jnp.int32)
    j0 = jnp.clip(jnp.floor(u), 0, config.cols - 2).astype(jnp.int32)
    return _Cell(i0 * config.cols + j0, u - j0, v - i0)


def _on_triangles(flat: jax.Array, cell: _Cell, cols: int) -> jax.Array:
    """Heights of the cell's triangle under each point, from the flattened grid ``flat``.

    The triangle with ``fu >= fv`` has the nodes ``(0, 0)``, ``(0, 1)``, ``(1, 1)`` (row,
    col offsets), the other ``(0, 0)``, ``(1, 0)``, ``(1, 1)``: on either, the height is
    ``h00 + big * (h_corner - h00) + small * (h11 - h_corner)`` with ``big, small`` the larger
    and the smaller fraction and ``h_corner`` the node off the diagonal (three gathers a point).
    """
    k, fu, fv = cell
    upper = fv > fu
    h00 = flat[k]
    corner = flat[jnp.where(upper, k + cols, k + 1)]
    h11 = flat[k + cols + 1]
    big, small = jnp.maximum(fu, fv), jnp.minimum(fu, fv)
    return h00 + big * (corner - h00) + small * (h11 - corner)


@entry_point("config")
def height_at_xy(
    heights: jax.Array, x: jax.Array, y: jax.Array, config: TerrainConfig = TerrainConfig()
) -> jax.Array:
    """:func:`height_at` with the coordinates apart: ``x``, ``y`` of the same shape ``(...)``."""
    return _on_triangles(heights.reshape(-1), _cell(x, y, config), config.cols)


#: Cells on each side of a cell over which :func:`flatness` takes the steepest slope.
FLATNESS_CELLS = 2


def flatness_reach(config: TerrainConfig = TerrainConfig()) -> float:
    """Metres: every point within this horizontal distance of a point of a cell lies in the
    block of cells :func:`flatness` looks at (``FLATNESS_CELLS`` cell widths)."""
    return FLATNESS_CELLS * 2 * config.half_extent / (max(config.rows, config.cols) - 1)


#: :func:`flatness` stores cosines as multiples of ``1 / FLATNESS_STEPS`` (rounded down).
FLATNESS_STEPS = 255


@entry_point("config")
def flatness(heights: jax.Array, config: TerrainConfig = TerrainConfig()) -> jax.Array:
    """Per cell, the cosine of the steepest slope of the surface near it, in 255ths.

    Entry ``[row, col]`` is ``1 / sqrt(1 + L²)`` rounded down to a multiple of
    ``1 / FLATNESS_STEPS`` and stored as that multiple, ``L`` the steepest gradient (rise over
    run) of the triangles of the cells within ``FLATNESS_CELLS`` of cell ``(row, col)`` (a
    ``2 FLATNESS_CELLS + 1`` square block, cut at the grid's edge; the surface the height query
    extends beyond the edge is no steeper than the edge's triangles). The last row and column
    (no cell starts there) are ``FLATNESS_STEPS``. A point at vertical gap ``g`` above the
    surface in that cell is then at least ``min(g · flatness / FLATNESS_STEPS, reach)`` from it
    (``flatness_reach``; exact over a plane, to the rounding). The environment computes this once
    per terrain and copies it with its state at every decision: one byte a cell, a quarter of
    the heights' four (the rounding costs at most 0.4 % of the gap).

    Args:
      heights: ``(rows, cols)`` heights, metres.
      config: the grid's layout.

    Returns:
      ``(rows, cols)`` uint8.
    """
    dx = 2 * config.half_extent / (config.cols - 1)
    dy = 2 * config.half_extent / (config.rows - 1)
    h00, h01 = heights[:-1, :-1], heights[:-1, 1:]
    h10, h11 = heights[1:, :-1], heights[1:, 1:]
    # The triangles' gradients: (h01 - h00, h11 - h01) with fu >= fv, (h11 - h10, h10 - h00).
    lower = jnp.square((h01 - h00) / dx) + jnp.square((h11 - h01) / dy)
    upper = jnp.square((h11 - h10) / dx) + jnp.square((h10 - h00) / dy)
    steepest = jnp.maximum(lower, upper)  # squared
    n = 2 * FLATNESS_CELLS + 1
    steepest = jax.lax.reduce_window(
        steepest, -jnp.inf, jax.lax.max, (n, n), (1, 1), [(FLATNESS_CELLS, FLATNESS_CELLS)] * 2
    )
    steps = jnp.floor(FLATNESS_STEPS / jnp.sqrt(1.0 + steepest))
    return jnp.pad(steps, ((0, 1), (0, 1)), constant_values=FLATNESS_STEPS).astype(jnp.uint8)


@entry_point("config")
def ground_distance(
    heights: jax.Array,
    flatness: jax.Array,
    x: jax.Array,
    y: jax.Array,
    z: jax.Array,
    config: TerrainConfig = TerrainConfig(),
) -> jax.Array:
    """A lower bound on the distance from points to the surface, exact over planes, ``(...)``.

    The vertical gap ``g`` under each point times the :func:`flatness` of its cell bounds the
    distance to the surface within ``flatness_reach`` of it; beyond, the surface is at least
    ``flatness_reach`` away horizontally and ``z - max_abs_height`` vertically (no height
    exceeds ``config.max_abs_height``). So the distance is at least
    ``min(g · flatness, max(reach, z - max_abs_height))``: negative below the surface.

    Args:
      heights: ``(rows, cols)`` heights, metres (within ``±config.max_abs_height``).
      flatness: ``flatness(heights, config)``, uint8.
      x, y, z: ``(...)`` the points, metres.
      config: the grid's layout.
    """
    cell = _cell(x, y, config)
    gap = z - _on_triangles(heights.reshape(-1), cell, config.cols)
    beyond = jnp.maximum(flatness_reach(config), z - config.max_abs_height)
    cosine = flatness.reshape(-1)[cell.k].astype(jnp.float32) * (1.0 / FLATNESS_STEPS)
    return jnp.minimum(gap * cosine, beyond)


def to_hfield_data(heights: np.ndarray, elevation: float = 2.0, base: float = -1.0) -> np.ndarray:
    """Convert heights in metres to MuJoCo's normalised hfield data (for the viewer)."""
    return np.clip((np.asarray(heights) - base) / elevation, 0.0, 1.0).ravel()
