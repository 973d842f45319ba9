"""Class knowledge in one place: the class names of every supported dataset, the three-class mapping, the
Waymo type enum, and the names each evaluator expects for a model class.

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

# The 26 categories of the AV2 sensor detection competition (av2.evaluation.SensorCompetitionCategories),
# alphabetically as av2 lists them, and the 4 annotated ones it does not evaluate (accepted and ignored).
AV2_COMPETITION_CATEGORIES: tuple[str, ...] = tuple(sorted(AV2_COMPETITION_CLASSES))
AV2_OTHER_CATEGORIES: tuple[str, ...] = tuple(sorted(set(AV2_CATEGORIES) - set(AV2_COMPETITION_CLASSES)))

# ---------------------------------- Waymo Open Dataset: the label type enum and the three evaluated classes.
WAYMO_TYPE_NAMES: dict[int, str] = {0: "Unknown", 1: "Vehicle", 2: "Pedestrian", 3: "Sign", 4: "Cyclist"}
WAYMO_CLASSES: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
WAYMO_CLASS_GROUPS: tuple[tuple[str, ...], ...] = (("Vehicle",), ("Pedestrian",), ("Cyclist",))
# Waymo's ``Label.Type`` as the evaluation tables store it (``type`` column), and the names that map to it.
WAYMO_TYPES: dict[int, str] = {1: "VEHICLE", 2: "PEDESTRIAN", 3: "SIGN", 4: "CYCLIST"}
WAYMO_TYPE_BY_NAME: dict[str, int] = {"VEHICLE": 1, "CAR": 1, "PEDESTRIAN": 2, "SIGN": 3, "CYCLIST": 4}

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

# ----------------------------------------------------- the Waymo-style three-class problem (small / waymo)
THREE_CLASSES: tuple[str, ...] = WAYMO_CLASSES
# Argoverse 2 / Waymo / KITTI names -> the three classes.
THREE_CLASS_MAPPING: dict[str, str] = {
    # Argoverse 2
    "REGULAR_VEHICLE": "Vehicle",
    "LARGE_VEHICLE": "Vehicle",
    "BUS": "Vehicle",
    "BOX_TRUCK": "Vehicle",
    "TRUCK": "Vehicle",
    "TRUCK_CAB": "Vehicle",
    "VEHICULAR_TRAILER": "Vehicle",
    "SCHOOL_BUS": "Vehicle",
    "ARTICULATED_BUS": "Vehicle",
    "PEDESTRIAN": "Pedestrian",
    "BICYCLIST": "Cyclist",
    "MOTORCYCLIST": "Cyclist",
    # Waymo
    "TYPE_VEHICLE": "Vehicle",
    "TYPE_PEDESTRIAN": "Pedestrian",
    "TYPE_CYCLIST": "Cyclist",
    "VEHICLE": "Vehicle",
    "CYCLIST": "Cyclist",
    # KITTI
    "Car": "Vehicle",
    "Van": "Vehicle",
    "Truck": "Vehicle",
    "Pedestrian": "Pedestrian",
    "Person_sitting": "Pedestrian",
    "Cyclist": "Cyclist",
}
# The AV2 category a three-class model's class is scored as.
AV2_OF_THREE: dict[str, str] = {
    "Vehicle": "REGULAR_VEHICLE",
    "Pedestrian": "PEDESTRIAN",
    "Cyclist": "BICYCLIST",
}


def waymo_name(model_class: str) -> str | None:
    """Waymo type name (VEHICLE / PEDESTRIAN / CYCLIST) of a model class, or None (no Waymo type)."""
    three = model_class if model_class in THREE_CLASSES else THREE_CLASS_MAPPING.get(model_class)
    return three.upper() if three in THREE_CLASSES else None


def av2_name(model_class: str) -> str | None:
    """AV2 competition category of a model class, or None."""
    if model_class in AV2_COMPETITION_CATEGORIES:
        return model_class
    return AV2_OF_THREE.get(model_class)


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
