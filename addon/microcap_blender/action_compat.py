# SPDX-License-Identifier: GPL-3.0-or-later
"""THE ONE PLACE that knows how Blender stores an Action's F-curves, from 3.4 to 5.x.

  Blender < 4.4  legacy actions: Action.fcurves / Action.groups, fcurves.new(..., action_group=).
  Blender >= 4.4 layered, slotted actions: Action.slots, Action.layers[..].strips[..]
                 .channelbag(slot) with its own fcurves and groups; the legacy Action.fcurves is
                 a deprecated proxy in 4.4/4.5 and gone in 5.0, so it is never used there.
                 An ID uses an action through a slot: AnimData.action_slot, NlaStrip.action_slot.
Legacy Action.fcurves access is confined to this module, and only for versions < 4.4. Nothing
here touches bone layers (removed in 4.0) or other removed APIs.

  new_action(name, obj)                 a Channels writer (action, slot, channelbag)
  Channels.fcurve(data_path, index, group)   a new F-curve in the group (one group per bone)
  write_points / write_keys             bulk keys: keyframe_points.add(n) + foreach_set + handles
  action_fcurves(action, obj=None)      every F-curve of an action (for the object's slot)
  push_to_nla(obj, channels, name, start)   a new NLA track on top with one strip of the action
  push_down_active(obj)                 the active action moved into an NLA track of its own
  remove_action(action)                 removes an action (cleanup after a failure)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional

import bpy
import numpy as np

LAYERED = bpy.app.version >= (4, 4, 0)
LINEAR = 1  # KeyframeInterpolation enum value of 'LINEAR' (CONSTANT 0, LINEAR 1, BEZIER 2)


@dataclass
class Channels:
    action: object
    slot: object = None        # ActionSlot (4.4+)
    channelbag: object = None  # ActionChannelbag (4.4+)

    def fcurve(self, data_path: str, index: int, group: str):
        if LAYERED:
            bag = self.channelbag
            try:
                return bag.fcurves.new(data_path, index=index, group_name=group)
            except TypeError:  # a 4.4 without group_name: make the group and assign it
                fc = bag.fcurves.new(data_path, index=index)
                grp = bag.groups.get(group) if hasattr(bag.groups, "get") else None
                if grp is None:
                    grp = next((g for g in bag.groups if g.name == group), None) or bag.groups.new(group)
                fc.group = grp
                return fc
        return self.action.fcurves.new(data_path, index=index, action_group=group)


def new_action(name: str, obj) -> Channels:
    """A new, empty action meant for object `obj` (4.4+: with a slot for it, one layer, one
    keyframe strip and the slot's channelbag)."""
    action = bpy.data.actions.new(name)
    if not LAYERED:
        action.id_root = "OBJECT"
        return Channels(action)
    try:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        layer = action.layers.new("MicroCap")
        strip = layer.strips.new(type="KEYFRAME")
        bag = strip.channelbag(slot, ensure=True)
    except Exception:
        bpy.data.actions.remove(action)
        raise
    return Channels(action, slot, bag)


def write_points(fcurve, co, linear=None) -> int:
    """Appends n keys at once to an F-curve: keyframe_points.add(n), foreach_set of `co` (2n
    float32: frame, value, ... sorted by frame, distinct) and of `linear` (n LINEAR
    interpolation codes, a list: faster than an int array in 3.4 and 4.x; None leaves Blender's
    default), then the handles: keyframe_points.handles_recalc() where it exists (3.6+; the keys
    are sorted already, so only the handles need computing), else FCurve.update() (sort,
    de-duplicate, handles), which costs 19 ms per 60 000 keys in 4.3 against 3 ms."""
    n = len(co) // 2
    points = fcurve.keyframe_points
    points.add(n)
    points.foreach_set("co", co)
    if linear is not None:
        points.foreach_set("interpolation", linear)
    if hasattr(points, "handles_recalc"):
        points.handles_recalc()
    else:
        fcurve.update()
    return n


def write_keys(fcurve, frames, values, interpolation_linear: bool = True) -> int:
    """write_points from frames (increasing) and values."""
    co = np.empty((len(frames), 2), np.float32)
    co[:, 0] = np.asarray(frames, np.float64)
    co[:, 1] = np.asarray(values, np.float64)
    return write_points(fcurve, co.ravel(), [LINEAR] * len(co) if interpolation_linear else None)


def _slots_for(action, obj=None):
    """The slot(s) of `action` that obj plays it through: the active one when `action` is obj's
    active action, else the one of obj's NLA strip of it, else (not used by obj, or no obj)
    every slot. (obj's active slot may belong to another action: slot handles are per action,
    so it must never be looked up in this one.)"""
    anim = obj.animation_data if obj is not None else None
    if anim is not None:
        if anim.action == action and getattr(anim, "action_slot", None) is not None:
            return [anim.action_slot]
        for track in anim.nla_tracks:
            for strip in track.strips:
                if strip.action == action and getattr(strip, "action_slot", None) is not None:
                    return [strip.action_slot]
    return list(action.slots)


def _object_channelbag(action, obj=None):
    slots = _slots_for(action, obj)
    for layer in action.layers:
        for strip in layer.strips:
            for s in slots:
                bag = strip.channelbag(s)
                if bag is not None:
                    yield bag


def action_fcurves(action, obj=None) -> List[object]:
    """Every F-curve of `action` (4.4+: of obj's slot when given, else of every slot)."""
    if LAYERED:
        return [fc for bag in _object_channelbag(action, obj) for fc in bag.fcurves]
    return list(action.fcurves)


def action_groups(action, obj=None) -> List[object]:
    if LAYERED:
        return [g for bag in _object_channelbag(action, obj) for g in bag.groups]
    return list(action.groups)


def action_slot_of(strip_or_animdata):
    return getattr(strip_or_animdata, "action_slot", None)


def push_to_nla(obj, channels: Channels, name: str, start: int):
    """A new NLA track named `name` on top of obj's tracks holding one strip `name` that plays
    the action from frame `start`. Returns (track, strip)."""
    created_animdata = obj.animation_data is None
    anim = obj.animation_data_create()
    track = anim.nla_tracks.new()
    try:
        track.name = name
        strip = track.strips.new(name, int(start), channels.action)
        strip.name = name
        if LAYERED and channels.slot is not None and hasattr(strip, "action_slot"):
            strip.action_slot = channels.slot
    except Exception:
        anim.nla_tracks.remove(track)
        if created_animdata:
            obj.animation_data_clear()
        raise
    return track, strip


def push_down_active(obj):
    """Moves obj's active action (if any) into an NLA track of its own, as Blender's "Push Down"
    does, so a new strip on top is not hidden by it. Returns the new track or None."""
    anim = obj.animation_data
    if anim is None or anim.action is None:
        return None
    action = anim.action
    slot = getattr(anim, "action_slot", None) if LAYERED else None
    track = anim.nla_tracks.new()
    track.name = action.name
    start = int(action.frame_range[0])
    strip = track.strips.new(action.name, start, action)
    if slot is not None and hasattr(strip, "action_slot"):
        strip.action_slot = slot
    anim.action = None
    return track


def undo_push_down(obj, track) -> None:
    """Reverts push_down_active (cleanup after a failure)."""
    if track is None:
        return
    anim = obj.animation_data
    strip = track.strips[0]
    action = strip.action
    slot = getattr(strip, "action_slot", None) if LAYERED else None
    anim.nla_tracks.remove(track)
    anim.action = action
    if slot is not None:
        anim.action_slot = slot


def remove_nla_track(obj, track) -> None:
    anim = obj.animation_data
    if anim is not None and track is not None:
        anim.nla_tracks.remove(track)


def remove_action(action) -> None:
    if action is not None and action.name in bpy.data.actions:
        bpy.data.actions.remove(action)
