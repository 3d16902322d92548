"""The CANopen profile's peers: the DBC profile's peer classes over the CANopen codecs
(:mod:`ehs_rt.can.canopen.pdo`: SYNC per CiA 301, the CiA 408 / 406 / 404 PDOs under the
DBC's message and signal names), with the sensor frames' own freshness rule: a PDO carries
no counter, so a sensor frame of cycle k is the first of its id after SYNC(k) in the
window (one queued before SYNC(k) is late, counted as such by the sampling strategy)."""

from __future__ import annotations

import dataclasses

import can

from ehs_rt.can.codec import Codec
from ehs_rt.runtime.peers import PeerContext, Peers, dbc_profile

__all__ = ["canopen_profile"]


def canopen_profile(ctx: PeerContext) -> Peers:
    """The peers of a CANopen valve and sensors (docs/canopen.md)."""
    validator, rule = ctx.validator, ctx.sensor_validate

    def validate(msg: can.Message, k: int, now_s: float, before_sync: bool) -> Codec | None:
        if before_sync:
            return rule(msg, k, now_s, True)  # a late frame (the strategy counts it)
        return validator.feed(msg, now_s)     # no counter to match: DLC and ranges

    return dbc_profile(dataclasses.replace(ctx, sensor_validate=validate))
