"""Foot contacts read from MuJoCo Warp's contact list, and the per-foot air/contact timers built on them.

- :func:`foot_contacts`: ``contact_out[i, f]`` is True when world ``i`` has a contact between the
  floor geom and any geom of foot ``f`` (``geom_foot[g] = f``, -1 for other geoms) whose distance is
  below ``max_dist`` [m] (MuJoCo lists a contact once ``dist < margin``; negative is penetration).
- :func:`feet_timers`: per foot, seconds since it last touched down (``contact_time``) or lifted off
  (``air_time``), the Isaac Lab / legged_gym bookkeeping behind the feet-air-time reward.

Shapes: N worlds, F feet, C contact slots (``naconmax``, shared by all worlds), G geoms.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warploco.kernels._validate import check_array as _check

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _clear_contacts(contact_out: wp.array2d[wp.bool]):
    i, f = wp.tid()
    contact_out[i, f] = False


@wp.kernel
def _foot_contacts(
    # Model:
    geom_foot: wp.array[wp.int32],
    floor_geom: int,
    max_dist: float,
    # Data in:
    nacon_in: wp.array[int],
    contact_geom_in: wp.array[wp.vec2i],
    contact_worldid_in: wp.array[int],
    contact_dist_in: wp.array[float],
    # Data out:
    contact_out: wp.array2d[wp.bool],
):
    c = wp.tid()
    if c >= nacon_in[0]:
        return
    g = contact_geom_in[c]
    other = wp.int32(-1)
    if g[0] == floor_geom:
        other = g[1]
    elif g[1] == floor_geom:
        other = g[0]
    if other < 0:
        return
    foot = geom_foot[other]
    if foot < 0 or contact_dist_in[c] >= max_dist:
        return
    contact_out[contact_worldid_in[c], foot] = True  # every writer writes True: no race on the value


def foot_geom_map(mj_model, foot_bodies) -> np.ndarray:
    """``geom_foot[g]``: index in ``foot_bodies`` of the body that owns geom ``g``, or -1. Shape: (G,) int32."""
    ids = [mj_model.body(b).id for b in foot_bodies]
    out = np.full(mj_model.ngeom, -1, np.int32)
    for f, b in enumerate(ids):
        out[np.asarray(mj_model.geom_bodyid) == b] = f
    return out


def foot_contacts(
    geom_foot: wp.array,
    floor_geom: int,
    max_dist: float,
    nacon: wp.array,
    contact_geom: wp.array,
    contact_worldid: wp.array,
    contact_dist: wp.array,
    contact_out: wp.array,
) -> None:
    """Which feet of every world touch the floor. Graph-capturable (reads the contact count on device).

    Args:
        geom_foot: foot index of each geom, -1 if the geom is not part of a foot. Shape: (G,) int32.
        floor_geom: geom id of the floor.
        max_dist: a contact counts when its distance is below this [m] (0: touching or penetrating).
        nacon: number of contacts in the list (all worlds). Shape: (1,) int32.
        contact_geom: geom pair of each contact slot. Shape: (C,) vec2i.
        contact_worldid: world of each contact slot. Shape: (C,) int32.
        contact_dist: signed distance of each contact slot [m]. Shape: (C,) float32.
        contact_out: foot ``f`` of world ``i`` touches the floor. Shape: (N, F) bool.
    """
    n, nf = contact_out.shape
    dev = contact_out.device
    _check("contact_out", contact_out, wp.bool, (n, nf), dev)
    _check("geom_foot", geom_foot, wp.int32, (None,), dev)
    _check("nacon", nacon, wp.int32, (1,), dev)
    c = contact_geom.shape[0]
    _check("contact_geom", contact_geom, wp.vec2i, (c,), dev)
    _check("contact_worldid", contact_worldid, wp.int32, (c,), dev)
    _check("contact_dist", contact_dist, wp.float32, (c,), dev)
    if not 0 <= int(floor_geom) < geom_foot.shape[0]:
        raise ValueError(f"floor_geom {floor_geom} is not a geom id (model has {geom_foot.shape[0]} geoms)")
    wp.launch(_clear_contacts, dim=(n, nf), inputs=[], outputs=[contact_out], device=dev)
    wp.launch(
        _foot_contacts,
        dim=c,
        inputs=[geom_foot, int(floor_geom), float(max_dist), nacon, contact_geom, contact_worldid, contact_dist],
        outputs=[contact_out],
        device=dev,
    )


@wp.kernel
def _feet_timers(
    # Model:
    dt: float,
    # Data in:
    contact_in: wp.array2d[wp.bool],
    episode_length_in: wp.array[wp.int32],
    # Data in/out:
    air_time: wp.array2d[float],
    contact_time: wp.array2d[float],
):
    i, f = wp.tid()
    air = air_time[i, f]
    con = contact_time[i, f]
    if episode_length_in[i] <= 1:  # first step of an episode: no history
        air = 0.0
        con = 0.0
    if contact_in[i, f]:
        con += dt
        air = 0.0
    else:
        air += dt
        con = 0.0
    air_time[i, f] = air
    contact_time[i, f] = con


def feet_timers(
    dt: float,
    contact: wp.array,
    episode_length: wp.array,
    air_time: wp.array,
    contact_time: wp.array,
) -> None:
    """Advance the per-foot timers by one policy step ``dt`` [s]. Graph-capturable.

    A foot in contact: ``contact_time += dt``, ``air_time = 0``; in the air: ``air_time += dt``,
    ``contact_time = 0``. At the first step of an episode (``episode_length <= 1``, counted after
    this step's increment) both timers restart from 0.

    Args:
        dt: policy step [s].
        contact: foot contacts of this step. Shape: (N, F) bool.
        episode_length: policy steps of the running episode, this step included. Shape: (N,) int32.
        air_time: seconds in the air (in/out). Shape: (N, F) float32.
        contact_time: seconds in contact (in/out). Shape: (N, F) float32.
    """
    n, nf = contact.shape
    dev = contact.device
    _check("contact", contact, wp.bool, (n, nf), dev)
    _check("episode_length", episode_length, wp.int32, (n,), dev)
    _check("air_time", air_time, wp.float32, (n, nf), dev)
    _check("contact_time", contact_time, wp.float32, (n, nf), dev)
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0 s, got {dt}")
    wp.launch(
        _feet_timers,
        dim=(n, nf),
        inputs=[float(dt), contact, episode_length],
        outputs=[air_time, contact_time],
        device=dev,
    )
