"""A precomputed world snapshot (``.npz``) so agent processes skip building the map at start-up.

The supervisor loads the scenario once, then writes its `GridWorld` here; every agent process loads the
snapshot instead of re-reading the OctoMap / re-rasterising the built-in world and importing the scenario
machinery (``sim``, YAML, the OctoMap reader). The snapshot holds exactly what `GridWorld.__init__` takes
(occupancy, origin, resolution, bounds, ray step), so the loaded world answers every query bit-identically.

Measured (bookstore, 120x120x25 voxels, 2-core box): building from the scenario ~0.5 s CPU including the
``sim.scenario`` imports, loading the snapshot ~0.02 s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agent.errors import MapError
from agent.gridworld import GridWorld
from agent.world import World

FORMAT = "swarmx-world"
FORMAT_VERSION = 1


def save_world(world: World, path: str | Path) -> Path:
    """Write ``world`` (a `GridWorld`) to ``path`` (``.npz``); TypeError for other worlds."""
    if not isinstance(world, GridWorld):
        raise TypeError(f"only a GridWorld can be saved as a world file (got {type(world).__name__})")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    lo, hi = world.bounds
    with target.open("wb") as fh:
        np.savez(
            fh,
            format=np.array(FORMAT),
            version=np.array(FORMAT_VERSION),
            occupied=np.packbits(world.occupied, axis=None),
            shape=np.array(world.shape, dtype=np.int64),
            origin=np.asarray(world.origin, dtype=np.float64),
            resolution=np.array(world.resolution, dtype=np.float64),
            lo=np.asarray(lo, dtype=np.float64),
            hi=np.asarray(hi, dtype=np.float64),
            ray_step=np.array(world.ray_step, dtype=np.float64),
        )
    return target


def load_world(path: str | Path) -> GridWorld:
    """Read a world file written by `save_world`. Raises MapError (one line) on a missing or bad file."""
    src = Path(path)
    if not src.is_file():
        raise MapError(f"world file not found: {src}")
    try:
        with np.load(src, allow_pickle=False) as z:
            if str(z["format"]) != FORMAT or int(z["version"]) != FORMAT_VERSION:
                raise MapError(f"{src}: not a {FORMAT} v{FORMAT_VERSION} file")
            shape = tuple(int(s) for s in z["shape"])
            occ = np.unpackbits(z["occupied"], count=int(np.prod(shape))).reshape(shape).astype(bool)
            return GridWorld(
                occ,
                z["origin"],
                float(z["resolution"]),
                bounds=(z["lo"], z["hi"]),
                ray_step=float(z["ray_step"]),
            )
    except MapError:
        raise
    except (OSError, KeyError, ValueError) as exc:
        raise MapError(f"{src}: bad world file ({type(exc).__name__}: {exc})") from None
