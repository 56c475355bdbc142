# SPDX-License-Identifier: GPL-3.0-or-later
"""The add-on's exceptions. Every one is a ValueError whose message names the object, bone,
joint or file concerned; functions that raise them leave the scene as it was."""


class MicroCapBlenderError(ValueError):
    """Base class of the add-on's errors."""


def not_a(obj, expected: str) -> str:
    """"object 'X' is an armature, not a mesh": what `obj` is (its Blender type, with its
    article) against what was expected ("a mesh", "an armature")."""
    kind = str(getattr(obj, "type", type(obj).__name__)).lower()
    return (f"object '{getattr(obj, 'name', obj)!s}' is {'an' if kind[:1] in 'aeiou' else 'a'} {kind}, "
            f"not {expected}")


class NotAnArmatureError(MicroCapBlenderError):
    """The object given is not an armature (a mesh, an empty, None...)."""


class NotInSceneError(MicroCapBlenderError):
    """The armature is in no scene, so nothing would show the motion put on it."""


class LinkedDataError(MicroCapBlenderError):
    """The armature object is linked from a library and cannot be animated in this file."""


class MappingError(MicroCapBlenderError):
    """A mapping or preset that is malformed, unknown, or does not fit the armature."""


class MissingBonesError(MappingError):
    """Bones the mapping names are not in the armature. .missing: {joint: bone name}."""

    def __init__(self, message, missing=None):
        super().__init__(message)
        self.missing = dict(missing or {})


class TakeNotFoundError(MicroCapBlenderError, FileNotFoundError):
    """The take file does not exist."""


class AssignmentError(MicroCapBlenderError):
    """A take's sensors cannot be assigned to segments automatically (too little motion, two
    sensors the data cannot tell apart: named)."""


class BakeError(MicroCapBlenderError):
    """The motion cannot be baked (bad motion, the solve failed, nothing mapped...)."""


class LiveError(MicroCapBlenderError):
    """A live session cannot do what was asked (none running, not calibrated, no place to record
    a take...)."""


class SourceError(LiveError):
    """The sensor source (udp://, serial://, file://, usb://, hid://) cannot be opened."""


class SkinBindError(MicroCapBlenderError):
    """The mesh cannot be bound to the skeleton (no or unknown vertex groups, bad weights,
    bones away from the joints...)."""


class SplitError(MicroCapBlenderError):
    """The polygon groups cannot be split off (object in edit mode, mesh changed since bind...)."""


class PointCacheError(MicroCapBlenderError):
    """The point cache cannot be written (format, motion on another skeleton, file...)."""
