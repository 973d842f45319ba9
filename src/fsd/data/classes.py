"""Class names of the supported datasets and the class-group maps the configs use.

Names are kept exactly as each dataset spells them (AV2 upper-case, KITTI capitalised, Waymo by its type
enum) so that files written by the library round-trip through the official tools. Groups are tuples of
tuples of names: a model with per-group heads (the authors' AV2 setting) maps each class to the index of the
group that holds it.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

# --- Argoverse 2 sensor dataset: all 30 annotated categories (the ``category`` column of annotations.feather)
AV2_CATEGORIES: tuple[str, ...] = (
    "REGULAR_VEHICLE",
    "PEDESTRIAN",
    "BOLLARD",
    "CONSTRUCTION_CONE",
    "CONSTRUCTION_BARREL",
    "STOP_SIGN",
    "BICYCLE",
    "LARGE_VEHICLE",
    "WHEELED_DEVICE",
    "BUS",
    "BOX_TRUCK",
    "SIGN",
    "TRUCK",
    "MOTORCYCLE",
    "BICYCLIST",
    "VEHICULAR_TRAILER",
    "TRUCK_CAB",
    "MOTORCYCLIST",
    "DOG",
    "SCHOOL_BUS",
    "WHEELED_RIDER",
    "STROLLER",
    "ARTICULATED_BUS",
    "MESSAGE_BOARD_TRAILER",
    "MOBILE_PEDESTRIAN_CROSSING_SIGN",
    "WHEELCHAIR",
    "RAILED_VEHICLE",
    "OFFICIAL_SIGNALER",
    "TRAFFIC_LIGHT_TRAILER",
    "ANIMAL",
)

# The authors' 6 AV2 groups (one head and one grouping radius per group), in their order; together they are
# the 26 classes scored by the AV2 3D detection competition.
AV2_CLASS_GROUPS: tuple[tuple[str, ...], ...] = (
    ("REGULAR_VEHICLE",),
    ("PEDESTRIAN", "BICYCLIST", "MOTORCYCLIST", "WHEELED_RIDER"),
    (
        "BOLLARD",
        "CONSTRUCTION_CONE",
        "SIGN",
        "CONSTRUCTION_BARREL",
        "STOP_SIGN",
        "MOBILE_PEDESTRIAN_CROSSING_SIGN",
    ),
    (
        "LARGE_VEHICLE",
        "BUS",
        "BOX_TRUCK",
        "TRUCK",
        "VEHICULAR_TRAILER",
        "TRUCK_CAB",
        "SCHOOL_BUS",
        "ARTICULATED_BUS",
        "MESSAGE_BOARD_TRAILER",
    ),
    ("BICYCLE", "MOTORCYCLE", "WHEELED_DEVICE", "WHEELCHAIR", "STROLLER"),
    ("DOG",),
)
AV2_GROUP_NAMES: tuple[str, ...] = (
    "vehicle",
    "pedestrian_like",
    "small_static",
    "large_vehicle",
    "two_wheeler_device",
    "dog",
)

# The 26 competition classes, in the group order above (the class index used by AV2 models in this library).
AV2_COMPETITION_CLASSES: tuple[str, ...] = tuple(name for group in AV2_CLASS_GROUPS for name in group)

# ---------------------------------- Waymo Open Dataset: the label type enum and the three evaluated classes.
WAYMO_TYPE_NAMES: dict[int, str] = {0: "Unknown", 1: "Vehicle", 2: "Pedestrian", 3: "Sign", 4: "Cyclist"}
WAYMO_CLASSES: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
WAYMO_CLASS_GROUPS: tuple[tuple[str, ...], ...] = (("Vehicle",), ("Pedestrian",), ("Cyclist",))

# -------------- KITTI object detection: the label_2 types (DontCare marks ignored regions, never an object).
KITTI_TYPES: tuple[str, ...] = (
    "Car",
    "Van",
    "Truck",
    "Pedestrian",
    "Person_sitting",
    "Cyclist",
    "Tram",
    "Misc",
)
KITTI_DONT_CARE = "DontCare"
KITTI_CLASSES: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")
KITTI_CLASS_GROUPS: tuple[tuple[str, ...], ...] = (("Car",), ("Pedestrian",), ("Cyclist",))


def class_indices(names: Iterable[str] | NDArray[np.str_], class_names: Sequence[str]) -> NDArray[np.int64]:
    """(M,) int64 index of each name in ``class_names``; -1 for names not in the list (ignored classes)."""
    lookup = {name: i for i, name in enumerate(class_names)}
    return np.fromiter((lookup.get(str(n), -1) for n in names), dtype=np.int64)


def group_indices(
    names: Iterable[str] | NDArray[np.str_], groups: Sequence[Sequence[str]]
) -> NDArray[np.int64]:
    """(M,) int64 index of the group holding each name; -1 for names in no group.

    Raises ValueError when a class appears in two groups (a config error that would silently pick one).
    """
    lookup: dict[str, int] = {}
    for g, group in enumerate(groups):
        for name in group:
            if name in lookup:
                raise ValueError(f"class {name!r} is in group {lookup[name]} and group {g}")
            lookup[name] = g
    return np.fromiter((lookup.get(str(n), -1) for n in names), dtype=np.int64)


def flatten_groups(groups: Sequence[Sequence[str]]) -> tuple[str, ...]:
    """All class names of ``groups`` in group order (the class list of a grouped model)."""
    return tuple(name for group in groups for name in group)
